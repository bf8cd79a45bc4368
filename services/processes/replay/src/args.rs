//! The replay's command line (`launcher service source ...`) and its typed values: the
//! fault, its size, onset, shape and companions, and the pacing. `launcher start` and
//! `launcher simulate` parse their own flags with the same parsers, so a value is checked
//! once, where the user typed it, and reaches the replay as the same value.

use anyhow::Result;
use std::path::PathBuf;
use tms_plant::{Fault, FaultInjection, FaultShape};

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct Args {
    #[command(flatten)]
    #[serde(flatten)]
    pub pipeline: tms_bus_schema::process::PipelineArgs,
    /// Replay this recording (canonical CSV or capture file) instead of simulating the plant.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// The simulated plant's scenario (unused with --input).
    #[command(flatten)]
    #[serde(flatten)]
    pub scenario: ScenarioArgs,
    /// realtime, max, or a factor of real time.
    #[arg(long, default_value = "realtime")]
    pub speed: Speed,
    /// Publish a paced replay in frames of this many seconds, as a DAQ that sends blocks:
    /// each sample at the end of the frame it falls in, the workers woken once per frame.
    /// A sample then waits up to one frame; the pipeline wakes once per frame instead of
    /// once per sample. 0: each sample at its own time.
    #[arg(long, default_value_t = Frame::EACH_SAMPLE, value_parser = parse_frame_s)]
    pub frame_s: Frame,
    /// Publish nothing before CLOCK_MONOTONIC reaches this [ns] (`bench --pipelines` starts
    /// every stream together, once all its pipelines are up).
    #[arg(long)]
    pub not_before_ns: Option<u64>,
    /// Take over a running pipeline (this source was restarted): skip what the
    /// aggregator has already decided and go on from there. The feed is deterministic
    /// (same seed, same recording), so the stream continues as if nothing happened.
    #[arg(long)]
    pub resume: bool,
}

impl Args {
    /// What the replay would refuse before it publishes anything: its configuration,
    /// a recording it cannot open, a fault the scenario cannot hold.
    pub fn check(&self) -> Result<()> {
        let setup = tms_config::Config::load(self.pipeline.config.as_deref())?;
        if let Some(path) = &self.input {
            let _ = sensor_csv::open_recording(path).map_err(anyhow::Error::msg)?;
        }
        let t_s = setup.t_s();
        let k_inj = self.k_inj(t_s, setup.config.scenario.k_inj(t_s));
        self.faults(t_s, k_inj)?;
        Ok(())
    }

    /// The first faulty sample: --inject-at on the grid of `t_s`, else `default_k`.
    pub fn k_inj(&self, t_s: f64, default_k: usize) -> usize {
        self.scenario.k_inj(t_s, default_k)
    }

    /// The simulated faults, with sample time `t_s`.
    pub fn faults(&self, t_s: f64, k_inj: usize) -> Result<Vec<FaultInjection>> {
        self.scenario.faults(t_s, k_inj)
    }
}

/// The simulated plant's scenario as a user sets it: declared once, for `launcher start`,
/// `launcher simulate` and the replay service, with one unit (seconds) for every time.
#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq, Default)]
pub struct ScenarioArgs {
    /// Fault the simulated plant develops: 0 (none), 1..4 or pump-clog,
    /// pump-degradation, fan-degradation, coolant-leak [default: none; `start`: the
    /// config's [pipeline] fault, coolant-leak].
    #[arg(long, value_parser = parse_fault)]
    pub fault: Option<FaultChoice>,
    /// Fault magnitude in [0, 1) [default: the fault's Table 2 value, 0.5 for the leak].
    #[arg(long, value_parser = parse_magnitude)]
    pub magnitude: Option<f64>,
    /// Time at which the fault starts [s] [default: [scenario] inject_at_s = 4].
    #[arg(long, value_parser = parse_onset_s)]
    pub inject_at: Option<f64>,
    /// Shape of the fault: step, ramp:SECONDS (incipient, grows to full size) or
    /// intermittent:ON_S,OFF_S [default: step].
    #[arg(long)]
    pub shape: Option<Shape>,
    /// One more fault, present at the same time: FAULT[:MAGNITUDE][@ONSET_S][/SHAPE],
    /// e.g. `coolant-leak:0.5@8` (repeatable).
    #[arg(long = "also-fault")]
    pub also_fault: Vec<AlsoFault>,
    /// Sensor-noise seed [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Time to simulate [s] [default: scenario.duration_s = 20].
    #[arg(long, value_parser = parse_duration_s)]
    pub duration: Option<f64>,
}

impl ScenarioArgs {
    /// The fault asked for (none for `--fault 0` or no --fault).
    pub fn fault(&self) -> Option<Fault> {
        self.fault.and_then(|c| c.0)
    }

    pub fn seed(&self) -> u64 {
        self.seed.unwrap_or(1)
    }

    /// The first faulty sample: --inject-at on the grid of `t_s`, else `default_k`.
    pub fn k_inj(&self, t_s: f64, default_k: usize) -> usize {
        self.inject_at.map_or(default_k, |s| onset_sample(s, t_s))
    }

    /// The fault's magnitude: --magnitude, else its Table 2 value.
    pub fn magnitude(&self) -> Option<f64> {
        self.fault()
            .map(|f| self.magnitude.unwrap_or_else(|| f.reference_magnitude()))
    }

    /// The simulated faults, with sample time `t_s`.
    pub fn faults(&self, t_s: f64, k_inj: usize) -> Result<Vec<FaultInjection>> {
        let also: Vec<String> = self.also_fault.iter().map(|a| a.0.clone()).collect();
        let shape = self.shape.clone().unwrap_or_default();
        tms_plant::fault_list(
            self.fault().zip(self.magnitude()),
            k_inj,
            &shape.0,
            &also,
            t_s,
        )
        .map_err(anyhow::Error::msg)
    }
}

/// Pacing of the replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// One sample every t_s of wall time.
    Realtime,
    /// As fast as the pipeline takes them (credit flow control).
    Max,
    /// `Factor(f)`: f times real time.
    Factor(f64),
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "realtime" => Ok(Speed::Realtime),
            "max" => Ok(Speed::Max),
            _ => match s.parse::<f64>() {
                Ok(f) if f.is_finite() && f > 0.0 => Ok(Speed::Factor(f)),
                _ => Err(format!(
                    "speed `{s}`: use realtime, max or a positive factor such as 2.5"
                )),
            },
        }
    }
}

impl std::fmt::Display for Speed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Speed::Realtime => f.write_str("realtime"),
            Speed::Max => f.write_str("max"),
            Speed::Factor(x) => write!(f, "{x}"),
        }
    }
}

impl Speed {
    /// Wall-clock seconds per second of feed time; None = unpaced.
    pub fn factor(self) -> Option<f64> {
        match self {
            Speed::Realtime => Some(1.0),
            Speed::Max => None,
            Speed::Factor(f) => Some(f),
        }
    }
}

/// The frame of a paced replay (`--frame-s`), in seconds; 0 publishes each sample at its
/// own time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Frame(pub f64);

impl Frame {
    pub const EACH_SAMPLE: Frame = Frame(0.0);
    /// The longest frame accepted [s].
    pub const MAX_S: f64 = tms_config::MAX_FRAME_S;

    /// When a sample due at `due_ns` is released: the end of its frame, frames counted
    /// from `start_ns` (the due time itself when frames are off).
    pub fn release_ns(self, start_ns: u64, due_ns: u64) -> u64 {
        let frame_ns = self.ns();
        if frame_ns == 0 || due_ns <= start_ns {
            return due_ns;
        }
        start_ns + (due_ns - start_ns).div_ceil(frame_ns) * frame_ns
    }

    /// A frame of `s` seconds: 0, or up to [`Frame::MAX_S`].
    pub fn new(s: f64) -> Result<Frame, String> {
        if s.is_finite() && (0.0..=Frame::MAX_S).contains(&s) {
            Ok(Frame(s))
        } else {
            Err(frame_error(&s.to_string()))
        }
    }

    pub fn is_framed(self) -> bool {
        self.0 > 0.0
    }

    /// The frame's length [ns].
    pub fn ns(self) -> u64 {
        (self.0 * 1e9).round() as u64
    }
}

impl std::fmt::Display for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// A frame length [s] (`--frame-s`): 0, or up to [`Frame::MAX_S`].
pub fn parse_frame_s(s: &str) -> Result<Frame, String> {
    s.parse::<f64>()
        .ok()
        .and_then(|x| Frame::new(x).ok())
        .ok_or_else(|| frame_error(s))
}

fn frame_error(s: &str) -> String {
    format!(
        "frame `{s}`: use 0 (each sample at its time) or a time in seconds up to {}",
        Frame::MAX_S
    )
}

/// A fault as typed on the command line; None is fault-free.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultChoice(pub Option<Fault>);

/// A fault as typed: 0 / none for fault-free, 1..4 or a name.
pub fn parse_fault(s: &str) -> Result<FaultChoice, String> {
    if s == "0" || s == "none" {
        return Ok(FaultChoice(None));
    }
    Fault::parse(s)
        .map(|f| FaultChoice(Some(f)))
        .ok_or_else(|| {
            format!(
                "`{s}` is not a fault: use 0 (none), 1..4 or one of {}",
                Fault::ALL.map(Fault::name).join(", ")
            )
        })
}

impl std::fmt::Display for FaultChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0.map_or(0, Fault::number))
    }
}

/// A fault magnitude: in [0, 1).
pub fn parse_magnitude(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    check_magnitude(x)
}

pub fn check_magnitude(x: f64) -> Result<f64, String> {
    if !(0.0..1.0).contains(&x) {
        return Err(format!("magnitude {x} must be in [0, 1)"));
    }
    Ok(x)
}

/// A fault onset [s]: finite and >= 0.
pub fn parse_onset_s(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|_| format!("`{s}` is not a time [s]"))?;
    check_onset_s(x)
}

/// A positive time [s] (`--duration`).
pub fn parse_duration_s(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a duration > 0 [s]")),
    }
}

pub fn check_onset_s(x: f64) -> Result<f64, String> {
    if !(x.is_finite() && x >= 0.0) {
        return Err(format!("inject-at {x} must be >= 0"));
    }
    Ok(x)
}

/// The sample of an onset time `s` [s] on the grid of `t_s`.
pub fn onset_sample(s: f64, t_s: f64) -> usize {
    (s / t_s).round() as usize
}

/// A fault shape as typed, in seconds: `step`, `ramp:SECONDS` or
/// `intermittent:ON_S,OFF_S`. Checked when parsed (whether a shape is valid does not
/// depend on the sample time); [`Shape::at`] turns it into samples.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Shape(String);

impl std::str::FromStr for Shape {
    type Err = tms_plant::FaultSpecError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FaultShape::parse(s, 1.0)?;
        Ok(Shape(s.to_string()))
    }
}

impl std::fmt::Display for Shape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Default for Shape {
    fn default() -> Self {
        Shape("step".into())
    }
}

impl Shape {
    /// The shape in samples of `t_s`.
    pub fn at(&self, t_s: f64) -> FaultShape {
        FaultShape::parse(&self.0, t_s).unwrap_or_default()
    }
}

/// One more simultaneous fault as typed, `FAULT[:MAGNITUDE][@ONSET_S][/SHAPE]`; checked
/// when parsed, like [`Shape`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AlsoFault(String);

impl std::str::FromStr for AlsoFault {
    type Err = tms_plant::FaultSpecError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FaultInjection::parse(s, 1.0, 0)?;
        Ok(AlsoFault(s.to_string()))
    }
}

impl std::fmt::Display for AlsoFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

tms_bus_schema::serialize_as_text!(Speed, Frame, FaultChoice, Shape, AlsoFault);

#[cfg(test)]
mod tests {
    use super::*;
    fn round_trip(args: &Args) -> Args {
        tms_bus_schema::from_argv(&tms_bus_schema::to_argv(args).unwrap()).unwrap()
    }

    fn parse(argv: &[&str]) -> Result<Args, clap::Error> {
        tms_bus_schema::from_argv(&argv.iter().map(|a| a.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn a_framed_sample_is_released_at_the_end_of_its_frame() {
        let f = parse_frame_s("0.01").unwrap();
        let start = 1_000_000_000;
        // 500 Hz: samples at 0, 2, ..., 10 ms; frame ends at 0, 10, 20 ms.
        assert_eq!(f.release_ns(start, start), start);
        assert_eq!(f.release_ns(start, start + 2_000_000), start + 10_000_000);
        assert_eq!(f.release_ns(start, start + 10_000_000), start + 10_000_000);
        assert_eq!(f.release_ns(start, start + 10_000_001), start + 20_000_000);
        assert_eq!(Frame::EACH_SAMPLE.release_ns(start, start + 3), start + 3);
        assert!(!Frame::EACH_SAMPLE.is_framed() && f.is_framed());
    }

    #[test]
    fn a_frame_outside_0_to_its_maximum_is_refused_naming_the_value() {
        for bad in ["-0.01", "0.5", "NaN", "inf", "ten"] {
            let e = parse_frame_s(bad).unwrap_err();
            assert!(e.contains(&format!("frame `{bad}`")), "{e}");
        }
        assert_eq!(parse_frame_s("0").unwrap(), Frame::EACH_SAMPLE);
    }

    #[test]
    fn the_rendered_command_line_parses_back_into_the_same_args() {
        let args = Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "rt-1".into(),
                config: Some("/tmp/a b/config.toml".into()),
            },
            input: Some("/tmp/in.csv".into()),
            scenario: ScenarioArgs {
                fault: Some(parse_fault("coolant-leak").unwrap()),
                magnitude: Some(0.35),
                inject_at: Some(4.002),
                duration: Some(12.0),
                seed: Some(7),
                shape: Some("intermittent:0.5,1.5".parse().unwrap()),
                also_fault: vec![
                    "2:0.1@8/ramp:2".parse().unwrap(),
                    "pump-clog".parse().unwrap(),
                ],
            },
            speed: "2.5".parse().unwrap(),
            frame_s: parse_frame_s("0.01").unwrap(),
            not_before_ns: Some(123_456_789_000),
            resume: true,
        };
        assert_eq!(round_trip(&args), args);
        let plain = parse(&[]).unwrap();
        assert_eq!(round_trip(&plain), plain);
        for speed in ["realtime", "max", "10"] {
            let a = Args {
                speed: speed.parse().unwrap(),
                ..plain.clone()
            };
            assert_eq!(round_trip(&a), a);
        }
    }

    #[test]
    fn bad_values_are_refused_when_parsed() {
        assert!(parse(&["--shape", "ramp:0"]).is_err());
        assert!(parse(&["--also-fault", "7@1"]).is_err());
        assert!(parse(&["--inject-at", "-1"]).is_err());
        assert!(parse(&["--magnitude", "1.5"]).is_err());
        assert!(parse(&["--fault", "9"]).is_err());
        assert_eq!(onset_sample(4.0, 2e-3), 2000);
    }
}
