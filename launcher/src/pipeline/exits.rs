//! Child exits wake the supervisor: SIGCHLD, turned by a thread into a notification on the
//! event the supervisor sleeps on (a signal handler may not notify: that is not
//! async-signal-safe). So the supervisor sleeps up to an idle heartbeat period and still
//! sees a dead child at once.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tms_bus_schema::bus;
use tms_bus_schema::qos;
use tms_bus_schema::Bus;

pub struct ChildExits {
    handle: signal_hook::iterator::Handle,
    thread: Option<JoinHandle<()>>,
}

impl ChildExits {
    /// Notifies pipeline `name`'s `alarms` event on every SIGCHLD of this process, until
    /// dropped. Without it (a thread or a port that could not be made) the supervisor
    /// still sees exits at its timeout.
    pub fn watch(name: &str) -> std::io::Result<Self> {
        let mut signals = signal_hook::iterator::Signals::new([signal_hook::consts::SIGCHLD])?;
        let handle = signals.handle();
        let name = name.to_string();
        let thread = std::thread::Builder::new()
            .name("child-exits".into())
            .spawn(move || {
                let node = format!("launcher-{}-exits", std::process::id());
                let Ok(bus) = Bus::open(&name, &node) else {
                    return;
                };
                let Ok(wake) = bus
                    .event("alarms")
                    .and_then(|e| bus::notifier(&e, "alarms"))
                else {
                    return;
                };
                for _ in signals.forever() {
                    bus::notify(&wake);
                }
            })?;
        Ok(Self {
            handle,
            thread: Some(thread),
        })
    }
}

impl Drop for ChildExits {
    fn drop(&mut self) {
        self.handle.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How long the supervisor may sleep when nothing wakes it (events and child exits do):
/// until the first of `due` (a restart's backoff, a clean exit's decision, systemd's
/// watchdog) passes, at least 1 ms, at most an idle heartbeat period.
pub fn sleep_for(now: Instant, due: impl IntoIterator<Item = Instant>) -> Duration {
    let idle = Duration::from_millis(qos::IDLE_HEARTBEAT_MS);
    due.into_iter()
        .map(|t| t.saturating_duration_since(now))
        .min()
        .unwrap_or(idle)
        .clamp(Duration::from_millis(1), idle)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_sleeps_until_the_first_timer_and_at_most_an_idle_period() {
        let now = Instant::now();
        let ms = Duration::from_millis;
        assert_eq!(sleep_for(now, []), ms(qos::IDLE_HEARTBEAT_MS));
        assert_eq!(sleep_for(now, [now + ms(300), now + ms(120)]), ms(120));
        assert_eq!(
            sleep_for(now, [now + ms(60_000)]),
            ms(qos::IDLE_HEARTBEAT_MS)
        );
        assert_eq!(sleep_for(now + ms(5), [now]), ms(1), "one already past");
    }
}
