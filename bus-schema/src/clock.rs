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
