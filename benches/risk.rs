//! Criterion benches of the CVaR estimators (placeholder).
fn main() {}
