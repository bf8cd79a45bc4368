//! `launcher ack`, `shelve`, `unshelve`, `out-of-service`, `in-service`: an operator's
//! request to the running aggregator (which owns alarm state), over the pipeline's
//! operator service; the answer is the journaled event, which this command waits for.

use crate::rundir;
use anyhow::{bail, Context, Result};
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::{operator_action, text_field, AlarmMsg, Bus, OperatorMsg};
use tms_records::journal::{entry, Body};

/// What every operator command takes.
#[derive(clap::Args, Debug, Clone)]
pub struct OperatorArgs {
    /// The fault's alarm: 1..4 or its name (pump-clog, pump-degradation,
    /// fan-degradation, coolant-leak).
    #[arg(value_name = "FAULT", value_parser = crate::alarms::parse_fault)]
    pub fault: usize,
    /// Pipeline name [default: default].
    #[arg(long, default_value = "default")]
    pub name: String,
    /// Why, for the journal (at most 128 bytes).
    #[arg(long, default_value = "")]
    pub comment: String,
    /// Print the journaled answer as a JSON line.
    #[arg(long)]
    pub json: bool,
    /// Give up when the aggregator (with --remote: the rig) has not answered within
    /// this long [s].
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    #[command(flatten)]
    pub fleet: crate::fleet_operator::FleetTarget,
}

#[derive(clap::Args, Debug)]
pub struct ShelveArgs {
    #[command(flatten)]
    pub op: OperatorArgs,
    /// Shelve for this long (90s, 15m, 2h; at most [alarms] max_shelve_s, 8 h by
    /// default).
    #[arg(
        long = "for",
        value_name = "DURATION",
        required_unless_present = "one_shot"
    )]
    pub for_: Option<String>,
    /// Shelve until the alarm next clears (it must be active).
    #[arg(long, conflicts_with = "for_")]
    pub one_shot: bool,
}

/// Who is asking: the user name from the environment, and the uid.
fn who() -> (String, u32) {
    let uid = nix::unistd::getuid().as_raw();
    let name = ["USER", "LOGNAME"]
        .iter()
        .find_map(|k| std::env::var(k).ok().filter(|v| !v.is_empty()))
        .unwrap_or_else(|| format!("uid-{uid}"));
    (name, uid)
}

/// Sends the request until its journaled answer comes back; prints it. A refusal is an
/// error that says why.
pub fn request(op: &OperatorArgs, action: u32, duration_s: f64) -> Result<()> {
    if !op.fleet.remote.is_empty() {
        use tms_records::operator::ActionKind;
        let kind = match action {
            operator_action::ACK => ActionKind::Ack,
            operator_action::SHELVE => ActionKind::Shelve,
            operator_action::UNSHELVE => ActionKind::Unshelve,
            _ => bail!("--remote: a desk sends ack, shelve and unshelve only"),
        };
        return crate::fleet_operator::send(op, kind, duration_s.is_finite().then_some(duration_s));
    }
    if op.comment.len() > 128 {
        bail!("--comment: at most 128 bytes (got {})", op.comment.len());
    }
    // No pipeline file: an aggregator its launcher does not run (systemd) may still
    // answer; the aggregator checks the shelve's length against its own config too.
    let file = rundir::read(&op.name)?;
    if action == operator_action::SHELVE && duration_s.is_finite() {
        let max_s = file
            .as_ref()
            .and_then(|f| tms_config::Config::read(Some(&f.config)).ok())
            .map_or(tms_alarms::lifecycle::MAX_SHELVE_S, |c| {
                c.alarms.max_shelve_s
            });
        if duration_s > max_s {
            bail!("--for {duration_s} s: longer than the longest shelve, [alarms] max_shelve_s = {max_s} s");
        }
    }
    let (user, uid) = who();
    let id = tms_aggregator::new_run_id().0;
    let request = u64::from_le_bytes(id[8..16].try_into().unwrap_or_default());
    let msg = OperatorMsg {
        request,
        action,
        fault: op.fault as u32,
        duration_s,
        t_wall_ns: tms_aggregator::wall_ns().max(0) as u64,
        uid,
        user: text_field(&user),
        comment: text_field(&op.comment),
        ..OperatorMsg::default()
    };
    let bus = Bus::open(&op.name, &format!("operator-{}", std::process::id()))?;
    let answers = bus::subscriber(&bus.alarms()?, "alarms")?;
    let events = bus::listener(&bus.event("alarms")?, "alarms")?;
    let to_aggregator = bus::OperatorSender::open(&bus)?;
    let t0 = Instant::now();
    let mut sent_at: Option<Instant> = None;
    loop {
        if sent_at.is_none_or(|t| t.elapsed() > Duration::from_millis(250)) {
            // Again until answered: the aggregator acts on a request once.
            to_aggregator.send(msg)?;
            sent_at = Some(Instant::now());
        }
        update_connections(&answers);
        while let Some(m) = receive::<AlarmMsg>(&answers)? {
            if m.request != request {
                continue;
            }
            let e = entry(&m, &op.name).context("an answer of no known kind")?;
            if op.json {
                println!("{}", e.to_line());
            } else {
                println!("{}", e.human());
            }
            if let Body::Operator(r) = &e.body {
                if let Some(why) = &r.refusal {
                    bail!(
                        "{} {}: refused: {why} (the alarm is {}); journaled as event {}",
                        e.event,
                        r.diagnosis,
                        r.from,
                        e.event_seq
                    );
                }
            }
            return Ok(());
        }
        if t0.elapsed().as_secs_f64() > op.timeout {
            bail!(
                "the aggregator of pipeline `{}` did not answer within {} s (is it running? `launcher status --name {}`)",
                op.name,
                op.timeout,
                op.name
            );
        }
        bus::wait(&events, Duration::from_millis(50))?;
    }
}

pub fn shelve(a: ShelveArgs) -> Result<()> {
    let duration_s = match &a.for_ {
        Some(d) => tms_alarms::parse_duration_s(d).context("--for")?,
        None => f64::NAN,
    };
    if duration_s <= 0.0 {
        bail!("--for: a duration > 0 s");
    }
    request(&a.op, operator_action::SHELVE, duration_s)
}
