//! Criterion benches of environment steps (placeholder).
fn main() {}
