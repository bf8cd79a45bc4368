//! `launcher start`: the live pipeline, in the foreground or detached.

use crate::common::{load_setup, parse_fault, FaultChoice};
use crate::pipeline::{self, Spec};
use crate::rundir;
use crate::status::read_statuses;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tms_bus_schema::{state, Process, Shutdown};
use tms_config::{PipelineConfig, SourceKind};
use tms_plant::Fault;
use tms_replay::{ScenarioArgs, Speed};

/// Every flag overrides the `[pipeline]` key of the same name in the config file.
#[derive(clap::Args, Debug, Clone)]
pub struct StartArgs {
    /// TOML configuration (see deploy/default.toml and deploy/replay-csv.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The simulated plant's scenario (not with --input or a feed).
    #[command(flatten)]
    pub scenario: tms_replay::ScenarioArgs,
    /// Replay pacing: realtime, max, or a factor of real time such as 10 [default: realtime].
    #[arg(long)]
    pub speed: Option<String>,
    /// Replay in frames of this many seconds, as a DAQ that sends blocks: the pipeline
    /// wakes once per frame instead of once per sample, a sample waits up to a frame; 0:
    /// each sample at its own time [default: [pipeline] frame_s = 0].
    #[arg(long, value_parser = tms_replay::parse_frame_s)]
    pub frame_s: Option<tms_replay::Frame>,
    /// Replay this canonical CSV instead of simulating the plant.
    #[arg(long, conflicts_with_all = ["fault", "magnitude", "inject_at", "duration", "seed"])]
    pub input: Option<PathBuf>,
    /// Where the samples come from: replay (the plant or --input), ingest (a live feed,
    /// --feed or [ingest] feed) or external (your program publishes them through
    /// `tms_bus_schema::feed::SampleFeed`) [default: [pipeline] source].
    #[arg(long, value_enum)]
    pub source: Option<SourceChoice>,
    /// A live feed for the ingest process: stdin, file:PATH, udp://HOST:PORT,
    /// tcp://HOST:PORT; columns and units from the config's [ingest] section.
    #[arg(long, conflicts_with_all = ["input", "fault", "magnitude", "inject_at", "duration", "seed", "speed", "frame_s"])]
    pub feed: Option<String>,
    /// Thresholds from a calibration file (`launcher calibrate`) instead of the first
    /// --baseline seconds of the stream.
    #[arg(long, conflicts_with = "baseline")]
    pub calibration: Option<PathBuf>,
    /// Online calibration: thresholds from the first S seconds of the stream, detection
    /// from then on [s] [default: [pipeline] baseline_s = 4]. Risk: a fault already
    /// present then raises the thresholds and is masked; prefer --calibration on healthy
    /// data.
    #[arg(long = "baseline", value_name = "S")]
    pub baseline: Option<f64>,
    /// Pipeline name: letters, digits, `-`; pipelines with different names never see each
    /// other [default: default].
    #[arg(long)]
    pub name: Option<String>,
    /// The event journal's active file (JSON lines; rotated files beside it) [default:
    /// journal.jsonl in $XDG_STATE_HOME/tms-fdd/<name> (~/.local/state/tms-fdd/<name>),
    /// or $STATE_DIRECTORY/<name> under systemd].
    #[arg(long)]
    pub alarm_log: Option<PathBuf>,
    /// Record the sample stream, from its first sample, to this capture file
    /// (`launcher export F --csv` converts it; `--input F` replays it).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Serve a live view (Foxglove WebSocket protocol, for Foxglove or Lichtblick: open
    /// the layout deploy/foxglove-layout.json) on ADDR [default: 127.0.0.1:8765, or
    /// [view] listen]: a supervised process outside the lossless path, which never slows
    /// the pipeline.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_VIEW)]
    pub view: Option<std::net::SocketAddr>,
    /// Print events as JSON lines (the keys of `diagnose --json`).
    #[arg(long)]
    pub json: bool,
    /// Return once the pipeline is up; it runs on in the background.
    #[arg(long)]
    pub detach: bool,
}

/// Where `--view` serves without an address: loopback, Foxglove's usual port.
const DEFAULT_VIEW: &str = "127.0.0.1:8765";

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceChoice {
    Replay,
    Ingest,
    /// No source process: a program of yours publishes the samples
    /// (`tms_bus_schema::feed::SampleFeed`).
    External,
}

impl StartArgs {
    /// The replay's pacing: --speed and --frame-s, else the config's.
    fn pacing(&self, pc: &tms_config::PipelineConfig) -> Result<(Speed, tms_replay::Frame)> {
        let speed: Speed = match &self.speed {
            Some(s) => s.parse().map_err(anyhow::Error::msg)?,
            None => pc.speed.parse().map_err(anyhow::Error::msg)?,
        };
        let frame = match self.frame_s {
            Some(f) => f,
            None => tms_replay::Frame::new(pc.frame_s)
                .map_err(|e| anyhow::anyhow!("[pipeline] frame_s: {e}"))?,
        };
        Ok((speed, frame))
    }

    pub fn spec(&self) -> Result<Spec> {
        let setup = load_setup(self.config.as_deref())?;
        let pc = &setup.config.pipeline;
        let external = self.source == Some(SourceChoice::External);
        let ingest = self.source == Some(SourceChoice::Ingest)
            || self.feed.is_some()
            || (self.source.is_none()
                && self.input.is_none()
                && self.scenario.fault.is_none()
                && pc.source == SourceKind::Ingest);
        let feed = if ingest {
            let f = self.feed.clone().or_else(|| setup.config.ingest.feed.clone()).context(
                "the ingest source needs a feed: --feed stdin|file:PATH|udp://HOST:PORT|tcp://HOST:PORT, or [ingest] feed",
            )?;
            // The ingest's own check: a network address it would refuse, a missing file.
            tms_ingest::feed(Some(&f), &setup.config.ingest)?;
            Some(f)
        } else {
            None
        };
        let name = self.name.clone().unwrap_or_else(|| pc.name.clone());
        tms_bus_schema::validate_pipeline_name(&name).map_err(anyhow::Error::msg)?;
        let (speed, frame_s) = self.pacing(pc)?;
        // The source: a CSV named on the command line, a fault asked for on it (the
        // plant), or whatever the config says.
        let input = match (&self.input, self.scenario.fault) {
            (Some(i), _) => Some(i.clone()),
            (None, Some(_)) => None,
            (None, None) => match pc.source {
                SourceKind::Csv if !ingest => Some(pc.input.clone().context(
                    "[pipeline] source = \"csv\" needs `input`, the CSV file to replay",
                )?),
                _ => None,
            },
        };
        let input = if external { None } else { input };
        // A recording is replayed at the rate of its timestamps, as `diagnose` reads it:
        // the effective config the processes get says that rate.
        let setup = match &input {
            Some(i) => crate::common::recording_setup(self.config.as_deref(), i)?,
            None if !ingest && !external => {
                crate::common::simulated_setup(self.config.as_deref(), |_| {})?
            }
            None => setup,
        };
        let mut config = setup.config.clone();
        if let Some(addr) = self.view {
            config.view.listen = Some(addr);
        }
        let pc = &setup.config.pipeline;
        let t_s = setup.t_s();
        let calibration = self.calibration.clone().or_else(|| pc.calibration.clone());
        if let Some(c) = &calibration {
            // The aggregator runs the same check; refuse here what it would refuse.
            crate::calibrate::source(c, &setup)?;
        }
        let (fault, magnitude, inject_at_s) = self.simulated_fault(input.is_some(), pc)?;
        let seed = self.scenario.seed.unwrap_or(pc.seed);
        let k_inj = inject_at_s.map_or(setup.config.scenario.k_inj(t_s), |s| {
            tms_replay::onset_sample(s, t_s)
        });
        let fault = if ingest || external { None } else { fault };
        let magnitude = if ingest || external { None } else { magnitude };
        let source_text = match (&input, fault) {
            _ if external => format!(
                "external source (a program publishing through SampleFeed on pipeline `{name}`)"
            ),
            _ if ingest => format!("ingest of feed {}", feed.as_deref().unwrap_or("?")),
            (Some(p), _) => format!("replay of {}", p.display()),
            (None, f) => simulated_text(f, magnitude, k_inj as f64 * t_s, seed),
        };
        if let Some(i) = &input {
            std::fs::metadata(i).with_context(|| format!("cannot read {}", i.display()))?;
        }
        Ok(Spec {
            name,
            config_toml: config.to_toml(),
            input: input.map(|p| std::fs::canonicalize(&p).unwrap_or(p)),
            scenario: ScenarioArgs {
                fault: Some(FaultChoice(fault)),
                magnitude,
                inject_at: inject_at_s,
                duration: self.scenario.duration.or(pc.duration_s),
                seed: Some(seed),
                shape: self.scenario.shape.clone(),
                also_fault: if ingest || external {
                    Vec::new()
                } else {
                    self.scenario.also_fault.clone()
                },
            },
            speed,
            frame_s,
            not_before_ns: None,
            baseline_s: self.baseline.unwrap_or(pc.baseline_s),
            t_s,
            alarm_log: self.alarm_log.clone().or_else(|| pc.alarm_log.clone()),
            run: tms_aggregator::new_run_id(),
            feed,
            external,
            calibration: calibration.map(|p| std::fs::canonicalize(&p).unwrap_or(p)),
            restart: pc.restart,
            restart_limit: pc.restart_limit,
            restart_window_s: pc.restart_window_s,
            record: self.record.as_ref().map(|p| {
                if p.is_relative() {
                    std::env::current_dir()
                        .map(|d| d.join(p))
                        .unwrap_or_else(|_| p.clone())
                } else {
                    p.clone()
                }
            }),
            source_text,
            bridge: setup.config.bridge.enabled,
            view: config.view.listen,
        })
    }

    /// The simulated plant's fault, its magnitude and onset [s]: the flags, else the
    /// config; none when a recording is replayed.
    fn simulated_fault(
        &self,
        replay: bool,
        pc: &PipelineConfig,
    ) -> Result<(Option<Fault>, Option<f64>, Option<f64>)> {
        let fault = match (replay, self.scenario.fault) {
            (true, _) => None,
            (false, Some(FaultChoice(f))) => f,
            (false, None) => {
                parse_fault(&pc.fault)
                    .map_err(|e| anyhow::anyhow!("[pipeline] fault: {e}"))?
                    .0
            }
        };
        let magnitude = fault.map(|f| {
            self.scenario
                .magnitude
                .or(pc.magnitude)
                .unwrap_or_else(|| f.reference_magnitude())
        });
        if let Some(m) = magnitude {
            tms_replay::check_magnitude(m).map_err(anyhow::Error::msg)?;
        }
        let inject_at_s = self.scenario.inject_at.or(pc.inject_at_s);
        if let Some(s) = inject_at_s {
            tms_replay::check_onset_s(s).map_err(anyhow::Error::msg)?;
        }
        Ok((fault, magnitude, inject_at_s))
    }
}

/// The banner's words for the simulated plant.
fn simulated_text(fault: Option<Fault>, magnitude: Option<f64>, onset_s: f64, seed: u64) -> String {
    match fault {
        None => format!("simulated plant, reference scenario, no fault, seed {seed}"),
        Some(f) => format!(
            "simulated plant, reference scenario, {} {} = {} from t = {onset_s} s, seed {seed}",
            f.name(),
            f.symbol(),
            magnitude.unwrap_or(0.0),
        ),
    }
}

pub fn start(args: StartArgs) -> Result<()> {
    let spec = args.spec()?;
    if args.detach {
        return detach(&spec);
    }
    let shutdown = Shutdown::install()?;
    let pace = if spec.feed.is_some() {
        String::new()
    } else {
        format!(" at speed {}", spec.speed)
    };
    let thresholds = match &spec.calibration {
        Some(c) => format!("thresholds from {}", c.display()),
        None => format!("thresholds from the first {} s", spec.baseline_s),
    };
    eprintln!(
        "pipeline `{}`: {}{pace}; 4 UIO workers; aggregator ({thresholds}). Ctrl-C stops.",
        spec.name, spec.source_text
    );
    eprintln!(
        "run {}; journal {}",
        spec.run,
        journal_path(&spec)?.display()
    );
    if let Some(addr) = spec.view {
        eprintln!(
            "live view on ws://{addr} (Foxglove or Lichtblick: open a Foxglove WebSocket connection; layout deploy/foxglove-layout.json)"
        );
    }
    let summary = rundir::dir(&spec.name).join("summary.json");
    let _ = std::fs::remove_file(&summary);
    let json = args.json;
    let outcome = pipeline::run(&spec, &shutdown, |l| l.print(json), Some(&summary))?;
    if outcome.interrupted {
        eprintln!("pipeline `{}` stopped", spec.name);
        return Ok(());
    }
    if let Some(s) = outcome.summary {
        let t_s = spec.t_s;
        let seconds = |key: &str| s[key].as_f64().unwrap_or(f64::NAN) * t_s;
        // Over the stream's span: decided samples and the ones that never came.
        let span_s = seconds("samples") + seconds("lost");
        eprintln!(
            "stream done: {} samples decided, {} missing in {} gap(s) ({} bridged), {} event(s); not armed for {:.1} s of {:.1} s; decision latency p50 {} us",
            s["samples"],
            s["lost"],
            s["gaps"],
            s["bridged_gaps"],
            s["events"],
            seconds("not_armed_samples"),
            span_s,
            s["latency_us"]["p50"]
        );
    }
    if let Some((_, st)) = outcome
        .statuses
        .iter()
        .find(|(n, _)| n == Process::Source.name())
    {
        if st.role == tms_bus_schema::role::INGEST {
            let reasons: Vec<String> = tms_bus_schema::REJECT_REASONS
                .iter()
                .zip(st.rejected)
                .map(|(r, n)| format!("{r} {n}"))
                .collect();
            eprintln!(
                "ingest: {} lines, {} samples published, rejected: {}; {} gap(s), {} missing samples",
                st.samples_in,
                st.samples_out,
                reasons.join(", "),
                st.gaps,
                st.lost
            );
        }
    }
    Ok(())
}

/// Where the run's journal goes (as `pipeline::run` resolves it).
fn journal_path(spec: &Spec) -> Result<PathBuf> {
    Ok(match &spec.alarm_log {
        Some(p) => p.clone(),
        None => tms_alarms::state_dir(|k| std::env::var_os(k), &spec.name)?
            .join(tms_alarms::journal::ACTIVE),
    })
}

/// Starts a launcher of its own in the background (its own session, so a Ctrl-C in this
/// terminal does not reach it) and returns once the aggregator runs.
fn detach(spec: &Spec) -> Result<()> {
    pipeline::clean_stale(&spec.name)?;
    let dir = rundir::dir(&spec.name);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let log = dir.join("launcher.log");
    let exe = std::env::current_exe()?;
    let argv: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--detach")
        .collect();
    let mut cmd = std::process::Command::new(exe);
    cmd.args(&argv)
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(&log)?)
        .stderr(std::fs::File::create(dir.join("launcher.err"))?);
    use std::os::unix::process::CommandExt;
    cmd.process_group(0);
    let mut child = cmd
        .spawn()
        .context("cannot start the background launcher")?;
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait()? {
            bail!(
                "the background launcher exited with {st}: {}",
                std::fs::read_to_string(dir.join("launcher.err")).unwrap_or_default()
            );
        }
        if let Some(statuses) = read_statuses(&spec.name, Duration::from_millis(100))? {
            if statuses.iter().any(|(n, s)| {
                n == Process::Aggregator.name() && s.is_some_and(|s| s.state == state::RUNNING)
            }) {
                break;
            }
        }
        if t0.elapsed() > Duration::from_secs(20) {
            bail!(
                "pipeline `{}` did not come up within 20 s (see {})",
                spec.name,
                dir.display()
            );
        }
    }
    println!(
        "pipeline `{}` running in the background (launcher pid {}); events: {}; `launcher tail --name {} --follow`, `launcher stop --name {}`",
        spec.name,
        child.id(),
        log.display(),
        spec.name,
        spec.name
    );
    Ok(())
}
