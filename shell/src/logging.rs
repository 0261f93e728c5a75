//! Logging for the daemons: one subscriber set-up ([`init`], from `ncs-runtime`) and one rule
//! for how often a repeated failure is logged.

pub use ncs_runtime::logging::{DEFAULT_FILTER, init};

/// Log the first failure of a kind and then one in a thousand: a dead peer must not flood the
/// log at the tick (or request) rate. `count` is the failure's count including this one.
pub fn worth_logging(count: u64) -> bool {
    count == 1 || count.is_multiple_of(1000)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logs_the_first_and_every_thousandth() {
        let logged: Vec<u64> = (1..=3000).filter(|&n| worth_logging(n)).collect();
        assert_eq!(logged, [1, 1000, 2000, 3000]);
    }
}
