//! Real-time scheduling of the processes on the decision path (`[pipeline] rt_priority`).
//!
//! Under load the default scheduler leaves a woken worker waiting behind other processes
//! for milliseconds: `bench --pipelines 16 --frame-s 0.01` on 2 cores gave p99 15.8 ms
//! fair and 3.2 ms with `--rt-priority 10` (deploy/README.md). The kernel's RT throttling keeps
//! 5 % of each core for everything else, so a loop that never sleeps cannot lock a host.

use nix::libc;

/// What the scheduling request came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fifo {
    /// `rt_priority = 0`: the default scheduler, nothing asked.
    Off,
    /// Runs under SCHED_FIFO at this priority.
    On(u8),
    /// Refused (no root, CAP_SYS_NICE or RLIMIT_RTPRIO): the default scheduler.
    Refused(String),
}

/// Puts the calling process (its main thread, and the threads it starts later) under
/// SCHED_FIFO at `priority`; 0 leaves it alone. A refusal is said on stderr (the
/// process's log), and the process goes on: detection is the same, only its tail latency
/// under load is the default scheduler's.
pub fn run_fifo(priority: u8, who: &str) -> Fifo {
    if priority == 0 {
        return Fifo::Off;
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: sched_setscheduler only reads `param`; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        tracing::info!("{who}: SCHED_FIFO at priority {priority}");
        return Fifo::On(priority);
    }
    let why = format!(
        "{who}: cannot run under SCHED_FIFO at priority {priority} ({}); it runs under the default scheduler (root, CAP_SYS_NICE or an RLIMIT_RTPRIO of {priority} allow it)",
        std::io::Error::last_os_error()
    );
    tracing::warn!("{why}");
    Fifo::Refused(why)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priority_0_leaves_the_scheduler_alone() {
        // SAFETY: plain queries of the calling thread.
        let before = unsafe { libc::sched_getscheduler(0) };
        assert_eq!(run_fifo(0, "test"), Fifo::Off);
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, before);
    }

    #[test]
    fn a_priority_is_taken_or_its_refusal_says_why() {
        // In a thread of its own: the policy is per thread, and the test harness's
        // other threads keep theirs.
        std::thread::spawn(|| match run_fifo(3, "test") {
            Fifo::On(3) => {
                // SAFETY: plain queries of the calling thread.
                assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_FIFO);
            }
            Fifo::Refused(why) => {
                assert!(
                    why.contains("cannot run under SCHED_FIFO at priority 3"),
                    "{why}"
                );
                assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
            }
            other => panic!("{other:?}"),
        })
        .join()
        .unwrap();
    }
}
