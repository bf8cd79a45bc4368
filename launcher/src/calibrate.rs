//! `launcher calibrate`: thresholds from a healthy recording, with their statistics.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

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
    /// First fit the whitening observer poles on the recording (the MA(1) root of each
    /// healthy one-step parity residual q_j, MODEL.md 5; r_j is then white), calibrate
    /// with them, and print the `[observer] lambda` line the config needs to use them.
    #[arg(long)]
    pub whiten: bool,
    /// First fit these plant parameters (comma-separated, of ua_w_per_k, m_h_hex_kg, k_l,
    /// j_pump, r_m, k_e, l_m, tau_fan_s, w_fan_max; `launcher commission` tries them all) on
    /// the recording, so that the residuals have zero mean on healthy data at every
    /// operating point; calibrate with the fitted model and print the `[plant]` lines the
    /// config needs. The recording must be healthy; UA is seen at any operating point.
    /// m_h_hex_kg is refused unless the recording pins it to 2 % (a take-off recording,
    /// or a +-0.1 pump and fan bump test, does not).
    #[arg(long, value_delimiter = ',')]
    pub identify: Vec<String>,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// The calibration checked against the setup (`Setup::calibration`, the check every
/// command and process uses), its warnings printed: the detector's threshold source.
pub fn source(path: &Path, setup: &tms_config::Setup) -> Result<tms_detection::ThresholdSource> {
    let checked = setup.calibration(path)?;
    for w in &checked.warnings {
        eprintln!("warning: calibration {}: {w}", path.display());
    }
    Ok(checked.source)
}

pub fn run(args: Args) -> Result<()> {
    let mut setup = crate::common::recording_setup(args.config.as_deref(), &args.from)?;
    if let Some(k) = args.kappa {
        anyhow::ensure!(k.is_finite() && k > 0.0, "--kappa {k} must be > 0");
        setup.detection.kappa = k;
        setup.config.detection.kappa = k;
    }
    let name = args.from.display().to_string();
    let rows: Vec<_> = sensor_csv::open_recording(&args.from)
        .and_then(|r| r.collect::<Result<_, _>>())
        .map_err(anyhow::Error::msg)?;
    let mut identified = std::collections::BTreeMap::new();
    if !args.identify.is_empty() {
        let (fitted, id) =
            tms_evaluation::identify_parameters(&setup, rows.iter().copied(), &args.identify)
                .with_context(|| format!("identification on {name}"))?;
        println!(
            "plant parameters fitted on {name} ({} blocks, RMS of the normalised block means {:.2} -> {:.2}); put this in the config's [plant] section:",
            id.blocks, id.rms_before, id.rms_after
        );
        for p in &id.parameters {
            println!(
                "{} = {}  # +- {:.1e}, design value {}",
                p.key, p.value, p.sigma, p.nominal
            );
            identified.insert(p.key.to_string(), p.value);
        }
        setup = fitted;
    }
    if args.whiten {
        // Rounded to the digits printed, so that the config line is exactly the poles
        // the calibration records.
        let lambda = tms_evaluation::whitening_poles(&setup, rows.iter().copied())?
            .map(|l| (l * 1e6).round() / 1e6);
        let mut cfg = setup.config.clone();
        cfg.observer.lambda = Some(lambda);
        setup = cfg.setup()?;
        println!(
            "whitening observer poles fitted on {name}; put this in the config's [observer] section:\nlambda = [{}]",
            lambda.map(|l| format!("{l}")).join(", ")
        );
    }
    let mut cal = tms_evaluation::calibrate(&setup, rows, &name)?;
    cal.identified = identified;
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
    println!(
        "| observer | lambda | median m | MAD | threshold | median mean r | signed threshold | median r | spread r | LRV ratio |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let lambdas = setup.design.lambdas();
    let opt = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.5e}"));
    for (j, o) in cal.observers.iter().enumerate() {
        println!(
            "| {} | {:.6} | {:.5e} | {:.5e} | {:.5e} | {} | {} | {} | {} | {} |",
            o.observer,
            lambdas[j],
            o.median,
            o.mad,
            o.threshold,
            opt(o.mean_median),
            opt(o.mean_threshold),
            opt(o.r_median),
            opt(o.r_sigma),
            o.r_lrv_ratio.map_or("-".into(), |v| format!("{v:.3}"))
        );
    }
    let d = &setup.detection;
    if d.statistic == tms_detection::Statistic::Cusum {
        println!(
            "cusum: drifts [{}], thresholds h = [{}] (Siegmund, ARL0 {:e} samples per observer)",
            d.cusum_drifts
                .iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            tms_detection::cusum_thresholds(d)
                .iter()
                .map(|h| format!("{h:.2}"))
                .collect::<Vec<_>>()
                .join(", "),
            d.cusum_arl0_samples
        );
    }
    for w in cal.warnings_for(d) {
        eprintln!("warning: {w}");
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
