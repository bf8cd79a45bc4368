//! Table 4 as markdown, for one observer form or several side by side.

use crate::campaign::{CampaignResult, ObserverStats};
use std::fmt::Write;

/// max m/TH as printed in the tables: `-` if not finite, fewer decimals as it grows.
pub fn ratio_text(x: f64) -> String {
    if !x.is_finite() {
        "-".into()
    } else if x >= 100.0 {
        format!("{x:.0}")
    } else if x >= 10.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.2}")
    }
}

fn delay(s: &ObserverStats) -> String {
    match (s.delay_mean_s, s.delay_std_s) {
        (Some(m), Some(sd)) => format!("{m:.3} ± {sd:.3}"),
        _ => "-".into(),
    }
}

/// One label per result: the observer form, and how its thresholds were set.
fn form_labels(results: &[CampaignResult]) -> Vec<String> {
    results
        .iter()
        .map(|r| match &r.thresholds {
            Some(t) => format!("{} ({t})", r.observer_form),
            None => r.observer_form.to_string(),
        })
        .collect()
}

/// The header and rule rows: the leading columns, then `columns` for each form
/// (prefixed with the form's label when there are several).
fn header_rows(out: &mut String, lead: &str, lead_rule: &str, forms: &[String], columns: &[&str]) {
    let mut header = String::from(lead);
    let mut rule = String::from(lead_rule);
    for f in forms {
        let p = if forms.len() > 1 {
            format!("{f}: ")
        } else {
            String::new()
        };
        for c in columns {
            let _ = write!(header, " {p}{c} |");
            rule.push_str("---:|");
        }
    }
    let _ = writeln!(out, "{header}");
    let _ = writeln!(out, "{rule}");
}

/// Markdown Table 4. All results must come from the same cases (one per observer form).
pub fn markdown_table(results: &[CampaignResult]) -> String {
    let mut out = String::new();
    let Some(first) = results.first() else {
        return out;
    };
    let forms = form_labels(results);
    let _ = writeln!(
        out,
        "Table 4: R = {} runs per case, seeds {}..{}, fault at k_inj = {} ({} s); observer form{}: {}",
        first.runs,
        first.seed,
        first.seed + first.runs.saturating_sub(1) as u64,
        first.k_inj,
        first.k_inj as f64 * first.t_s,
        if forms.len() > 1 { "s" } else { "" },
        forms.join(" | ")
    );
    let _ = writeln!(out);
    header_rows(
        &mut out,
        "| case | magnitude | observer |",
        "|---|---|---|",
        &forms,
        &["detected [%]", "delay [s]", "Max/θ"],
    );
    for (c, case) in first.cases.iter().enumerate() {
        let label = if case.fault == 0 {
            "fault-free".to_string()
        } else {
            format!("F{} {}", case.fault, case.fault_name)
        };
        let mag = if case.fault == 0 {
            "-".to_string()
        } else {
            format!("{}", case.magnitude)
        };
        for j in 0..4 {
            let own = if case.fault == j + 1 { " (own)" } else { "" };
            let (l, m) = if j == 0 {
                (label.as_str(), mag.as_str())
            } else {
                ("", "")
            };
            let _ = write!(out, "| {l} | {m} | {}{own} |", j + 1);
            for r in results {
                let s = &r.cases[c].per_observer[j];
                let _ = write!(
                    out,
                    " {:.0} | {} | {} |",
                    s.detected_pct,
                    delay(s),
                    ratio_text(s.max_over_threshold)
                );
            }
            let _ = writeln!(out);
        }
        if results.iter().any(|r| r.cases[c].plain.is_some()) {
            let _ = write!(out, "| | | plain |");
            for r in results {
                match &r.cases[c].plain {
                    Some(s) => {
                        let _ = write!(
                            out,
                            " {:.0} | {} | {} |",
                            s.detected_pct,
                            delay(s),
                            ratio_text(s.max_over_threshold)
                        );
                    }
                    None => out.push_str(" - | - | - |"),
                }
            }
            let _ = writeln!(out);
        }
    }
    let _ = writeln!(out);
    for (r, form) in results.iter().zip(&forms) {
        let fa = r
            .false_alarms()
            .map_or("not run".to_string(), |n| format!("{n} of {} runs", r.runs));
        let early: usize = r.cases.iter().map(|c| c.runs_with_early_alarm).sum();
        let cross: Vec<String> = r
            .cases
            .iter()
            .filter(|c| c.fault != 0)
            .map(|c| {
                format!(
                    "F{}@{} {}",
                    c.fault, c.magnitude, c.runs_with_cross_detection
                )
            })
            .collect();
        let _ = writeln!(
            out,
            "- {form}: false alarms (fault-free runs with any detection): {fa}; runs with a cross-detection: {}; runs with an alarm before the fault: {early}",
            if cross.is_empty() {
                "-".to_string()
            } else {
                cross.join(", ")
            }
        );
    }
    out
}

/// A magnitude sweep of one fault: detection rate, delay, Max/theta on the matching
/// observer and runs with a cross-detection, per magnitude (and per observer form).
pub fn sweep_table(results: &[CampaignResult]) -> String {
    let mut out = String::new();
    let Some(first) = results.first() else {
        return out;
    };
    let Some(case0) = first.cases.first() else {
        return out;
    };
    let forms = form_labels(results);
    let _ = writeln!(
        out,
        "Sweep of F{} {}: R = {} runs per magnitude, seeds {}..{}; observer form{}: {}",
        case0.fault,
        case0.fault_name,
        first.runs,
        first.seed,
        first.seed + first.runs.saturating_sub(1) as u64,
        if forms.len() > 1 { "s" } else { "" },
        forms.join(" | ")
    );
    let _ = writeln!(out);
    header_rows(
        &mut out,
        "| magnitude |",
        "|---:|",
        &forms,
        &["detected [%]", "delay [s]", "Max/θ", "cross-detection runs"],
    );
    for (c, case) in first.cases.iter().enumerate() {
        let _ = write!(out, "| {} |", case.magnitude);
        for r in results {
            let cr = &r.cases[c];
            let own = cr.fault.saturating_sub(1).min(3);
            let s = &cr.per_observer[own];
            let _ = write!(
                out,
                " {:.0} | {} | {} | {} of {} |",
                s.detected_pct,
                delay(s),
                ratio_text(s.max_over_threshold),
                cr.runs_with_cross_detection,
                r.runs
            );
        }
        let _ = writeln!(out);
    }
    out
}
