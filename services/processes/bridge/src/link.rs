//! The one place where the fleet's typed settings become a Zenoh configuration: the
//! bridge, the desk's `--remote` commands and `launcher router` all call
//! [`zenoh_config`], so TLS, access control and the plain-TCP warning are the same
//! everywhere.

use crate::acl::AccessControl;
use anyhow::{anyhow, bail, Result};
use tms_config::{TlsFiles, Transport};

/// How long a client (a desk's command) waits at open for its first connection [ms].
pub const CLIENT_CONNECT_MS: u64 = 5000;

/// What a session is on the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Talks to routers and other peers directly; may listen (a rig's bridge).
    Peer,
    /// Talks to the one router it connects to; never listens (a desk).
    Client,
    /// Routes between the others (`launcher router`).
    Router,
}

impl From<tms_config::ZenohMode> for Role {
    fn from(m: tms_config::ZenohMode) -> Self {
        match m {
            tms_config::ZenohMode::Peer => Role::Peer,
            tms_config::ZenohMode::Client => Role::Client,
        }
    }
}

/// A session's settings, as typed values.
#[derive(Debug, Clone)]
pub struct Link<'a> {
    pub role: Role,
    pub connect: &'a [String],
    pub listen: &'a [String],
    /// Multicast and gossip scouting (peers and clients only).
    pub scouting: bool,
    /// With certificates, `tls/` endpoints are TLS with mutual authentication.
    pub tls: Option<&'a TlsFiles>,
    /// The router's access control (routers only).
    pub acl: Option<&'a AccessControl>,
    /// Name the endpoint lists in errors and warnings (`bridge.connect`, `--remote`).
    pub connect_key: &'a str,
    pub listen_key: &'a str,
}

impl Link<'_> {
    /// Whether any endpoint is `tls/` (checked endpoints).
    pub fn uses_tls(&self) -> bool {
        self.connect
            .iter()
            .chain(self.listen)
            .any(|e| e.starts_with("tls/"))
    }
}

/// Checks the endpoints (naming the key), warns of plain TCP off loopback, checks the
/// certificate files, and builds the Zenoh configuration.
pub fn zenoh_config(link: &Link) -> Result<zenoh::Config> {
    for (list, name) in [
        (link.connect, link.connect_key),
        (link.listen, link.listen_key),
    ] {
        for (i, e) in list.iter().enumerate() {
            let key = format!("{name}[{i}]");
            let ep = tms_config::parse_endpoint(&key, e)?;
            if ep.transport == Transport::Tls && link.tls.is_none() {
                bail!("{key} = {e:?}: a tls/ endpoint needs [fleet.tls] (ca, cert, key)");
            }
            if ep.plain_off_loopback() {
                tracing::warn!(
                    "{key} = {e:?}: plain TCP beyond loopback, unencrypted and unauthenticated: anyone on the path can read every alarm and forge one; use a tls/ endpoint with [fleet.tls] (deploy/README.md, \"A secured fleet\")"
                );
            }
        }
    }
    if link.role == Role::Client && !link.listen.is_empty() {
        bail!(
            "{}: a Zenoh client never listens (use mode = \"peer\")",
            link.listen_key
        );
    }
    let mut c = zenoh::Config::default();
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow!("zenoh configuration {key} = {value}: {e}"))
    };
    let mode = match link.role {
        Role::Peer => "peer",
        Role::Client => "client",
        Role::Router => "router",
    };
    set("mode", json(mode)?)?;
    set("connect/endpoints", json(link.connect)?)?;
    // Set even when empty: a peer otherwise listens on every interface, random port.
    set("listen/endpoints", json(link.listen)?)?;
    set("scouting/multicast/enabled", link.scouting.to_string())?;
    if link.role != Role::Router {
        set("scouting/gossip/enabled", link.scouting.to_string())?;
        set(
            "connect/retry",
            r#"{"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}"#.into(),
        )?;
        // A peer (a rig's bridge) opens at once and keeps retrying in the background.
        // A client (a desk's command) waits at most CLIENT_CONNECT_MS for its router:
        // beyond that the router is down or refused it (a TLS handshake it failed), and
        // the command says so instead of waiting forever; once connected it reconnects
        // by itself after an outage.
        let timeout_ms = match link.role {
            Role::Client => CLIENT_CONNECT_MS as i64,
            _ => -1,
        };
        set("connect/timeout_ms", timeout_ms.to_string())?;
        set("connect/exit_on_failure", "false".into())?;
    }
    if let Some(tls) = link.tls {
        tls.check_files()?;
        let path = |p: &std::path::Path| -> Result<String> {
            json(
                p.to_str()
                    .ok_or_else(|| anyhow!("{}: not a UTF-8 path", p.display()))?,
            )
        };
        let t = "transport/link/tls";
        set(&format!("{t}/root_ca_certificate"), path(&tls.ca)?)?;
        // Both ways: this side proves itself, and accepts only the fleet's CA.
        set(&format!("{t}/enable_mtls"), "true".into())?;
        set(&format!("{t}/verify_name_on_connect"), "true".into())?;
        set(&format!("{t}/connect_certificate"), path(&tls.cert)?)?;
        set(&format!("{t}/connect_private_key"), path(&tls.key)?)?;
        set(&format!("{t}/listen_certificate"), path(&tls.cert)?)?;
        set(&format!("{t}/listen_private_key"), path(&tls.key)?)?;
    }
    if let Some(acl) = link.acl {
        set("access_control", serde_json::to_string(acl)?)?;
    }
    Ok(c)
}

fn json(v: impl serde::Serialize) -> Result<String> {
    Ok(serde_json::to_string(&v)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link<'a>(connect: &'a [String], listen: &'a [String], what: &'a str) -> Link<'a> {
        let keys: (&'a str, &'a str) = match what {
            "bridge." => ("bridge.connect", "bridge.listen"),
            "router." => ("router.connect", "router.listen"),
            _ => ("--connect", "--listen"),
        };
        Link {
            role: Role::Peer,
            connect,
            listen,
            scouting: false,
            tls: None,
            acl: None,
            connect_key: keys.0,
            listen_key: keys.1,
        }
    }

    #[test]
    fn a_bad_endpoint_names_the_key() {
        let e = zenoh_config(&link(&["udp/1.2.3.4:5".into()], &[], "bridge.")).unwrap_err();
        assert!(e.to_string().contains("bridge.connect[0]"), "{e}");
        let e = zenoh_config(&link(&[], &["tcp/x".into()], "--")).unwrap_err();
        assert!(e.to_string().contains("--listen[0]"), "{e}");
        let e = zenoh_config(&link(&["tls/router:7447".into()], &[], "--")).unwrap_err();
        assert!(e.to_string().contains("needs [fleet.tls]"), "{e}");
        zenoh_config(&link(
            &["tcp/127.0.0.1:7447".into()],
            &["tcp/[::1]:0".into()],
            "",
        ))
        .unwrap();
    }

    #[test]
    fn tls_files_are_checked_before_zenoh_sees_them() {
        let dir = std::env::temp_dir().join(format!("tms-link-test-{}", std::process::id()));
        let tls = TlsFiles {
            ca: dir.join("ca.pem"),
            cert: dir.join("rig.pem"),
            key: dir.join("rig.key"),
        };
        let connect = ["tls/localhost:7447".to_string()];
        let mut l = link(&connect, &[], "bridge.");
        l.tls = Some(&tls);
        let e = zenoh_config(&l).unwrap_err();
        assert!(e.to_string().contains("fleet.tls.ca"), "{e}");
    }

    #[test]
    fn the_access_control_is_zenohs() {
        let acl = AccessControl::fleet("tms", &["rig-1".into()], &["alice".into()]);
        let mut l = link(&[], &[], "router.");
        l.role = Role::Router;
        l.acl = Some(&acl);
        // Zenoh parses it into its own types: a typo in a message name would fail here.
        let c = zenoh_config(&l).unwrap();
        let text = c.get_json("access_control").unwrap();
        assert!(text.contains("rig:rig-1"), "{text}");
        assert!(text.contains("\"default_permission\":\"deny\""), "{text}");
    }
}
