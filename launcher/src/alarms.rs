//! `launcher alarms`: the event journal of a pipeline, across its runs and rotated files,
//! filtered by time, run, fault and alarm state.

use crate::rundir;
use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;
use tms_alarms::{AlarmState, RunId};
use tms_records::journal::{parse, Entry, Filter};

/// Where a pipeline's journal is: the flag, the running pipeline's, the config's
/// `[pipeline] alarm_log`, else the state directory's.
#[derive(clap::Args, Debug, Clone)]
pub struct JournalArgs {
    /// Pipeline name [default: default].
    #[arg(long, default_value = "default")]
    pub name: String,
    /// The journal's active file, when it is not in the state directory (`start
    /// --alarm-log`, `[pipeline] alarm_log`).
    #[arg(long)]
    pub alarm_log: Option<PathBuf>,
    /// Read `[pipeline] alarm_log` from this configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl JournalArgs {
    pub fn active(&self) -> Result<PathBuf> {
        if let Some(p) = &self.alarm_log {
            return Ok(p.clone());
        }
        if let Some(f) = rundir::read(&self.name)? {
            return Ok(f.alarm_log);
        }
        if let Some(c) = &self.config {
            if let Some(p) = tms_config::Config::read(Some(c))?.pipeline.alarm_log {
                return Ok(p);
            }
        }
        Ok(tms_alarms::state_dir(|k| std::env::var_os(k), &self.name)?
            .join(tms_alarms::journal::ACTIVE))
    }
}

#[derive(clap::Args, Debug)]
pub struct AlarmsArgs {
    #[command(flatten)]
    pub journal: JournalArgs,
    /// Events at or after T: RFC 3339 (2026-12-14T10:15:30Z) or a duration ago (90s,
    /// 15m, 2h, 1d).
    #[arg(long, value_name = "T")]
    pub since: Option<String>,
    /// Events at or before T (as --since).
    #[arg(long, value_name = "T")]
    pub until: Option<String>,
    /// Events of this run only (the run id `start` prints, `status` shows).
    #[arg(long, value_name = "RUN")]
    pub run: Option<RunId>,
    /// Events about this fault: 1..4 or its name (pump-clog, pump-degradation,
    /// fan-degradation, coolant-leak).
    #[arg(long, value_name = "F", value_parser = parse_fault)]
    pub fault: Option<usize>,
    /// Events after which their fault's alarm is in this state: normal,
    /// unacknowledged, acknowledged, rtn-unacknowledged, shelved, out-of-service.
    #[arg(long, value_name = "S")]
    pub state: Option<AlarmState>,
    /// Journal lines as they are (JSON), instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// A fault 1..4 or its name.
pub fn parse_fault(s: &str) -> Result<usize, String> {
    tms_plant::Fault::parse(s)
        .map(tms_plant::Fault::number)
        .ok_or_else(|| {
            format!(
                "`{s}` is not a fault: 1..4 or one of {}",
                tms_plant::Fault::ALL.map(tms_plant::Fault::name).join(", ")
            )
        })
}

/// Every line of the journal whose active file is `active`, oldest first. A partial
/// last line (a write under way) is left out.
pub fn read(active: &std::path::Path) -> Result<Vec<Entry>> {
    let mut out = Vec::new();
    for f in tms_aggregator::journal_files(active)? {
        let text =
            std::fs::read_to_string(&f).with_context(|| format!("cannot read {}", f.display()))?;
        out.extend(parse(&text, &f.display().to_string())?.entries);
    }
    Ok(out)
}

pub fn run(args: AlarmsArgs) -> Result<()> {
    let now_ns = tms_aggregator::wall_ns();
    let instant = |flag: &str, v: &Option<String>| -> Result<Option<i128>> {
        v.as_deref()
            .map(|s| tms_alarms::parse_instant(s, now_ns))
            .transpose()
            .with_context(|| format!("--{flag}"))
    };
    let filter = Filter {
        since_ns: instant("since", &args.since)?,
        until_ns: instant("until", &args.until)?,
        run: args.run,
        fault: args.fault,
        state: args.state,
    };
    let active = args.journal.active()?;
    let entries = read(&active)?;
    let mut out = std::io::stdout().lock();
    if entries.is_empty() && !args.json {
        writeln!(
            out,
            "no journal at {} (pipeline `{}` never ran here, or its journal is elsewhere: --alarm-log)",
            active.display(),
            args.journal.name
        )?;
        return Ok(());
    }
    if !args.json {
        writeln!(
            out,
            "{:<30}  {:<8}  {:>6}  {:<18}  event",
            "time (UTC)", "run", "seq", "alarm"
        )?;
    }
    for e in entries.iter().filter(|e| filter.matches(e)) {
        if args.json {
            writeln!(out, "{}", e.to_line())?;
            continue;
        }
        let alarm = e
            .faults()
            .first()
            .and_then(|f| e.alarm_state.get(f - 1))
            .map_or("-", |s| s.name());
        let run = e.run.to_string();
        writeln!(
            out,
            "{:<30}  {:<8}  {:>6}  {:<18}  {}",
            e.time,
            &run[..8],
            e.event_seq,
            alarm,
            e.human()
        )?;
    }
    Ok(())
}
