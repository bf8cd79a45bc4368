//! The aggregator's command line (`launcher service aggregator ...`).

use std::path::PathBuf;

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct Args {
    #[command(flatten)]
    #[serde(flatten)]
    pub pipeline: tms_bus_schema::process::PipelineArgs,
    /// Thresholds from the first S seconds of the stream (the paper's protocol) [s].
    #[arg(long, default_value_t = 4.0)]
    pub baseline_s: f64,
    /// The event journal's active file (JSON lines; rotated files beside it)
    /// [default: journal.jsonl in the state directory: $STATE_DIRECTORY/<name> under
    /// systemd, else $XDG_STATE_HOME/tms-fdd/<name>, else ~/.local/state/tms-fdd/<name>].
    #[arg(long)]
    pub alarm_log: Option<PathBuf>,
    /// This run's id (`launcher start` makes one per start); a fresh aggregator without
    /// one makes its own, a resumed one keeps its predecessor's.
    #[arg(long)]
    pub run: Option<tms_alarms::RunId>,
    /// Wait for this many alarm subscribers before starting the stream (the launcher
    /// that prints the events counts as one), and after its end for as many of them to say
    /// they read it (`alarms/read`; at most 10 s): a publisher's samples go with it.
    #[arg(long, default_value_t = 0)]
    pub alarm_subscribers: usize,
    /// Thresholds from this calibration file instead of the baseline; detection armed
    /// once the first window is full.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Wait for a recorder (`launcher start --record`) before starting the stream.
    #[arg(long)]
    pub wait_recorder: bool,
    /// Write a JSON summary (counters, thresholds, latency percentiles) here at the end.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Keep what a restarted aggregator needs (position, thresholds, event count) here.
    #[arg(long)]
    pub state: Option<PathBuf>,
    /// Take over a running pipeline (this aggregator was restarted): no start
    /// handshake, thresholds and position from --state, residuals its predecessor had
    /// not decided from the workers' history; windows refill before anyone votes.
    #[arg(long)]
    pub resume: bool,
    /// Resume (as --resume) if the pipeline's source is running (its heartbeat is fresh
    /// and says running), start afresh otherwise: for a service manager that restarts
    /// the aggregator on its own (deploy/systemd).
    #[arg(long)]
    pub resume_if_running: bool,
}

impl Args {
    /// What the aggregator would refuse before it runs: its configuration, a calibration
    /// that does not fit it (the check `diagnose` and `start` make).
    pub fn check(&self) -> anyhow::Result<()> {
        let setup = tms_config::Config::load(self.pipeline.config.as_deref())?;
        if let Some(p) = &self.calibration {
            setup.calibration(p)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    fn round_trip(args: &Args) -> Args {
        tms_bus_schema::from_argv(&tms_bus_schema::to_argv(args).unwrap()).unwrap()
    }

    #[test]
    fn the_rendered_command_line_parses_back_into_the_same_args() {
        let args = Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "agg".into(),
                config: Some("/run/config.toml".into()),
            },
            baseline_s: 3.0,
            alarm_log: Some("/var/lib/tms-fdd/alarms.jsonl".into()),
            run: Some("0190f2a4-1b2c-7d3e-8f40-123456789abc".parse().unwrap()),
            alarm_subscribers: 1,
            calibration: Some("/etc/tms-fdd/calibration.toml".into()),
            wait_recorder: true,
            summary: Some("/run/summary.json".into()),
            state: Some("/run/aggregator-state.json".into()),
            resume: true,
            resume_if_running: true,
        };
        assert_eq!(round_trip(&args), args);
        let plain = Args {
            calibration: None,
            alarm_log: None,
            run: None,
            wait_recorder: false,
            summary: None,
            state: None,
            resume: false,
            resume_if_running: false,
            ..args
        };
        assert_eq!(round_trip(&plain), plain);
    }
}
