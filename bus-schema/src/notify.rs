//! systemd's service notification protocol (sd_notify(3)) for a `Type=notify` unit:
//! READY=1 when the process can be connected to, WATCHDOG=1 from its loop (so systemd
//! restarts a process whose loop hung, `WatchdogSec=`), STATUS= in `systemctl status`,
//! STOPPING=1 on the way out. Outside systemd (`NOTIFY_SOCKET` unset) it does nothing.
//!
//! The pacing ([`WatchdogPace`]) is pure, on an injected clock; [`Systemd`] sends.

use std::time::Duration;

/// When the next WATCHDOG=1 is due: every half of the watchdog timeout, as sd_watchdog_enabled(3)
/// advises, so that one late loop iteration is not a restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WatchdogPace {
    period_ns: u64,
    last_ns: Option<u64>,
}

impl WatchdogPace {
    /// For a watchdog timeout (`WATCHDOG_USEC`); a zero timeout is taken as 1 ms.
    pub fn new(timeout: Duration) -> Self {
        let ns = u64::try_from(timeout.as_nanos())
            .unwrap_or(u64::MAX)
            .max(1_000_000);
        Self {
            period_ns: ns / 2,
            last_ns: None,
        }
    }

    /// The interval between two keep-alives [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// True when a keep-alive is due at `now_ns` (the first call always is); it counts
    /// as sent.
    pub fn due(&mut self, now_ns: u64) -> bool {
        match self.last_ns {
            Some(last) if now_ns.saturating_sub(last) < self.period_ns => false,
            _ => {
                self.last_ns = Some(now_ns);
                true
            }
        }
    }
}

/// The notify socket of a process run by systemd (None outside it).
#[derive(Debug)]
pub struct Systemd {
    watchdog: Option<WatchdogPace>,
    ready: bool,
}

/// The variables systemd sets for one unit's main process: a child must not inherit them
/// (it would speak for the unit, and `WATCHDOG_PID` would not be its own).
pub const ENV: [&str; 3] = ["NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"];

impl Systemd {
    /// From the environment systemd sets; None when not run as a `Type=notify` unit.
    pub fn from_env() -> Option<Self> {
        std::env::var_os("NOTIFY_SOCKET")?;
        Some(Self {
            watchdog: sd_notify::watchdog_enabled().map(WatchdogPace::new),
            ready: false,
        })
    }

    /// Whether systemd watches this process's loop (`WatchdogSec=` set).
    pub fn watchdog(&self) -> Option<WatchdogPace> {
        self.watchdog
    }

    /// READY=1 (once) with a status line.
    pub fn ready(&mut self, status: &str) {
        if !self.ready {
            self.ready = true;
            self.send(&[
                sd_notify::NotifyState::Ready,
                sd_notify::NotifyState::Status(status),
            ]);
        }
    }

    /// STATUS= only.
    pub fn status(&self, status: &str) {
        self.send(&[sd_notify::NotifyState::Status(status)]);
    }

    /// WATCHDOG=1 when due: call it from the loop, however often.
    pub fn tick(&mut self, now_ns: u64) {
        if self.watchdog.as_mut().is_some_and(|w| w.due(now_ns)) {
            self.send(&[sd_notify::NotifyState::Watchdog]);
        }
    }

    /// STOPPING=1 with a status line.
    pub fn stopping(&self, status: &str) {
        self.send(&[
            sd_notify::NotifyState::Stopping,
            sd_notify::NotifyState::Status(status),
        ]);
    }

    fn send(&self, states: &[sd_notify::NotifyState]) {
        // A notify socket that went away (systemd restarting) is no reason to stop the
        // pipeline: the watchdog then restarts us if it matters.
        if let Err(e) = sd_notify::notify(states) {
            tracing::debug!("sd_notify: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_keep_alive_comes_every_half_timeout_and_not_more_often() {
        let mut w = WatchdogPace::new(Duration::from_secs(2));
        assert_eq!(w.period_ns(), 1_000_000_000);
        assert!(w.due(5), "the first call sends at once");
        assert!(!w.due(5 + 999_999_999));
        assert!(w.due(5 + 1_000_000_000));
        // A loop that stalled for 10 s sends once when it comes back, not ten times.
        assert!(w.due(11_000_000_005));
        assert!(!w.due(11_000_000_006));
    }

    #[test]
    fn a_zero_timeout_is_not_a_busy_loop() {
        let mut w = WatchdogPace::new(Duration::ZERO);
        assert_eq!(w.period_ns(), 500_000);
        assert!(w.due(0));
        assert!(!w.due(400_000));
    }
}
