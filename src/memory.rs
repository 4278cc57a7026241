//! Up-front memory estimates: a size from a configuration or a checkpoint (a batch, a replay
//! buffer, a hidden width, bootstrap resamples) is checked against the machine's memory before
//! anything is allocated, so an absurd value is an error naming the value and the memory it
//! would need, never an allocation abort or an arithmetic overflow.

use crate::{Error, Result};
use std::sync::OnceLock;

/// The memory a single plan may need: the machine's physical memory (`MemTotal` of
/// `/proc/meminfo` where there is one), else 1 TiB.
pub fn limit_bytes() -> u128 {
    static LIMIT: OnceLock<u128> = OnceLock::new();
    *LIMIT.get_or_init(|| physical_memory().unwrap_or(1 << 40))
}

fn physical_memory() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u128 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// `bytes` in a readable unit (`12.0 GiB`).
pub fn human(bytes: u128) -> String {
    let units = ["bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < units.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 { format!("{bytes} bytes") } else { format!("{value:.1} {}", units[unit]) }
}

/// Check that `what` (such as `batch_size = 1000000000000`) needs no more than
/// [`limit_bytes`]: `bytes` is its estimate (`None` when even the estimate overflows).
pub fn check(what: &str, bytes: Option<u128>) -> Result<()> {
    let limit = limit_bytes();
    match bytes {
        Some(b) if b <= limit => Ok(()),
        Some(b) => Err(Error::InvalidConfig(format!(
            "{what} would need about {} of memory, more than this machine's {}",
            human(b),
            human(limit)
        ))),
        None => Err(Error::InvalidConfig(format!("{what} would need more memory than can be counted"))),
    }
}

/// The product of `factors`, or `None` on overflow.
pub fn product(factors: &[u128]) -> Option<u128> {
    factors.iter().try_fold(1u128, |acc, f| acc.checked_mul(*f))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_name_the_value_and_the_memory() {
        assert!(check("small", Some(1024)).is_ok());
        let err = check("batch_size = 1000000000000", product(&[1_000_000_000_000, 44])).expect_err("44 TB");
        assert!(err.to_string().contains("batch_size = 1000000000000") && err.to_string().contains("TiB"), "{err}");
        let err = check("x", product(&[u128::MAX, 2])).expect_err("overflow");
        assert!(err.to_string().contains("more memory than can be counted"), "{err}");
        assert_eq!(human(3 << 30), "3.0 GiB");
    }
}
