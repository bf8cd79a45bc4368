//! `launcher router`: a Zenoh router with nothing but routing (no storage, no admin
//! plugins), for a fleet or a test without `zenohd`. Bridges and remote readers connect
//! to it; it forwards between them. With `[fleet.tls]` in its `--config` it is the
//! fleet's gate: TLS with mutual authentication, and access control ([`crate::acl`])
//! that admits the rigs and desks of `[router]` by their certificates and denies
//! everything else.

use crate::acl::AccessControl;
use anyhow::{bail, Context, Result};
use std::time::Duration;
use tms_bus_schema::Shutdown;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Endpoint to listen on, `tls/ADDR:PORT` or `tcp/ADDR:PORT` (repeatable); replaces
    /// `[router] listen` [default: tcp/127.0.0.1:7447].
    #[arg(long)]
    pub listen: Vec<String>,
    /// Other routers to connect to, `tls/HOST:PORT` or `tcp/HOST:PORT` (repeatable);
    /// replaces `[router] connect`.
    #[arg(long)]
    pub connect: Vec<String>,
    /// TOML with `[fleet.tls]` (the router's CA, certificate and key) and `[router]`
    /// (listen, connect, the rigs and desks it admits); `[bridge] key_prefix` names the
    /// keys it guards.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let config = tms_config::Config::read(args.config.as_deref())?;
    let rc = &config.router;
    let pick = |flag: &Vec<String>, conf: &Vec<String>| {
        if flag.is_empty() {
            conf.clone()
        } else {
            flag.clone()
        }
    };
    let mut listen = pick(&args.listen, &rc.listen);
    if listen.is_empty() {
        listen = vec![format!("tcp/127.0.0.1:{}", crate::DEFAULT_PORT)];
    }
    let connect = pick(&args.connect, &rc.connect);
    let checked = tms_config::RouterConfig {
        listen: listen.clone(),
        connect: connect.clone(),
        ..rc.clone()
    };
    checked
        .check_admits(&config.fleet)
        .with_context(|| match &args.config {
            Some(p) => format!("router config {}", p.display()),
            None => "router".into(),
        })?;
    let acl = config
        .fleet
        .tls
        .as_ref()
        .map(|_| AccessControl::fleet(&config.bridge.key_prefix, &rc.rigs, &rc.desks));
    let c = crate::link::zenoh_config(&crate::link::Link {
        role: crate::link::Role::Router,
        connect: &connect,
        listen: &listen,
        scouting: false,
        tls: config.fleet.tls.as_ref(),
        acl: acl.as_ref(),
        connect_key: if args.connect.is_empty() {
            "router.connect"
        } else {
            "--connect"
        },
        listen_key: if args.listen.is_empty() {
            "router.listen"
        } else {
            "--listen"
        },
    })?;
    let session = match crate::open(c) {
        Ok(s) => s,
        Err(e) => bail!("router on {}: {e:#}", listen.join(", ")),
    };
    eprintln!(
        "zenoh router {} listening on {}{}",
        session.zid(),
        listen.join(", "),
        match &acl {
            Some(_) => format!(
                "; TLS with client certificates, access control: rigs [{}], desks [{}], all else denied",
                rc.rigs.join(", "),
                rc.desks.join(", ")
            ),
            None => "; no TLS, no access control".into(),
        }
    );
    while !shutdown.requested() {
        std::thread::sleep(Duration::from_millis(100));
    }
    use zenoh::Wait;
    let _ = session.close().wait();
    Ok(())
}
