//! `launcher tail`: the alarm and health events of a running pipeline, or of remote ones.

use crate::pipeline;
use crate::rundir;
use anyhow::{bail, Result};
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::{alarm_kind, AlarmMsg, Bus, Shutdown};

#[derive(clap::Args, Debug)]
pub struct TailArgs {
    #[arg(long, default_value = "default")]
    pub name: String,
    /// JSON lines (the keys of `diagnose --json`).
    #[arg(long)]
    pub json: bool,
    /// Keep printing new events until the stream ends (or Ctrl-C); with --remote, until
    /// Ctrl-C, --timeout or --count (one pipeline's end does not end it).
    #[arg(long)]
    pub follow: bool,
    /// Exit after N events that are not health events (alarms, operator actions, the
    /// alarm lifecycle's events).
    #[arg(long)]
    pub count: Option<usize>,
    /// No health events.
    #[arg(long)]
    pub alarms_only: bool,
    /// Exit after this many seconds.
    #[arg(long)]
    pub timeout: Option<f64>,
    #[command(flatten)]
    pub remote: crate::status::RemoteArgs,
}

/// Prints the recent events (up to the alarm and health services' history) and, with
/// --follow, new ones as they come.
pub fn tail(args: TailArgs) -> Result<()> {
    if !args.remote.remote.is_empty() {
        return tms_bridge::remote::tail(tms_bridge::remote::TailOptions {
            remote: args.remote.remote()?,
            json: args.json,
            follow: args.follow,
            count: args.count,
            alarms_only: args.alarms_only,
            timeout: args.timeout,
        });
    }
    if rundir::read(&args.name)?.is_none() {
        bail!("no pipeline named `{}` is running", args.name);
    }
    let shutdown = Shutdown::install()?;
    let bus = Bus::open(&args.name, &format!("tail-{}", std::process::id()))?;
    let alarms = bus.alarms()?;
    let sub = bus::subscriber(&alarms, "alarms")?;
    let health = bus::subscriber(&bus.health()?, "health")?;
    let events = bus::listener(&bus.event("alarms")?, "alarms")?;
    let t0 = Instant::now();
    let deadline = args
        .timeout
        .map(|s| t0 + Duration::from_secs_f64(s.max(0.0)));
    let mut printed = 0usize;
    // History arrives on connection: without --follow, read what comes within a moment.
    let settle = Duration::from_millis(300);
    loop {
        update_connections(&sub);
        update_connections(&health);
        while let Some(h) = receive::<tms_bus_schema::HealthMsg>(&health)? {
            // The aggregator's own health changes are journaled: they come with the
            // journal's fields on the alarm service.
            if !args.alarms_only && h.reporter != tms_bus_schema::role::AGGREGATOR {
                let rec = tms_records::health_record(&h);
                pipeline::Line::Health(&rec).print(args.json);
            }
        }
        while let Some(m) = receive::<AlarmMsg>(&sub)? {
            if m.kind == alarm_kind::END_OF_STREAM {
                return Ok(());
            }
            let Some(e) = tms_records::journal::entry(&m, &args.name) else {
                continue;
            };
            if e.event == "health" {
                if !args.alarms_only {
                    pipeline::Line::Event(&e).print(args.json);
                }
                continue;
            }
            pipeline::Line::Event(&e).print(args.json);
            printed += 1;
            if args.count.is_some_and(|c| printed >= c) {
                return Ok(());
            }
        }
        if shutdown.requested()
            || deadline.is_some_and(|d| Instant::now() >= d)
            || (!args.follow && t0.elapsed() >= settle)
        {
            return Ok(());
        }
        if args.follow && rundir::read(&args.name)?.is_none() {
            return Ok(());
        }
        let _ = bus::wait(&events, Duration::from_millis(50));
    }
}
