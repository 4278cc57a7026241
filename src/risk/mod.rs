//! The CVaR library (placeholder: being implemented).
