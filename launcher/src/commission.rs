//! `launcher commission`: identify, fit, calibrate and validate the detector on a healthy
//! recording of a rig, and write the commissioned configuration
//! (`tms_evaluation::commission` does the work; this is its I/O).

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tms_config::Config;
use tms_evaluation::commission::{CommissionOptions, Commissioning};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Healthy recording of the rig (canonical sensor CSV or capture file), with the
    /// ordinary command and heat changes of its flights, ten minutes or more (a shorter one
    /// may not cover the envelope: then no detector holds, and it says so).
    #[arg(long)]
    pub from: PathBuf,
    /// Where to write rig.toml, calibration.toml and commissioning.html (created).
    #[arg(long)]
    pub out: PathBuf,
    /// The last fraction of the recording held out for validation (never fitted on).
    #[arg(long, default_value_t = 1.0 / 3.0)]
    pub holdout: f64,
    /// Each threshold is at least this many times its statistic's peak over the fit part
    /// (the worst transient seen there).
    #[arg(long, default_value_t = 2.0)]
    pub margin: f64,
    /// A candidate detector holds when nothing raises and every held-out peak stays this
    /// factor below its threshold.
    #[arg(long, default_value_t = 1.25)]
    pub validation_margin: f64,
    /// The commissioned detector raises once a window mean has been over its threshold
    /// this long [s]; clearing, and a second observer's raise beside a raised one, keep
    /// the base config's persistence. The window is the evidence (the paper's 0.05 s
    /// guarded thresholds from a short baseline's noise).
    #[arg(long, default_value_t = tms_evaluation::commission::COMMISSIONED_PERSISTENCE_S)]
    pub persistence_s: f64,
    /// Base configuration (its [plant] is the starting point of the fit) [default: the
    /// embedded defaults].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A HEX thermocouple's lag from its datasheet, CHANNEL=LAG+-SIGMA in seconds, CHANNEL
    /// T_h_out or T_c_out (repeatable; `T_h_out=0.5+-0.05`): weighed with the recording's
    /// own estimate (inverse variances), so a lag the recording leaves unpinned is pinned
    /// by the two together. Each HEX thermocouple is then led only to its weighed lag less
    /// 2 sigmas (a lead past a sensor's lag reads as a fault), and compensated where the
    /// held-out prediction prefers it, as without a datasheet. Without +-SIGMA the lag is
    /// exact: the recording is not asked and the lag is taken as it is.
    #[arg(long = "sensor-lag-s", value_name = "CHANNEL=LAG[+-SIGMA]")]
    pub sensor_lag_s: Vec<tms_observer::identify::LagDatasheet>,
}

pub fn run(args: Args) -> Result<()> {
    let started = Instant::now();
    let progress = move |m: &str| eprintln!("[{:6.1} s] {m}", started.elapsed().as_secs_f64());
    let (base, redesign) = Config::read(args.config.as_deref())?.at_recording_rate(&args.from)?;
    if let Some(r) = redesign {
        progress(&format!("{}: {r}", args.from.display()));
    }
    let name = args.from.display().to_string();
    let samples: Vec<_> = sensor_csv::open_recording(&args.from)
        .and_then(|r| r.collect::<Result<_, _>>())
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("reading {name}"))?;
    let o = CommissionOptions {
        holdout_fraction: args.holdout,
        margin: args.margin,
        validation_margin: args.validation_margin,
        persistence_s: Some(args.persistence_s),
        sensor_lag_datasheet: args.sensor_lag_s,
        ..CommissionOptions::default()
    };
    let c = tms_evaluation::commission(&base, &samples, &name, &o, &progress)
        .with_context(|| format!("commissioning on {name}"))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let cal_path = args.out.join("calibration.toml");
    write(
        &cal_path,
        &format!(
            "# Thresholds calibrated by `launcher commission` on the fit part of {name};\n# each observer's {} threshold widened by x[{}] to {}x its peak over the fit part where that was higher.\n{}",
            c.chosen().statistic.name(),
            c.chosen().widened.map(|f| format!("{f:.2}")).join(", "),
            args.margin,
            c.calibration.to_toml()
        ),
    )?;
    let mut config = c.config.clone();
    config.pipeline.calibration = Some(PathBuf::from("calibration.toml"));
    config.pipeline.allowed_dirs = Vec::new();
    write(&args.out.join("rig.toml"), &rig_toml(&config, &c, &o))?;
    let html = crate::commission_report::html(&args.out, &c, &o)?;
    write(&args.out.join("commissioning.html"), &html)?;
    println!("{}", summary(&c, &o));
    progress(&format!(
        "wrote {}/rig.toml, calibration.toml, commissioning.html",
        args.out.display()
    ));
    Ok(())
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// The commissioned config as TOML, each fitted or chosen value commented with why.
fn rig_toml(config: &Config, c: &Commissioning, o: &CommissionOptions) -> String {
    let mut head = format!(
        "# Commissioned by `launcher commission` on {} ({} samples at {:.1} Hz): fitted on\n# t = {:.1}..{:.1} s, validated on t = {:.1}..{:.1} s (held out).\n",
        c.source,
        c.samples,
        1.0 / c.t_s,
        c.fit_span_s[0],
        c.fit_span_s[1],
        c.holdout_span_s[0],
        c.holdout_span_s[1]
    );
    head.push_str("#\n#   launcher diagnose --config rig.toml FILE\n#   launcher start --config rig.toml --feed SOURCE\n#\n");
    for r in &c.identification.refused {
        head.push_str(&format!(
            "# [plant] {} NOT fitted (known to +-{:.1} % only): kept at the base value; it needs {}.\n",
            r.key,
            100.0 * r.sigma / r.value.abs().max(1e-300),
            r.needs
        ));
    }
    head.push_str("# Commissioned over (fit part, 1st..99th percentile): ");
    head.push_str(
        &tms_evaluation::commission::CHANNEL_NAMES
            .iter()
            .zip(&c.envelope)
            .map(|(n, [lo, hi])| format!("{n} {lo:.3}..{hi:.3}"))
            .collect::<Vec<_>>()
            .join(", "),
    );
    head.push_str(";\n# outside it the validation says nothing: commission again on a recording that covers it.\n");
    let chosen = c.chosen();
    head.push_str(&format!(
        "# [detection]: {}, chosen of {} candidates: no false alarm on the held-out part, peaks {} of threshold.\n",
        chosen.label,
        c.candidates.len(),
        chosen.peak.map(|p| format!("{p:.2}")).join(", ")
    ));
    for line in predicted_speed(c, o) {
        head.push_str(&format!("# [detection] {}\n", line.trim_start()));
    }
    head.push_str(&sensor_lag_header(c));
    head.push_str(&match &c.config.observer.transient {
        Some(t) => format!(
            "# [observer.transient]: {}; nobody votes for {:.1} s after the start or a gap longer than {:.1} s (its rates settle).\n",
            c.transient_note,
            t.settle_s(),
            t.bridged_gap_s()
        ),
        None => format!("# [observer.transient]: none ({}).\n", c.transient_note),
    });
    let notes = |section: &str, key: &str| key_note(c, section, key);
    head + &annotated(&config.to_toml(), notes)
}

/// The header's lines on the thermocouple lags: each fitted, each refused (and whether its
/// estimate went into the common lag), and the compensation's decision.
fn sensor_lag_header(c: &Commissioning) -> String {
    let mut head = String::new();
    if let Some(l) = &c.sensor_lags {
        for w in &l.datasheet {
            head.push_str(&format!(
                "# [observer.sensor_lag] {}.\n",
                tms_evaluation::commission::datasheet_text(w)
            ));
        }
        let used = |key: &str| -> f64 {
            tms_observer::identify::LAG_KEYS
                .iter()
                .position(|k| *k == key)
                .zip(c.config.observer.sensor_lag.as_ref())
                .map_or(0.0, |(i, lag)| lag.lag_s[i])
        };
        for p in &l.fitted {
            let taken = used(p.key);
            head.push_str(&format!(
                "# [observer.sensor_lag] {}: {} {:.4} +- {:.4} s{}.\n",
                p.key,
                if with_datasheet(l, p.key) {
                    "datasheet and recording"
                } else {
                    "fitted"
                },
                p.value,
                p.sigma,
                if taken > 0.0 && (taken - p.value).abs() > 5e-4 {
                    format!(
                        "; {taken:.3} s (less {} sigmas) taken for the common lag of the HEX thermocouples",
                        tms_evaluation::commission::LAG_BOUND_SIGMAS
                    )
                } else {
                    String::new()
                }
            ));
        }
        for r in &l.refused {
            let taken = used(r.key);
            head.push_str(&format!(
                "# [observer.sensor_lag] {} NOT fitted{}: {}; it needs {}.\n",
                r.key,
                if r.sigma.is_finite() {
                    format!(" ({:.3} +- {:.3} s only)", r.value, r.sigma)
                } else {
                    String::new()
                },
                if taken > 0.0 {
                    format!(
                        "{taken:.3} s (its estimate less {} sigmas) taken for the common lag of the HEX thermocouples",
                        tms_evaluation::commission::LAG_BOUND_SIGMAS
                    )
                } else {
                    "0 (uncompensated)".to_string()
                },
                r.needs
            ));
        }
    }
    if !c.lag_compensation_note.is_empty() {
        head.push_str(&format!(
            "# [observer.sensor_lag] compensate: {}.\n",
            c.lag_compensation_note
        ));
    }
    head
}

/// Whether the lag `key` was weighed with a datasheet's.
fn with_datasheet(l: &tms_observer::LagIdentification, key: &str) -> bool {
    l.datasheet.iter().any(|w| w.key() == key)
}

/// Why a key of the commissioned config has its value, by `[section]` and key.
fn key_note(c: &Commissioning, section: &str, key: &str) -> Option<String> {
    match (section, key) {
        ("plant", k) => c
            .identification
            .fit
            .parameters
            .iter()
            .find(|p| p.key == k)
            .map(|p| format!("fitted: +- {:.2e} (base {})", p.sigma, p.nominal)),
        ("observer", "integrator") => {
            Some(format!("closest to noise of {} compared", c.designs.len()))
        }
        ("observer", "lambda") => Some("whitening poles fitted on the fit part".into()),
        ("observer", "size_uncertainty") => {
            Some("what healthy held-out data reads as a fault size (99.7 %)".into())
        }
        ("detection", "statistic") => Some(format!("chosen: {}", c.chosen().label)),
        ("detection", "window_s") | ("detection", "kappa") | ("detection", "one_sided") => {
            Some("with the statistic, by the held-out predicted faults".into())
        }
        ("detection", "persistence_s") => Some(
            "raise once the window mean is over its threshold: the window is the evidence".into(),
        ),
        ("detection", "clear_after_s") => {
            Some("the base config's persistence: an alarm clears only once it held below".into())
        }
        ("detection", "second_raise_after_s") => Some(
            "the base config's persistence: a second fault beside a raised one needs as much"
                .into(),
        ),
        ("observer.sensor_lag", "lag_s") => Some(
            "thermocouple lags fitted on the fit part, or where weighed with --sensor-lag-s or not pinned, their estimate less two sigmas (0: none)"
                .into(),
        ),
        ("observer.sensor_lag", "filter_s") => Some(
            "the lag a compensated channel is left with (the HEX thermocouples' common one)".into(),
        ),
        ("observer.sensor_lag", "compensate") => {
            Some("chosen by the predicted MDF on the held-out part".into())
        }
        ("scenario.controller", "t_ref_k") => Some(
            "the simulated rig's setpoint, the base config's (the fitted [plant] would move it)"
                .into(),
        ),
        ("observer.transient", "coefficients") => {
            Some("what the model misses in transients, fitted on the fit part".into())
        }
        _ => None,
    }
}

/// `toml` with `note(section, key)` appended as a comment to each `key = value` line that
/// has one (not to a line that opens a multi-line array).
fn annotated(toml: &str, note: impl Fn(&str, &str) -> Option<String>) -> String {
    let mut out = String::new();
    let mut section = String::new();
    for line in toml.lines() {
        if line.starts_with('[') {
            section = line.trim_matches(|ch| ch == '[' || ch == ']').to_string();
        }
        let key = line.split('=').next().unwrap_or("").trim();
        match note(&section, key) {
            Some(n) if line.contains('=') && !line.trim_end().ends_with('[') => {
                out.push_str(&format!("{line}  # {n}\n"))
            }
            _ => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    out
}

/// What commissioning decided, as the lines a user reads first.
pub fn summary(c: &Commissioning, o: &CommissionOptions) -> String {
    let mut s = String::new();
    s.push_str("| parameter | base | fitted | +- (1 sigma) |\n|---|---:|---:|---:|\n");
    for p in &c.identification.fit.parameters {
        s.push_str(&format!(
            "| {} | {:.5e} | {:.5e} | {:.2e} ({:.2} %) |\n",
            p.key,
            p.nominal,
            p.value,
            p.sigma,
            100.0 * p.sigma / p.value.abs()
        ));
    }
    for r in &c.identification.refused {
        s.push_str(&format!(
            "| {} | refused | (+- {:.1} %) | needs {} |\n",
            r.key,
            100.0 * r.sigma / r.value.abs().max(1e-300),
            r.needs
        ));
    }
    if let Some(l) = &c.sensor_lags {
        for p in &l.fitted {
            s.push_str(&format!(
                "| {} | {} | {:.4} s | {:.4} s ({:.1} %) |\n",
                p.key,
                if with_datasheet(l, p.key) {
                    "datasheet"
                } else {
                    "(none)"
                },
                p.value,
                p.sigma,
                100.0 * p.sigma / p.value.abs().max(1e-300)
            ));
        }
        for r in &l.refused {
            let known = if r.sigma.is_finite() {
                format!("({:.3} +- {:.3} s)", r.value, r.sigma)
            } else {
                "(not fitted)".into()
            };
            s.push_str(&format!(
                "| {} | refused | {known} | needs {} |\n",
                r.key, r.needs
            ));
        }
    }
    for w in c.sensor_lags.iter().flat_map(|l| &l.datasheet) {
        s.push_str(&format!(
            "\nsensor lag {}\n",
            tms_evaluation::commission::datasheet_text(w)
        ));
    }
    if !c.lag_compensation_note.is_empty() {
        s.push_str(&format!(
            "\nsensor-lag compensation: {}\n",
            c.lag_compensation_note
        ));
    }
    s.push_str(&format!("\ntransient model: {}\n", c.transient_note));
    s.push_str("\n| candidate | false alarms held out | peak / threshold (1..4) | holds | predicted MDF (1..4): median onset / 95 % of onsets |\n|---|---:|---|---|---|\n");
    for (i, k) in c.candidates.iter().enumerate() {
        s.push_str(&format!(
            "| {}{} | {} | {} | {} | {} |\n",
            k.label,
            if i == c.chosen { " (chosen)" } else { "" },
            k.false_alarms,
            k.peak.map(|p| format!("{p:.2}")).join(", "),
            if k.holds { "yes" } else { "no" },
            if k.mdf_predicted {
                k.predicted_mdf
                    .map(|m| {
                        let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2e}"));
                        format!("{} / {}", f(m.median), f(m.at_rate))
                    })
                    .join(", ")
            } else {
                "-".into()
            }
        ));
    }
    s.push('\n');
    for line in predicted_speed(c, o) {
        s.push_str(&line);
        s.push('\n');
    }
    s
}

/// The pump and fan commands over some onsets, "pump 0.10-0.14, fan 0.50" (one value
/// where they are alike to the digits shown).
pub fn commands_text(u: [[f64; 2]; 2]) -> String {
    let range = |[lo, hi]: [f64; 2]| {
        let (a, b) = (format!("{lo:.2}"), format!("{hi:.2}"));
        if a == b {
            a
        } else {
            format!("{a}-{b}")
        }
    };
    format!("pump {}, fan {} there", range(u[0]), range(u[1]))
}

/// What the chosen detector is predicted to do with each Table 2 fault at the held-out
/// onsets: a heading, then per fault how often it is isolated within 1 s, not within the
/// time allowed, told as two. Where a fault is slow or blind on this rig, the user reads it
/// here, not in a flight.
fn predicted_speed(c: &Commissioning, o: &CommissionOptions) -> Vec<String> {
    let chosen = c.chosen();
    let Some(n) = chosen.predicted_mdf.first().map(|m| m.onsets) else {
        return Vec::new();
    };
    if !chosen.mdf_predicted {
        return vec!["held-out prediction: none (no candidate's faults were predicted)".into()];
    }
    let mut out = vec![format!(
        "held-out prediction, each Table 2 fault added at {n} onsets (one every {} s of the held-out part):",
        o.onset_every_s
    )];
    for (f, m) in tms_plant::Fault::ALL.iter().zip(&chosen.predicted_mdf) {
        let mut line = format!(
            "  {} {}: isolated within {} s at {} of {}",
            f.name(),
            f.reference_magnitude(),
            o.fast_within_s,
            m.fast_onsets,
            m.onsets
        );
        if m.blind_onsets > 0 {
            line += &format!(", not within {} s at {}", o.detect_within_s, m.blind_onsets);
            if let Some(u) = m.blind_commands {
                line += &format!(" ({})", commands_text(u));
            }
        }
        if m.crossed_onsets > 0 {
            line += &format!(", told as two faults at {}", m.crossed_onsets);
        }
        line += &format!(
            "; mean delay {:.2} s (each onset counted at most {} s)",
            m.table2_delay_s,
            tms_evaluation::commission::DELAY_CAP * o.fast_within_s
        );
        out.push(line);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_text_gives_a_range_or_one_value() {
        assert_eq!(
            commands_text([[0.05, 0.1], [0.26, 0.2604]]),
            "pump 0.05-0.10, fan 0.26 there"
        );
    }

    #[test]
    fn annotated_comments_the_keys_that_have_a_note_in_their_section() {
        let toml = "[plant]\nua_w_per_k = 2.4\nk_l = 1.0\n\n[observer.transient]\ncoefficients = [\n  1.0,\n]\nscales_s = 2\n";
        let note = |section: &str, key: &str| match (section, key) {
            ("plant", "ua_w_per_k") => Some("fitted".to_string()),
            ("observer.transient", "coefficients" | "scales_s") => Some("fit".to_string()),
            _ => None,
        };
        assert_eq!(
            annotated(toml, note),
            "[plant]\nua_w_per_k = 2.4  # fitted\nk_l = 1.0\n\n[observer.transient]\ncoefficients = [\n  1.0,\n]\nscales_s = 2  # fit\n"
        );
    }
}
