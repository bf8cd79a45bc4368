//! When the launcher restarts a process that exited: the policy of the config, a limit
//! of restarts within a window, a backoff doubling from 100 ms. Pure: the caller passes
//! the time of each exit and restart in, so the tests run on an injected clock.

use std::time::{Duration, Instant};
use tms_config::RestartPolicy;

/// How a process ended, as far as restarting it goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitKind {
    /// Exit code 0 (before the stream ended: only `always` restarts it).
    Clean,
    /// It refused its configuration or input (`EXIT_PERMANENT`): never restarted.
    Permanent,
    /// A crash: a signal, a panic, another exit code.
    Crash,
}

impl ExitKind {
    pub fn of(status: std::process::ExitStatus) -> ExitKind {
        match status.code() {
            Some(0) => ExitKind::Clean,
            Some(c) if c == i32::from(tms_bus_schema::EXIT_PERMANENT) => ExitKind::Permanent,
            _ => ExitKind::Crash,
        }
    }
}

/// What to do about an exit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Restart after `after`; this is restart number `nth` within the window.
    Restart {
        after: Duration,
        nth: u32,
    },
    GiveUp(GiveUp),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GiveUp {
    /// The process refused its configuration or input.
    Permanent,
    /// The policy does not restart this exit (or this process, or after the stream).
    Policy,
    /// `limit` restarts within the window already.
    Limit,
}

/// One process's restarts: the recent ones (within the window) and the total.
#[derive(Debug, Clone)]
pub struct RestartBudget {
    policy: RestartPolicy,
    limit: u32,
    window: Duration,
    recent: Vec<Instant>,
    total: u32,
}

impl RestartBudget {
    pub fn new(policy: RestartPolicy, limit: u32, window_s: f64) -> Self {
        Self {
            policy,
            limit,
            window: Duration::from_secs_f64(window_s.max(0.0)),
            recent: Vec::new(),
            total: 0,
        }
    }

    /// Restarts since the pipeline started.
    pub fn total(&self) -> u32 {
        self.total
    }

    /// The process exited at `now` in the way `kind`; `restartable` is false where
    /// nothing restarts it (a recorder, any process once the stream ended).
    pub fn on_exit(&mut self, now: Instant, kind: ExitKind, restartable: bool) -> Decision {
        let wanted = match (kind, self.policy) {
            (ExitKind::Permanent, _) => return Decision::GiveUp(GiveUp::Permanent),
            (_, RestartPolicy::Never) => false,
            (ExitKind::Clean, RestartPolicy::OnFailure) => false,
            (_, RestartPolicy::OnFailure | RestartPolicy::Always) => true,
        };
        if !(wanted && restartable) {
            return Decision::GiveUp(GiveUp::Policy);
        }
        let window = self.window;
        self.recent
            .retain(|t| now.saturating_duration_since(*t) < window);
        let n = self.recent.len() as u32;
        if n >= self.limit {
            return Decision::GiveUp(GiveUp::Limit);
        }
        Decision::Restart {
            after: Duration::from_millis(100 << n.min(5)),
            nth: n + 1,
        }
    }

    /// The process was restarted at `now`.
    pub fn restarted(&mut self, now: Instant) {
        self.recent.push(now);
        self.total += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    /// Crashes at `t0 + at_ms`, each restarted right after its backoff; the decisions.
    fn crashes(b: &mut RestartBudget, t0: Instant, at_ms: &[u64]) -> Vec<Decision> {
        at_ms
            .iter()
            .map(|&t| {
                let d = b.on_exit(t0 + ms(t), ExitKind::Crash, true);
                if let Decision::Restart { after, .. } = d {
                    b.restarted(t0 + ms(t) + after);
                }
                d
            })
            .collect()
    }

    #[test]
    fn the_backoff_doubles_from_100_ms_and_the_limit_ends_it() {
        let t0 = Instant::now();
        let mut b = RestartBudget::new(RestartPolicy::OnFailure, 5, 60.0);
        let d = crashes(&mut b, t0, &[0, 1000, 2000, 3000, 4000, 5000]);
        let backoffs: Vec<u64> = d
            .iter()
            .filter_map(|d| match d {
                Decision::Restart { after, .. } => Some(after.as_millis() as u64),
                _ => None,
            })
            .collect();
        assert_eq!(backoffs, [100, 200, 400, 800, 1600]);
        assert_eq!(
            d[4],
            Decision::Restart {
                after: ms(1600),
                nth: 5
            }
        );
        assert_eq!(d[5], Decision::GiveUp(GiveUp::Limit));
        assert_eq!(b.total(), 5);
    }

    #[test]
    fn restarts_older_than_the_window_no_longer_count() {
        let t0 = Instant::now();
        let mut b = RestartBudget::new(RestartPolicy::OnFailure, 2, 10.0);
        let d = crashes(&mut b, t0, &[0, 1000, 5000]);
        assert_eq!(d[2], Decision::GiveUp(GiveUp::Limit));
        // 11 s on, the restart at 0.1 s has left the window, the one at 1.2 s not yet.
        let d = b.on_exit(t0 + ms(11_000), ExitKind::Crash, true);
        assert_eq!(
            d,
            Decision::Restart {
                after: ms(200),
                nth: 2
            }
        );
        let d = b.on_exit(t0 + ms(30_000), ExitKind::Crash, true);
        assert_eq!(
            d,
            Decision::Restart {
                after: ms(100),
                nth: 1
            }
        );
    }

    #[test]
    fn the_policy_decides_which_exits_are_restarted() {
        let now = Instant::now();
        let on_failure = || RestartBudget::new(RestartPolicy::OnFailure, 5, 60.0);
        let always = RestartBudget::new(RestartPolicy::Always, 5, 60.0);
        let never = RestartBudget::new(RestartPolicy::Never, 5, 60.0);
        let give_up = Decision::GiveUp(GiveUp::Policy);
        assert_eq!(on_failure().on_exit(now, ExitKind::Clean, true), give_up);
        assert!(matches!(
            always.clone().on_exit(now, ExitKind::Clean, true),
            Decision::Restart { .. }
        ));
        assert_eq!(never.clone().on_exit(now, ExitKind::Crash, true), give_up);
        // Not restartable (a recorder, the stream is over): never, whatever the policy.
        assert_eq!(always.clone().on_exit(now, ExitKind::Crash, false), give_up);
    }

    #[test]
    fn a_permanent_error_is_never_restarted() {
        let now = Instant::now();
        for policy in [RestartPolicy::OnFailure, RestartPolicy::Always] {
            let mut b = RestartBudget::new(policy, 5, 60.0);
            assert_eq!(
                b.on_exit(now, ExitKind::Permanent, true),
                Decision::GiveUp(GiveUp::Permanent)
            );
        }
    }

    #[test]
    fn exit_statuses_are_classified() {
        use std::os::unix::process::ExitStatusExt;
        let code = |c: i32| std::process::ExitStatus::from_raw(c << 8);
        assert_eq!(ExitKind::of(code(0)), ExitKind::Clean);
        assert_eq!(ExitKind::of(code(78)), ExitKind::Permanent);
        assert_eq!(ExitKind::of(code(1)), ExitKind::Crash);
        // SIGKILL.
        assert_eq!(
            ExitKind::of(std::process::ExitStatus::from_raw(9)),
            ExitKind::Crash
        );
    }
}
