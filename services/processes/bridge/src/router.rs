//! `launcher router`: a Zenoh router with nothing but routing (no storage, no admin
//! plugins), for a fleet or a test without `zenohd`. Bridges and remote readers connect
//! to it; it forwards between them.

use anyhow::{bail, Result};
use std::time::Duration;
use tms_bus_schema::Shutdown;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Endpoint to listen on, `tcp/ADDR:PORT` (repeatable) [default: tcp/127.0.0.1:7447].
    #[arg(long)]
    pub listen: Vec<String>,
    /// Other routers to connect to, `tcp/HOST:PORT` (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let listen = if args.listen.is_empty() {
        vec![format!("tcp/127.0.0.1:{}", crate::DEFAULT_PORT)]
    } else {
        args.listen.clone()
    };
    for (i, e) in listen.iter().enumerate() {
        tms_config::check_endpoint(&format!("--listen[{i}]"), e)?;
    }
    for (i, e) in args.connect.iter().enumerate() {
        tms_config::check_endpoint(&format!("--connect[{i}]"), e)?;
    }
    let mut c = zenoh::Config::default();
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh configuration {key} = {value}: {e}"))
    };
    set("mode", "\"router\"".into())?;
    set("listen/endpoints", serde_json::to_string(&listen)?)?;
    set("connect/endpoints", serde_json::to_string(&args.connect)?)?;
    set("scouting/multicast/enabled", "false".into())?;

    let session = match crate::open(c) {
        Ok(s) => s,
        Err(e) => bail!("router on {}: {e:#}", listen.join(", ")),
    };
    eprintln!(
        "zenoh router {} listening on {}",
        session.zid(),
        listen.join(", ")
    );
    while !shutdown.requested() {
        std::thread::sleep(Duration::from_millis(100));
    }
    use zenoh::Wait;
    let _ = session.close().wait();
    Ok(())
}
