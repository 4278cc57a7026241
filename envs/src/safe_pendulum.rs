//! The Sauté paper's safe single pendulum (placeholder: being implemented).

/// The Sauté SafePendulum (placeholder).
#[derive(Clone, Debug, Default)]
pub struct SafePendulum;
