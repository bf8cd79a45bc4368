//! `launcher calibrate`: thresholds from a healthy recording, with their statistics.

use crate::common::load_setup;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use tms_detection::Calibration;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Healthy recording: a canonical sensor CSV or a capture file.
    #[arg(long)]
    pub from: PathBuf,
    /// Where to write the calibration (TOML).
    #[arg(long, default_value = "calibration.toml")]
    pub out: PathBuf,
    /// Threshold factor (default: detection.kappa of the config).
    #[arg(long)]
    pub kappa: Option<f64>,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Reads a calibration file and checks it against the detection config.
pub fn load(path: &Path, detection: &tms_detection::DetectionConfig) -> Result<Calibration> {
    Ok(tms_config::load_calibration(path, detection)?)
}

pub fn run(args: Args) -> Result<()> {
    let mut setup = load_setup(args.config.as_deref())?;
    if let Some(k) = args.kappa {
        anyhow::ensure!(k.is_finite() && k > 0.0, "--kappa {k} must be > 0");
        setup.config.detection.kappa = k;
    }
    let name = args.from.display().to_string();
    let rows: Vec<_> = sensor_csv::open_recording(&args.from)
        .and_then(|r| r.collect::<Result<_, _>>())
        .map_err(anyhow::Error::msg)?;
    let cal = tms_evaluation::calibrate(&setup, rows, &name)?;
    std::fs::write(
        &args.out,
        format!(
            "# Thresholds calibrated by `launcher calibrate` (MODEL.md 6 rule over a healthy recording).\n{}",
            cal.to_toml()
        ),
    )
    .with_context(|| format!("cannot write {}", args.out.display()))?;
    println!(
        "calibration from {name}: {} samples used ({} warm-up skipped), {} independent {}-sample windows, kappa {}",
        cal.samples_used, cal.warmup_skipped, cal.independent_windows, cal.window_samples, cal.kappa
    );
    println!("| observer | median m | MAD | threshold |");
    println!("|---:|---:|---:|---:|");
    for o in &cal.observers {
        println!(
            "| {} | {:.5e} | {:.5e} | {:.5e} |",
            o.observer, o.median, o.mad, o.threshold
        );
    }
    for w in cal.warnings() {
        eprintln!("warning: {w}");
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
