//! When the aggregator's loop does what does not need every sample.

use tms_bus_schema::tap::Decimator;

/// Dead nodes are swept this often besides a lost liveness [ns].
pub const CLEANUP_EVERY_NS: u64 = 10_000_000_000;

/// What is due at the end of a wake period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Chores {
    /// Sweep dead nodes (a SIGKILLed process would hold its ports for ever; a process that
    /// loses liveness is swept at once by the health check, this is the rest).
    pub cleanup: bool,
    /// Nothing was decided for a whole period: repeat the credit, so that a source that
    /// missed it cannot stall.
    pub repeat_credit: bool,
}

/// The loop's schedule: the wake periods (new ports, operators, health, the state file run
/// at most once per period; at 500 Hz the wake per sample only decides), the dead-node
/// sweep, and when it last decided (its sleep depends on it). Pure: times are given.
#[derive(Debug)]
pub struct Housekeeping {
    period: Decimator,
    cleanup_ns: u64,
    decided_since: u64,
    decided_ns: u64,
}

impl Housekeeping {
    pub fn new(period_ns: u64, start_ns: u64) -> Self {
        Self {
            period: Decimator::new(period_ns),
            cleanup_ns: start_ns,
            decided_since: 0,
            decided_ns: start_ns,
        }
    }

    /// Whether a wake period ended at `now_ns` (the first call always says so).
    pub fn due(&mut self, now_ns: u64) -> bool {
        self.period.due(now_ns)
    }

    /// `n` samples decided at `now_ns`.
    pub fn decided(&mut self, n: u64, now_ns: u64) {
        self.decided_since += n;
        if n > 0 {
            self.decided_ns = now_ns;
        }
    }

    /// When a sample was last decided (the start before any).
    pub fn decided_ns(&self) -> u64 {
        self.decided_ns
    }

    /// The chores of the period that ended at `now_ns` (after `due` said so); the next
    /// period counts its decisions afresh.
    pub fn chores(&mut self, now_ns: u64) -> Chores {
        let cleanup = now_ns.saturating_sub(self.cleanup_ns) > CLEANUP_EVERY_NS;
        if cleanup {
            self.cleanup_ns = now_ns;
        }
        let repeat_credit = self.decided_since == 0;
        self.decided_since = 0;
        Chores {
            cleanup,
            repeat_credit,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_credit_is_repeated_only_after_a_period_without_a_decision() {
        let mut h = Housekeeping::new(100 * MS, 0);
        assert!(h.due(0));
        h.decided(3, 0);
        assert!(!h.chores(0).repeat_credit);
        assert!(!h.due(50 * MS));
        assert!(h.due(100 * MS));
        assert!(
            h.chores(100 * MS).repeat_credit,
            "nothing since the last chores"
        );
        h.decided(0, 150 * MS);
        assert_eq!(h.decided_ns(), 0, "no decision: the time stays");
        h.decided(1, 160 * MS);
        assert_eq!(h.decided_ns(), 160 * MS);
        assert!(h.due(200 * MS));
        assert!(!h.chores(200 * MS).repeat_credit);
    }

    #[test]
    fn dead_nodes_are_swept_every_ten_seconds() {
        let mut h = Housekeeping::new(100 * MS, 5_000 * MS);
        assert!(
            !h.chores(5_000 * MS + CLEANUP_EVERY_NS).cleanup,
            "not past it yet"
        );
        assert!(h.chores(5_001 * MS + CLEANUP_EVERY_NS).cleanup);
        assert!(
            !h.chores(6_000 * MS + CLEANUP_EVERY_NS).cleanup,
            "swept a second ago"
        );
        assert!(h.chores(5_002 * MS + 2 * CLEANUP_EVERY_NS).cleanup);
    }
}
