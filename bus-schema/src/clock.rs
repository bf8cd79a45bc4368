//! CLOCK_MONOTONIC in nanoseconds (comparable across the processes of one host) and the
//! process's own CPU time and peak RSS.

use nix::sys::resource::{getrusage, UsageWho};
use nix::time::{clock_gettime, ClockId};

/// Nanoseconds of CLOCK_MONOTONIC.
pub fn monotonic_ns() -> u64 {
    match clock_gettime(ClockId::CLOCK_MONOTONIC) {
        Ok(ts) => ts.tv_sec() as u64 * 1_000_000_000 + ts.tv_nsec() as u64,
        Err(_) => 0,
    }
}

/// CPU time of this process (user + system) [ns] and its peak RSS [KiB].
pub fn process_usage() -> (u64, u64) {
    match getrusage(UsageWho::RUSAGE_SELF) {
        Ok(r) => {
            let tv = |t: nix::sys::time::TimeVal| {
                t.tv_sec() as u64 * 1_000_000_000 + t.tv_usec() as u64 * 1000
            };
            (tv(r.user_time()) + tv(r.system_time()), r.max_rss() as u64)
        }
        Err(_) => (0, 0),
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `due_ns` on a high-resolution timer (an absolute
/// `clock_nanosleep`: no drift from the time the call takes). A signal ends it early: the
/// caller checks its clock and its shutdown flag again.
pub fn sleep_until_ns(due_ns: u64) {
    use nix::sys::time::TimeValLike;
    let ts = nix::sys::time::TimeSpec::nanoseconds(due_ns as i64);
    let _ = nix::time::clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        nix::time::ClockNanosleepFlags::TIMER_ABSTIME,
        &ts,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_until_reaches_its_due_time_and_returns_at_once_when_past() {
        let due = monotonic_ns() + 3_000_000;
        sleep_until_ns(due);
        assert!(monotonic_ns() >= due);
        let t = monotonic_ns();
        sleep_until_ns(t - 1_000_000);
        // Generous: the point is that a past time is not a sleep of any length.
        assert!(monotonic_ns() - t < 1_000_000_000);
    }
}
