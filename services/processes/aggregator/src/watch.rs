//! The health watchdog over the source and the four workers (pure: the clock is passed in).
//!
//! A process whose heartbeat is older than the deadline is STALE (hung or dead); a worker
//! whose residuals stopped while the others' kept coming is STALE too (it is left out of
//! the vote); a source that says it runs but whose streams all stopped is WARN (a feed that
//! went quiet). An observer whose window refills after a restart is WARN until it votes.
//! Each change is returned once, for the loop to publish.

use tms_bus_schema::process::Process;
use tms_bus_schema::{health_reason, level, role, state, ProcessStatus};
use tms_detection::ObserverSet;

/// A health change to publish, about one watched process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HealthChange {
    pub role: u32,
    pub index: u32,
    pub pid: u32,
    pub level: u32,
    pub reason: u32,
    /// How long it had been silent [ns] (0 for a recovery).
    pub silent_ns: u64,
}

impl HealthChange {
    /// The process lost its liveness: the bus should drop a dead node's ports now.
    pub fn lost_liveness(&self) -> bool {
        matches!(
            self.reason,
            health_reason::NO_HEARTBEAT | health_reason::NO_DATA
        )
    }
}

#[derive(Debug, Clone)]
struct Watched {
    role: u32,
    index: u32,
    /// When its last heartbeat was sent (0: never heard).
    heard_ns: u64,
    /// Silent this long after `heard_ns`, it is STALE: the deadline, or longer for a
    /// process that announced a slower (idle) heartbeat.
    stale_after_ns: u64,
    state: u32,
    pid: u32,
    /// A heartbeat from another pid than the last: it was restarted.
    new_process: bool,
    hb_stale: bool,
    /// Worker: its residuals stopped while others' kept coming. Source: no data at all.
    data_silent: bool,
    level: u32,
}

impl Watched {
    fn new(role: u32, index: u32, deadline_ns: u64) -> Self {
        Self {
            role,
            index,
            heard_ns: 0,
            stale_after_ns: deadline_ns,
            state: state::STARTING,
            pid: 0,
            new_process: false,
            hb_stale: false,
            data_silent: false,
            level: level::OK,
        }
    }

    fn level(&self) -> u32 {
        if self.hb_stale || (self.data_silent && self.role == role::WORKER) {
            level::STALE
        } else if self.data_silent {
            level::WARN
        } else {
            level::OK
        }
    }

    fn change(&self, level: u32, reason: u32, silent_ns: u64) -> HealthChange {
        HealthChange {
            role: self.role,
            index: self.index,
            pid: self.pid,
            level,
            reason,
            silent_ns,
        }
    }
}

/// The source (index 0) and workers 1..4 (indices 1..4), as the aggregator sees them.
#[derive(Debug, Clone)]
pub struct HealthWatch {
    procs: [Watched; 5],
    was_warming: ObserverSet,
    /// Whether the detector could vote at the last decided sample (None: none yet).
    was_armed: Option<bool>,
    deadline_ns: u64,
}

impl HealthWatch {
    /// The processes of [`HealthWatch`]'s indices, whose status topics it reads.
    pub const PROCESSES: [Process; 5] = [
        Process::Source,
        Process::Worker(1),
        Process::Worker(2),
        Process::Worker(3),
        Process::Worker(4),
    ];

    pub fn new(deadline_ns: u64) -> Self {
        Self {
            procs: Self::PROCESSES.map(|p| {
                let (role, index) = p.role_index();
                Watched::new(role, index, deadline_ns)
            }),
            was_warming: ObserverSet::EMPTY,
            was_armed: None,
            deadline_ns,
        }
    }

    /// Whether the detector could vote on the sample just decided: the aggregator's own
    /// health is WARN (`not_armed`) while it cannot, so nobody reads its silence as
    /// healthy, and OK again once it can. A change is returned once.
    pub fn armed(&mut self, armed: bool) -> Option<HealthChange> {
        if self.was_armed == Some(armed) {
            return None;
        }
        self.was_armed = Some(armed);
        let (role, index) = Process::Aggregator.role_index();
        let (level, reason) = if armed {
            (level::OK, health_reason::ARMED)
        } else {
            (level::WARN, health_reason::NOT_ARMED)
        };
        Some(HealthChange {
            role,
            index,
            pid: std::process::id(),
            level,
            reason,
            silent_ns: 0,
        })
    }

    /// A heartbeat of process `i` (0 the source, 1..4 the workers) sent at `now_ns`, at
    /// the busy pace.
    pub fn heartbeat(&mut self, i: usize, state: u32, pid: u32, now_ns: u64) {
        let w = &mut self.procs[i];
        w.heard_ns = now_ns;
        w.stale_after_ns = self.deadline_ns;
        w.state = state;
        w.new_process |= w.pid != 0 && pid != w.pid;
        w.pid = pid;
    }

    /// The status `st` of process `i`, read at `now_ns`: heard when it was sent, and
    /// given as long as the period it announced asks.
    pub fn status(&mut self, i: usize, st: &ProcessStatus, now_ns: u64) {
        let sent_ns = match st.heartbeat_ns {
            0 => now_ns,
            t => t.min(now_ns),
        };
        self.heartbeat(i, st.state, st.pid, sent_ns);
        self.procs[i].stale_after_ns = st.stale_after_ns(self.deadline_ns);
    }

    /// When the first heartbeat deadline passes if no heartbeat comes [ns] (None: none
    /// is watched): how long an idle aggregator may sleep.
    pub fn next_deadline_ns(&self) -> Option<u64> {
        self.procs
            .iter()
            .filter(|w| {
                w.heard_ns > 0 && !w.hb_stale && !matches!(w.state, state::DONE | state::FAILED)
            })
            .map(|w| w.heard_ns + w.stale_after_ns + 1)
            .min()
    }

    /// Observer `j`'s residuals arrive again.
    pub fn observer_data(&mut self, j: usize) {
        self.procs[j + 1].data_silent = false;
    }

    /// Observer `j` was dropped from the vote after `silent_ns` without residuals. Always
    /// news, even if its heartbeat already made it STALE: the vote goes on without it.
    pub fn observer_silent(&mut self, j: usize, silent_ns: u64) -> HealthChange {
        let w = &mut self.procs[j + 1];
        w.data_silent = true;
        w.level = w.level();
        w.change(w.level, health_reason::NO_DATA, silent_ns)
    }

    /// The changes at `now_ns`: restarted processes heard, observers entering and leaving
    /// their refill (`warming`), heartbeats past the deadline, and the source's feed quiet
    /// for `quiet_ns` (None: data is flowing or never came).
    pub fn tick(
        &mut self,
        now_ns: u64,
        warming: ObserverSet,
        quiet_ns: Option<u64>,
    ) -> Vec<HealthChange> {
        let mut out = Vec::new();
        for (i, w) in self.procs.iter_mut().enumerate() {
            if std::mem::take(&mut w.new_process) && w.level == level::OK {
                // Restarted before it went stale: say that we hear the new one.
                out.push(w.change(level::OK, health_reason::RECOVERED, 0));
            }
            if i > 0 && warming.contains(i - 1) != self.was_warming.contains(i - 1) {
                out.push(if warming.contains(i - 1) {
                    w.change(level::WARN, health_reason::WARMING_UP, 0)
                } else {
                    w.change(level::OK, health_reason::RECOVERED, 0)
                });
            }
            let ended = matches!(w.state, state::DONE | state::FAILED);
            let silent = now_ns.saturating_sub(w.heard_ns);
            w.hb_stale = w.heard_ns > 0 && !ended && silent > w.stale_after_ns;
            if i == 0 {
                // Nothing at all arrives although the source says it runs.
                w.data_silent =
                    w.state == state::RUNNING && quiet_ns.is_some_and(|q| q > self.deadline_ns);
            }
            let lvl = w.level();
            if lvl != w.level {
                w.level = lvl;
                out.push(if w.hb_stale {
                    w.change(lvl, health_reason::NO_HEARTBEAT, silent)
                } else if w.data_silent {
                    w.change(lvl, health_reason::NO_DATA, quiet_ns.unwrap_or(0))
                } else {
                    w.change(lvl, health_reason::RECOVERED, 0)
                });
            }
        }
        self.was_warming = warming;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn reasons(c: &[HealthChange]) -> Vec<(u32, u32, u32)> {
        c.iter().map(|c| (c.index, c.level, c.reason)).collect()
    }

    fn all_beat(w: &mut HealthWatch, now: u64) {
        for i in 0..5 {
            w.heartbeat(i, state::RUNNING, 100 + i as u32, now);
        }
    }

    #[test]
    fn a_heartbeat_past_the_deadline_is_stale_once_and_recovers_once() {
        let mut w = HealthWatch::new(500 * MS);
        all_beat(&mut w, MS);
        assert!(w.tick(400 * MS, ObserverSet::EMPTY, None).is_empty());
        for i in [0, 1, 2, 4] {
            w.heartbeat(i, state::RUNNING, 100 + i as u32, 450 * MS);
        }
        let c = w.tick(600 * MS, ObserverSet::EMPTY, None);
        assert_eq!(
            reasons(&c),
            [(3, level::STALE, health_reason::NO_HEARTBEAT)]
        );
        assert_eq!(c[0].silent_ns, 599 * MS);
        assert!(c[0].lost_liveness());
        assert!(
            w.tick(700 * MS, ObserverSet::EMPTY, None).is_empty(),
            "said once"
        );
        w.heartbeat(3, state::RUNNING, 103, 800 * MS);
        let c = w.tick(800 * MS, ObserverSet::EMPTY, None);
        assert_eq!(reasons(&c), [(3, level::OK, health_reason::RECOVERED)]);
    }

    #[test]
    fn an_idle_heartbeat_is_given_its_announced_period_and_the_next_deadline_says_when() {
        let mut w = HealthWatch::new(250 * MS);
        let idle = |pid, sent_ms: u64| ProcessStatus {
            pid,
            state: state::RUNNING,
            heartbeat_ns: sent_ms * MS,
            heartbeat_period_ms: 1000,
            ..ProcessStatus::default()
        };
        for i in 0..5 {
            // Read 300 ms after it was sent: heard when sent.
            w.status(i, &idle(100 + i as u32, 100), 400 * MS);
        }
        assert_eq!(w.next_deadline_ns(), Some(2600 * MS + 1));
        assert!(w.tick(2000 * MS, ObserverSet::EMPTY, None).is_empty());
        for i in [0, 1, 2, 4] {
            w.status(i, &idle(100 + i as u32, 1100), 1200 * MS);
        }
        assert_eq!(w.next_deadline_ns(), Some(2600 * MS + 1), "worker 3's");
        let c = w.tick(2700 * MS, ObserverSet::EMPTY, None);
        assert_eq!(
            reasons(&c),
            [(3, level::STALE, health_reason::NO_HEARTBEAT)]
        );
        assert_eq!(
            w.next_deadline_ns(),
            Some(3600 * MS + 1),
            "the stale one is out"
        );
        // Busy again: the deadline is the configured one.
        let busy = ProcessStatus {
            heartbeat_period_ms: 100,
            ..idle(100, 2800)
        };
        w.status(0, &busy, 2800 * MS);
        assert_eq!(w.next_deadline_ns(), Some(3050 * MS + 1));
    }

    #[test]
    fn a_process_never_heard_or_done_is_not_stale() {
        let mut w = HealthWatch::new(500 * MS);
        w.heartbeat(1, state::DONE, 101, 0);
        assert!(w.tick(10_000 * MS, ObserverSet::EMPTY, None).is_empty());
    }

    #[test]
    fn a_restart_before_the_deadline_is_reported_as_heard_again() {
        let mut w = HealthWatch::new(500 * MS);
        all_beat(&mut w, MS);
        w.heartbeat(2, state::RUNNING, 999, 100 * MS);
        let c = w.tick(100 * MS, ObserverSet::EMPTY, None);
        assert_eq!(reasons(&c), [(2, level::OK, health_reason::RECOVERED)]);
        assert_eq!(c[0].pid, 999);
        assert!(w.tick(200 * MS, ObserverSet::EMPTY, None).is_empty());
    }

    #[test]
    fn a_silent_observer_is_stale_and_its_return_is_a_recovery() {
        let mut w = HealthWatch::new(500 * MS);
        all_beat(&mut w, MS);
        let c = w.observer_silent(0, 600 * MS);
        assert_eq!(
            (c.index, c.level, c.reason),
            (1, level::STALE, health_reason::NO_DATA)
        );
        assert!(
            w.tick(100 * MS, ObserverSet::EMPTY, None).is_empty(),
            "already said"
        );
        w.observer_data(0);
        let c = w.tick(200 * MS, ObserverSet::EMPTY, None);
        assert_eq!(reasons(&c), [(1, level::OK, health_reason::RECOVERED)]);
    }

    #[test]
    fn a_detector_that_cannot_vote_is_warned_once_and_recovers_when_it_can() {
        let mut w = HealthWatch::new(250 * MS);
        let c = w.armed(false).expect("not armed at the start is news");
        assert_eq!((c.level, c.reason), (level::WARN, health_reason::NOT_ARMED));
        assert_eq!(c.role, role::AGGREGATOR);
        assert!(w.armed(false).is_none(), "said once");
        let c = w.armed(true).unwrap();
        assert_eq!((c.level, c.reason), (level::OK, health_reason::ARMED));
        assert!(w.armed(true).is_none());
        // A long gap: the windows refill, the detector cannot vote.
        assert_eq!(w.armed(false).unwrap().reason, health_reason::NOT_ARMED);
    }

    #[test]
    fn warming_observers_are_warned_and_recover_when_they_vote() {
        let mut w = HealthWatch::new(500 * MS);
        all_beat(&mut w, MS);
        let warming = ObserverSet::EMPTY.with(1);
        let c = w.tick(10 * MS, warming, None);
        assert_eq!(reasons(&c), [(2, level::WARN, health_reason::WARMING_UP)]);
        assert!(w.tick(20 * MS, warming, None).is_empty());
        let c = w.tick(30 * MS, ObserverSet::EMPTY, None);
        assert_eq!(reasons(&c), [(2, level::OK, health_reason::RECOVERED)]);
    }

    #[test]
    fn a_running_source_whose_feed_went_quiet_is_warned() {
        let mut w = HealthWatch::new(500 * MS);
        all_beat(&mut w, MS);
        assert!(w
            .tick(300 * MS, ObserverSet::EMPTY, Some(300 * MS))
            .is_empty());
        all_beat(&mut w, 400 * MS);
        let c = w.tick(700 * MS, ObserverSet::EMPTY, Some(700 * MS));
        assert_eq!(reasons(&c), [(0, level::WARN, health_reason::NO_DATA)]);
        assert_eq!(c[0].silent_ns, 700 * MS);
        let c = w.tick(800 * MS, ObserverSet::EMPTY, None);
        assert_eq!(reasons(&c), [(0, level::OK, health_reason::RECOVERED)]);
    }
}
