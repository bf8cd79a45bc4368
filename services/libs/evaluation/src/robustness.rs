//! The detector away from the reference scenario's comfort (`launcher evaluate
//! --robustness`): the flight envelope with a controller moving the commands, a plant that
//! differs from the observers' design model (HEX UA +-10 %, HEX coolant mass +-20 %), and
//! the RK4 plant. For each case: false alarms in N fault-free runs and, at each fault's
//! Table 2 magnitude, the matching observer's detection rate, delay and cross-detections;
//! or, with `--mdf`, the minimal detectable faults of each case ([`mdf_markdown`]).

use crate::campaign::{run_campaign, CampaignResult, Case};
use crate::mdf::{FaultMdf, MdfOptions, MdfResult};
use serde::Serialize;
use std::fmt::Write;
use tms_config::Setup;
use tms_plant::{PlantMismatch, ScenarioConfig};

/// One robustness case: a name and the scenario it runs.
pub fn cases(reference: &ScenarioConfig) -> Vec<(&'static str, ScenarioConfig)> {
    let with = |f: &dyn Fn(&mut ScenarioConfig)| {
        let mut s = reference.clone();
        f(&mut s);
        s
    };
    let mismatch = |ua: f64, m: f64| {
        with(&|s: &mut ScenarioConfig| {
            s.mismatch = PlantMismatch {
                ua_scale: ua,
                m_h_hex_scale: m,
                ..PlantMismatch::default()
            }
        })
    };
    vec![
        ("reference", reference.clone()),
        (
            "flight profile + PI control",
            with(&|s: &mut ScenarioConfig| {
                let f = ScenarioConfig::flight();
                s.heat_profile = f.heat_profile;
                s.controller = f.controller;
            }),
        ),
        ("UA +10 %", mismatch(1.1, 1.0)),
        ("UA -10 %", mismatch(0.9, 1.0)),
        ("HEX coolant mass +20 %", mismatch(1.0, 1.2)),
        ("HEX coolant mass -20 %", mismatch(1.0, 0.8)),
        (
            "RK4 plant",
            with(&|s: &mut ScenarioConfig| s.integrator = tms_plant::PlantIntegrator::Rk4),
        ),
    ]
}

/// One case of the robustness table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub case: &'static str,
    pub healthy_runs: usize,
    pub false_alarms: usize,
    /// Per fault 1..4: detected by its own observer [%], mean delay [s], runs with a
    /// cross-detection.
    pub detected_pct: [f64; 4],
    pub delay_s: [Option<f64>; 4],
    pub cross_detections: [usize; 4],
    pub runs: usize,
}

/// Runs every case: `healthy` fault-free runs and `runs` runs per fault, seeds from `seed`.
pub fn evaluate(setup: &Setup, runs: usize, healthy: usize, seed: u64) -> Vec<Row> {
    cases(&setup.config.scenario)
        .into_iter()
        .map(|(name, scenario)| {
            let mut s = setup.clone();
            s.config.scenario = scenario;
            let ok: CampaignResult = run_campaign(&s, &[Case::fault_free()], healthy, seed, false);
            let faults: Vec<Case> = Case::table4().into_iter().skip(1).collect();
            let f: CampaignResult = run_campaign(&s, &faults, runs, seed, false);
            let mut row = Row {
                case: name,
                healthy_runs: healthy,
                false_alarms: ok.false_alarms().unwrap_or(0),
                detected_pct: [0.0; 4],
                delay_s: [None; 4],
                cross_detections: [0; 4],
                runs,
            };
            for c in &f.cases {
                let j = c.fault - 1;
                let own = &c.per_observer[j];
                row.detected_pct[j] = own.detected_pct;
                row.delay_s[j] = own.delay_mean_s;
                row.cross_detections[j] = c.runs_with_cross_detection;
            }
            row
        })
        .collect()
}

/// The robustness table as markdown, with a line on how it was measured.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| case | false alarms | F1 clog | F2 pump | F3 fan | F4 leak | cross-detections |\n|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let cell = |j: usize| match r.delay_s[j] {
            Some(d) => format!("{:.0} % ({:.3} s)", r.detected_pct[j], d),
            None => format!("{:.0} %", r.detected_pct[j]),
        };
        s += &format!(
            "| {} | {} / {} | {} | {} | {} | {} | {} |\n",
            r.case,
            r.false_alarms,
            r.healthy_runs,
            cell(0),
            cell(1),
            cell(2),
            cell(3),
            r.cross_detections.iter().sum::<usize>()
        );
    }
    s += &format!(
        "\nFaults at their Table 2 magnitudes, {} runs each: detected by the matching observer (mean delay); the paper's detector with each run's own baseline.\n",
        rows.first().map_or(0, |r| r.runs)
    );
    s
}

/// The MDF search of every robustness case as one markdown table: `rows` pairs each
/// case's name with its search; `calibration` says what the thresholds were calibrated
/// on, for the closing line.
pub fn mdf_markdown(rows: &[(&str, MdfResult)], o: &MdfOptions, calibration: &str) -> String {
    let fmt = |f: &FaultMdf| match f.mdf {
        Some(m) => format!("{m:.2e}"),
        None => "-".into(),
    };
    let mut out = String::new();
    let _ = writeln!(out, "| case | detector | clog | pump | fan | leak | false alarms | cross-detection runs at Table 2 magnitudes |");
    let _ = writeln!(out, "|---|---|---:|---:|---:|---:|---:|---:|");
    for (name, r) in rows {
        for d in &r.detectors {
            let _ = writeln!(
                out,
                "| {name} | {} | {} | {} | {} | {} | {} / {} | {} |",
                d.label,
                fmt(&d.faults[0]),
                fmt(&d.faults[1]),
                fmt(&d.faults[2]),
                fmt(&d.faults[3]),
                d.false_alarms,
                d.healthy_runs,
                d.faults
                    .iter()
                    .map(|f| f.reference.cross_detections.to_string())
                    .collect::<Vec<_>>()
                    .join(" / ")
            );
        }
    }
    let _ = writeln!(
        out,
        "\nMDF: smallest magnitude detected by the matching observer in >= 95 % of {} runs with no cross-detection (`-`: none up to Table 2); false alarms in {} fault-free runs; calibration: {calibration}.",
        o.runs, o.healthy_runs
    );
    out
}
