//! CPO (placeholder: being implemented).
