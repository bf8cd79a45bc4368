//! The fleet view over Zenoh.
//!
//! - [`service`]: the bridge process (`launcher service bridge`). It subscribes to one
//!   pipeline's alarm and health services on the iceoryx2 bus and republishes each event
//!   on Zenoh under `<prefix>/<pipeline>/alarms` and `.../health`, as JSON: the record of
//!   a local `launcher tail --json` plus `pipeline`, `host`, `session` (this bridge
//!   process), `bridge_seq` (per key and session) and, for alarms, the aggregator's
//!   `event_seq` and `t_pub_mono_ns`. Alarms go reliable with congestion control
//!   `Block` (never dropped while the link is up); health may drop. It announces itself
//!   on `.../bridge` (at start and every second, with the last `event_seq` it knows) and
//!   answers the queries `.../alarms/recent` (the last `history` alarms) and
//!   `.../status` (each process's level and the last event).
//! - [`remote`]: the reader on another host (`launcher tail --remote`, `launcher status
//!   --remote`): sees a gap in `event_seq` (a link outage, a restarted bridge) and
//!   fetches what it missed from `.../alarms/recent`.
//! - [`router`]: a minimal Zenoh router (`launcher router`) for a fleet without `zenohd`,
//!   with the fleet's access control ([`acl`]) when it runs TLS.
//! - [`link`]: the one place the Zenoh configuration is made, TLS included.
//! - [`operator`]: operator actions over the fleet, the desk's side (`launcher ack
//!   --remote`) and the rig's (the bridge records them in `operator-actions.jsonl`).
//! - [`certs`]: a test CA and certificates for a fleet (`launcher fleet-certs`).

pub mod acl;
pub mod certs;
pub mod link;
pub mod operator;
pub mod remote;
pub mod router;
pub mod service;

use anyhow::{anyhow, bail, Result};

pub use service::{run, Args};
pub use zenoh;

/// Zenoh's usual port.
pub const DEFAULT_PORT: u16 = 7447;

/// The keys of one pipeline under a prefix.
#[derive(Debug, Clone)]
pub struct Keys {
    /// `<prefix>/<pipeline>`.
    pub base: String,
    pub alarms: String,
    pub health: String,
    pub bridge: String,
    pub recent: String,
    pub status: String,
    /// Operator actions to the rig: `.../operator/<desk>`; this is the wildcard over desks.
    pub operator: String,
    /// The rig's receipts of operator actions.
    pub actions: String,
}

impl Keys {
    /// Where desk `desk` puts its operator actions for this pipeline.
    pub fn operator_of(&self, desk: &str) -> String {
        format!("{}/operator/{desk}", self.base)
    }

    /// `pipeline` may be `*` (every pipeline) on the reading side.
    pub fn new(prefix: &str, pipeline: &str) -> Self {
        let base = format!("{prefix}/{pipeline}");
        Self {
            alarms: format!("{base}/alarms"),
            health: format!("{base}/health"),
            bridge: format!("{base}/bridge"),
            recent: format!("{base}/alarms/recent"),
            status: format!("{base}/status"),
            operator: format!("{base}/operator/*"),
            actions: format!("{base}/actions"),
            base,
        }
    }
}

/// Opens a session; the error says which endpoints.
pub fn open(config: zenoh::Config) -> Result<zenoh::Session> {
    use zenoh::Wait;
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("cannot open a Zenoh session: {e}"))
}

/// Whether the session has at least one router or peer connected.
pub fn connected(session: &zenoh::Session) -> bool {
    use zenoh::Wait;
    let info = session.info();
    info.routers_zid().wait().next().is_some() || info.peers_zid().wait().next().is_some()
}

/// Waits up to `limit` for a first connection; false if none came.
pub fn wait_connected(session: &zenoh::Session, limit: std::time::Duration) -> bool {
    let t0 = std::time::Instant::now();
    while t0.elapsed() < limit {
        if connected(session) {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    connected(session)
}

/// 16 hex digits from the process's randomly seeded hasher, the pid and the time: a
/// bridge session (a restarted bridge is a new one), a desk's request.
pub fn random_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_u64(tms_bus_schema::clock::monotonic_ns());
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    format!("{:016x}", h.finish())
}

/// This host's name (`/proc/sys/kernel/hostname`).
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".into())
}

/// A glob over pipeline names: `*` any run of characters, `?` one character.
pub fn glob_match(pattern: &str, name: &str) -> bool {
    let p: Vec<char> = pattern.chars().collect();
    let n: Vec<char> = name.chars().collect();
    // Iterative matching with backtracking to the last `*`.
    let (mut i, mut j) = (0, 0);
    let (mut star, mut mark) = (None, 0);
    while j < n.len() {
        if i < p.len() && (p[i] == '?' || p[i] == n[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some(i);
            mark = j;
            i += 1;
        } else if let Some(s) = star {
            i = s + 1;
            mark += 1;
            j = mark;
        } else {
            return false;
        }
    }
    while i < p.len() && p[i] == '*' {
        i += 1;
    }
    i == p.len()
}

/// Checks a `--pipeline` glob: pipeline-name characters and `*`, `?`.
pub fn check_glob(pattern: &str) -> Result<()> {
    if pattern.is_empty()
        || !pattern
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '*' | '?'))
    {
        bail!("--pipeline {pattern:?}: a glob of letters, digits, `-`, `*` and `?`");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs() {
        assert!(glob_match("fleet-*", "fleet-1-2"));
        assert!(glob_match("*", "x"));
        assert!(glob_match("a?c", "abc"));
        assert!(!glob_match("fleet-*", "rig-1"));
        assert!(glob_match("*-b-*", "a-b-c"));
        assert!(!glob_match("a", "ab"));
        assert!(check_glob("fleet-*").is_ok());
        assert!(check_glob("a/b").is_err());
    }
}
