//! The live view (`launcher service view`, started by `launcher start --view`): the
//! pipeline's view taps served over the Foxglove WebSocket protocol (subprotocol
//! `foxglove.sdk.v1`), for Foxglove, Lichtblick or any client of the protocol.
//!
//! It reads only what cannot hold the pipeline back: the decimated taps of the samples
//! and of the aggregator's decisions (`tms_bus_schema::tap`, 50 Hz, safe overflow) and
//! the alarm and health services (safe overflow). The server queues a bounded backlog
//! per client and drops a slow client's oldest messages, so a client that never reads
//! costs the view some memory and the pipeline nothing. The channels are those of
//! `tms_records::channels` (JSON with a JSON Schema each), with the feed time as log
//! time, the same as an MCAP file of the run: the layout in `deploy/` opens both.

pub mod frames;

use anyhow::{anyhow, Context, Result};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};
use frames::{Frames, Out};
use std::sync::Arc;
use std::time::Duration;
use tms_bus_schema::bus::{self, receive, update_connections, Sub};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::{
    qos, role, state, AlarmMsg, Bus, HealthMsg, Heartbeat, ObserverFrame, Process, SensorSample,
    Shutdown,
};
use tms_config::Config;
use tms_records::channels::{log_time_ns, Channel, MESSAGE_ENCODING, SCHEMA_ENCODING};

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct Args {
    #[command(flatten)]
    #[serde(flatten)]
    pub pipeline: tms_bus_schema::process::PipelineArgs,
}

impl Args {
    /// What the view refuses before it runs: a configuration without `[view] listen`.
    pub fn check(&self) -> Result<()> {
        listen(&Config::load(self.pipeline.config.as_deref())?.config).map(|_| ())
    }
}

fn listen(c: &Config) -> Result<std::net::SocketAddr> {
    c.view
        .listen
        .ok_or_else(|| anyhow!("[view] listen is not set: the view has no address to serve"))
}

/// Messages kept per client before its oldest are dropped: 5 s of the taps.
const CLIENT_BACKLOG: usize = 2048;
/// After the end of the stream the view serves this long, then exits [ms].
const LINGER_MS: u64 = 1000;

/// The bus side: the four topics the view reads, and the tap's wake-up.
struct Taps {
    samples: Sub<SensorSample>,
    observers: Sub<ObserverFrame>,
    alarms: Sub<AlarmMsg>,
    health: Sub<HealthMsg>,
    wake: bus::Lis,
}

impl Taps {
    fn open(bus: &Bus) -> Result<Self> {
        Ok(Self {
            samples: bus::subscriber(&bus.sample_tap()?, "tap/samples")?,
            observers: bus::subscriber(&bus.observer_tap()?, "tap/observers")?,
            alarms: bus::subscriber(&bus.alarms()?, "alarms")?,
            health: bus::subscriber(&bus.health()?, "health")?,
            wake: bus::listener(&bus.event("tap")?, "tap")?,
        })
    }

    /// Everything that arrived, as the view's messages; how many bus messages it read.
    fn drain(&self, frames: &mut Frames, out: &mut Vec<Out>) -> Result<u64> {
        let now = monotonic_ns();
        let mut n = 0;
        while let Some(s) = receive(&self.samples)? {
            out.extend(frames.sample(&s));
            n += 1;
        }
        while let Some(f) = receive(&self.observers)? {
            out.extend(frames.observers(&f, now));
            n += 1;
        }
        while let Some(a) = receive(&self.alarms)? {
            out.extend(frames.alarm(&a, now));
            n += 1;
        }
        while let Some(h) = receive(&self.health)? {
            out.push(frames.health(&h));
            n += 1;
        }
        Ok(n)
    }

    fn update(&self) {
        update_connections(&self.samples);
        update_connections(&self.observers);
        update_connections(&self.alarms);
        update_connections(&self.health);
    }
}

/// The Foxglove channels, in [`Channel::LIVE`] order.
fn channels(ctx: &Arc<foxglove::Context>) -> Result<Vec<Arc<RawChannel>>> {
    Channel::LIVE
        .iter()
        .map(|c| {
            let d = c.def();
            ChannelBuilder::new(&d.topic)
                .context(ctx)
                .message_encoding(MESSAGE_ENCODING)
                .schema(Schema::new(
                    d.schema_name,
                    SCHEMA_ENCODING,
                    d.schema.into_bytes(),
                ))
                .build_raw()
                .with_context(|| format!("channel {}", d.topic))
        })
        .collect()
}

fn publish(channels: &[Arc<RawChannel>], o: &Out) {
    let Some(i) = Channel::LIVE.iter().position(|c| *c == o.channel) else {
        return;
    };
    let log_time = log_time_ns(o.t_s).ok();
    channels[i].log_with_meta(&o.json, PartialMetadata { log_time });
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.pipeline.config.as_deref())?;
    let addr = listen(&setup.config)?;
    if !addr.ip().is_loopback() {
        tracing::warn!(
            "[view] listen = {addr} is not loopback: the Foxglove protocol has no authentication, anyone who reaches it sees this pipeline (prefer an SSH tunnel to 127.0.0.1)"
        );
    }
    let name = &args.pipeline.name;
    let bus = Bus::open(name, "view")?;
    let taps = Taps::open(&bus)?;
    let mut hb = Heartbeat::new(&bus, Process::View.name(), role::VIEW, 0)?;
    let ctx = foxglove::Context::new();
    let channels = channels(&ctx)?;
    let server = ctx
        .websocket_server()
        .name(format!("tms-fdd {name}"))
        .bind(addr.ip().to_string(), addr.port())
        .message_backlog_size(CLIENT_BACKLOG)
        .start_blocking()
        .map_err(|e| anyhow!("view: cannot serve on {addr}: {e}"))?;
    tracing::info!("view of pipeline `{name}` on ws://{addr} (Foxglove WebSocket)");
    hb.set_state(state::RUNNING);
    let mut frames = Frames::new(name);
    let mut out = Vec::new();
    let mut ended_at = None;
    while !shutdown.requested() {
        bus::wait(&taps.wake, Duration::from_millis(qos::HEARTBEAT_MS))?;
        taps.update();
        let n = taps.drain(&mut frames, &mut out)?;
        for o in out.drain(..) {
            publish(&channels, &o);
        }
        hb.status.samples_in += n;
        hb.status.samples_out += n;
        hb.tick();
        let now = monotonic_ns();
        if frames.ended && *ended_at.get_or_insert(now) + LINGER_MS * 1_000_000 < now {
            break;
        }
    }
    // Not waiting for the clients' closing handshakes: one that never reads would hold
    // the exit; the process ends its connections.
    server.stop().detach_all();
    hb.set_state(state::DONE);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rendered_command_line_parses_back_into_the_same_args() {
        let args = Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "rig-1".into(),
                config: Some("/etc/tms-fdd/config.toml".into()),
            },
        };
        let argv = tms_bus_schema::to_argv(&args).unwrap();
        assert_eq!(tms_bus_schema::from_argv::<Args>(&argv).unwrap(), args);
    }

    #[test]
    fn a_config_without_an_address_is_refused_with_the_key() {
        let e = listen(&Config::default()).unwrap_err().to_string();
        assert!(e.contains("[view] listen"), "{e}");
        let mut c = Config::default();
        c.view.listen = Some("127.0.0.1:0".parse().unwrap());
        assert_eq!(listen(&c).unwrap().port(), 0);
    }
}
