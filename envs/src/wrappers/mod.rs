//! Environment wrappers: [`time_limit::TimeLimit`] and [`saute::Saute`].

pub mod saute;
pub mod time_limit;
