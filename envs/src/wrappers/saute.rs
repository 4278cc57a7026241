//! The Sauté wrapper (placeholder: being implemented).

/// Sauté state augmentation (placeholder).
#[derive(Clone, Debug)]
pub struct Saute<E> {
    _inner: E,
}

/// Sauté configuration (placeholder).
#[derive(Clone, Debug, Default)]
pub struct SauteConfig;
