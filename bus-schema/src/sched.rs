//! Real-time scheduling of the processes on the decision path (`[pipeline] rt_priority`)
//! and the CPUs they run on (`[pipeline] cpus`).
//!
//! Under load the default scheduler leaves a woken worker waiting behind other processes
//! for milliseconds: `bench --pipelines 16 --frame-s 0.01` on 2 cores gave p99 15.8 ms
//! fair and 3.2 ms with `--rt-priority 10` (deploy/README.md). The kernel's RT throttling keeps
//! 5 % of each core for everything else, so a loop that never sleeps cannot lock a host.
//!
//! Only a process's streaming loop runs under SCHED_FIFO ([`RealTime`]): its set-up (the
//! bank's design, the bus's files) and its teardown (files removed, ports dropped, the
//! summary written) run under the default scheduler. At the same FIFO priority nothing
//! preempts a running process, so a pipeline that started or stopped at that priority
//! held the CPU from the others' decisions: `bench --pipelines 32 --frame-s 0.02
//! --rt-priority 10` had every stall over 40 ms in the seconds when the first pipelines
//! ended, up to 400 ms.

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

/// Puts the calling thread (and the threads it starts later) under SCHED_FIFO at
/// `priority`; 0 leaves it alone. A process's streaming loop takes it through
/// [`RealTime`]. A refusal is said on stderr (the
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

/// What the CPU request came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pinned {
    /// `cpus = []`: wherever the kernel puts it.
    Anywhere,
    /// Runs on these CPUs only.
    On(Vec<u16>),
    /// Refused (a CPU the host does not have, or outside the process's cpuset): anywhere.
    Refused(String),
}

/// The calling thread under SCHED_FIFO while this lives, under the default scheduler
/// again when it is dropped: a process holds one across its streaming loop. Not `Send`:
/// the policy is the calling thread's (and the threads it starts meanwhile inherit it).
#[must_use = "the thread leaves SCHED_FIFO when this is dropped"]
#[derive(Debug)]
pub struct RealTime {
    fifo: Fifo,
    _thread: std::marker::PhantomData<*const ()>,
}

impl RealTime {
    /// [`run_fifo`] until the guard is dropped.
    pub fn enter(priority: u8, who: &str) -> Self {
        Self {
            fifo: run_fifo(priority, who),
            _thread: std::marker::PhantomData,
        }
    }

    /// What the request came to.
    pub fn fifo(&self) -> &Fifo {
        &self.fifo
    }
}

impl Drop for RealTime {
    fn drop(&mut self) {
        if matches!(self.fifo, Fifo::On(_)) {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in `run_fifo`. Leaving FIFO for the default policy needs no
            // privilege; a failure leaves the thread under FIFO, which is what it had.
            unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
        }
    }
}

/// Keeps the calling process (its main thread, and the threads it starts later) on
/// `cpus`; an empty list leaves it alone. A pipeline on one core wakes its processes on
/// that core: `bench --latency-only --latency-runs 5` on this 2-core VM gave p99 386 us
/// pinned against 6.5 ms anywhere, at 10.4 % of a core against 16.5 % (deploy/README.md,
/// "One core per pipeline"). A refusal is
/// said on stderr and the process goes on where the kernel puts it.
pub fn pin(cpus: &[u16], who: &str) -> Pinned {
    if cpus.is_empty() {
        return Pinned::Anywhere;
    }
    // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET write inside it and check the
    // index against its size (the config refuses numbers >= MAX_CPUS = CPU_SETSIZE).
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cpus {
        unsafe { libc::CPU_SET(usize::from(c), &mut set) };
    }
    // SAFETY: sched_setaffinity reads `set`, of the size given; pid 0 is the calling thread.
    if unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) } == 0 {
        tracing::info!("{who}: on CPUs {cpus:?}");
        return Pinned::On(cpus.to_vec());
    }
    let why = format!(
        "{who}: cannot run on CPUs {cpus:?} ({}); it runs where the kernel puts it",
        std::io::Error::last_os_error()
    );
    tracing::warn!("{why}");
    Pinned::Refused(why)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CPUs the calling thread may run on.
    fn affinity() -> std::io::Result<Vec<u16>> {
        // SAFETY: as in `pin`; sched_getaffinity writes `set`, of the size given.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        if unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) }
            != 0
        {
            return Err(std::io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as u16)
            .filter(|&c| unsafe { libc::CPU_ISSET(usize::from(c), &set) })
            .collect())
    }

    #[test]
    fn no_cpus_leave_the_affinity_alone_and_a_cpu_is_kept_or_refused() -> std::io::Result<()> {
        // In a thread of its own: the affinity is per thread.
        std::thread::spawn(|| -> std::io::Result<()> {
            let before = affinity()?;
            assert_eq!(pin(&[], "test"), Pinned::Anywhere);
            assert_eq!(affinity()?, before);
            let first = before[0];
            assert_eq!(pin(&[first], "test"), Pinned::On(vec![first]));
            assert_eq!(affinity()?, vec![first]);
            // A CPU this host does not have: refused, and the affinity is unchanged.
            match pin(&[1023], "test") {
                Pinned::Refused(why) => {
                    assert!(why.contains("cannot run on CPUs [1023]"), "{why}")
                }
                other => panic!("{other:?}"),
            }
            assert_eq!(affinity()?, vec![first]);
            Ok(())
        })
        .join()
        .map_err(|_| std::io::Error::other("the test thread panicked"))?
    }

    #[test]
    fn priority_0_leaves_the_scheduler_alone() {
        // SAFETY: plain queries of the calling thread.
        let before = unsafe { libc::sched_getscheduler(0) };
        assert_eq!(run_fifo(0, "test"), Fifo::Off);
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, before);
    }

    #[test]
    fn the_streaming_loop_alone_runs_under_fifo() {
        std::thread::spawn(|| {
            // SAFETY: plain queries of the calling thread.
            let policy = || unsafe { libc::sched_getscheduler(0) };
            assert_eq!(policy(), libc::SCHED_OTHER, "set-up");
            let rt = RealTime::enter(3, "test");
            match rt.fifo() {
                Fifo::On(3) => assert_eq!(policy(), libc::SCHED_FIFO),
                Fifo::Refused(_) => assert_eq!(policy(), libc::SCHED_OTHER),
                other => panic!("{other:?}"),
            }
            drop(rt);
            assert_eq!(policy(), libc::SCHED_OTHER, "teardown");
            let off = RealTime::enter(0, "test");
            assert_eq!(off.fifo(), &Fifo::Off);
            drop(off);
            assert_eq!(policy(), libc::SCHED_OTHER);
        })
        .join()
        .unwrap();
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
