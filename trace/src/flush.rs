//! When a writer's buffered rows are due on disk.
//!
//! One schedule for every trace writer, so that they agree on how much a killed node can lose.

/// How much run time of rows a writer may hold in memory: a killed node's trace ends at most
/// this long before its death.
pub const FLUSH_EVERY_NS: i64 = 500_000_000;

/// When the buffered rows are due on disk, judged by the rows' own time stamps (ns): at the
/// first row (so the header is on disk early), then at the first row at least `every_ns`
/// after the previous flush. Time that goes backwards flushes and restarts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlushSchedule {
    every_ns: i64,
    last_ns: Option<i64>,
}

impl FlushSchedule {
    /// A schedule flushing every `every_ns` of row time.
    pub fn new(every_ns: i64) -> Self {
        FlushSchedule {
            every_ns,
            last_ns: None,
        }
    }

    /// Whether to flush after the row stamped `row_ns`.
    pub fn due(&mut self, row_ns: i64) -> bool {
        let due = self
            .last_ns
            .is_none_or(|last| row_ns < last || row_ns - last >= self.every_ns);
        if due {
            self.last_ns = Some(row_ns);
        }
        due
    }
}

impl Default for FlushSchedule {
    /// Every [`FLUSH_EVERY_NS`].
    fn default() -> Self {
        FlushSchedule::new(FLUSH_EVERY_NS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flushes_at_the_first_row_then_once_per_interval_and_when_time_goes_back() {
        let mut s = FlushSchedule::new(100);
        assert!(s.due(0));
        assert!(!s.due(50));
        assert!(!s.due(99));
        assert!(s.due(100));
        assert!(!s.due(150));
        assert!(s.due(20), "time went backwards");
        assert!(!s.due(60));
    }
}
