//! The report: every figure with the tables, as Markdown (figures beside it) and as one
//! self-contained HTML page (PNG figures embedded).

use crate::figures::{
    write_estimates, write_fault_free_residuals, write_fault_grid, write_linearisation,
    write_projection_vs_plain, write_sweeps, Sweep,
};
use crate::plot::ratio_text;
use crate::{FigureError, FigureFiles};
use base64::Engine;
use std::fmt::Write;
use std::path::{Path, PathBuf};
use tms_evaluation::{
    markdown_table, sweep_table, CampaignResult, LinearisationTrace, ScenarioTrace,
};
use tms_plant::{Fault, CHANNELS, CHANNEL_UNITS};

/// Everything the report shows, computed beforehand (by `tms_evaluation`).
#[derive(Debug, Clone, Copy)]
pub struct ReportInputs<'a> {
    /// The command that made the report, shown at its top.
    pub command: &'a str,
    /// A line describing the configuration (observer form, detection settings).
    pub configuration: &'a str,
    /// Fig 3: the heat step, then each fault.
    pub linearisation: &'a [LinearisationTrace],
    pub heat_step_w: [f64; 2],
    /// Figs 4 and 5: fault-free with the heat step, recorded with the estimates.
    pub fault_free: &'a ScenarioTrace,
    /// Fig 4's zoomed time window [s] (the left column shows the whole run).
    pub estimates_zoom_s: (f64, f64),
    /// Fig 7 (and Fig 6 for the faults in `projection_faults`): one trace per fault,
    /// recorded with the plain observer.
    pub faults: &'a [ScenarioTrace],
    pub projection_faults: &'a [Fault],
    /// Table 4, one campaign per observer form (same cases).
    pub table4: &'a [CampaignResult],
    pub sweeps: &'a [Sweep],
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportPaths {
    pub figures: Vec<FigureFiles>,
    pub markdown: PathBuf,
    pub html: PathBuf,
}

impl ReportPaths {
    /// Every file written, figures first.
    pub fn all_files(&self) -> Vec<PathBuf> {
        self.figures
            .iter()
            .flat_map(|f| [f.png.clone(), f.svg.clone()])
            .chain([self.markdown.clone(), self.html.clone()])
            .collect()
    }
}

/// Number of figure files pairs [`write_report`] draws for these inputs (for progress).
pub fn figure_count(inputs: &ReportInputs) -> usize {
    inputs.linearisation.len() + 5
}

/// Draws every figure into `dir` (which must exist), then `report.md` and `report.html`.
/// `on_figure` is called with each figure's name once it is written.
pub fn write_report(
    dir: &Path,
    inputs: &ReportInputs,
    on_figure: &dyn Fn(&str),
) -> Result<ReportPaths, FigureError> {
    let mut figures = Vec::new();
    let mut done = |f: FigureFiles| {
        on_figure(&f.name);
        figures.push(f);
    };
    let lin = write_linearisation(dir, inputs.linearisation, inputs.heat_step_w)?;
    let fig3: Vec<usize> = (0..lin.len()).collect();
    for f in lin {
        done(f);
    }
    done(write_estimates(
        dir,
        inputs.fault_free,
        inputs.estimates_zoom_s,
    )?);
    done(write_fault_free_residuals(dir, inputs.fault_free)?);
    let projection: Vec<&ScenarioTrace> = inputs
        .projection_faults
        .iter()
        .filter_map(|f| {
            inputs
                .faults
                .iter()
                .find(|t| t.fault.map(|x| x.0) == Some(*f))
        })
        .collect();
    done(write_projection_vs_plain(dir, &projection)?);
    done(write_fault_grid(dir, inputs.faults)?);
    done(write_sweeps(dir, inputs.sweeps)?);

    let file_name = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let md = markdown(inputs, &figures, &fig3, &projection, &|f| file_name(&f.png));
    let markdown_path = dir.join("report.md");
    write(&markdown_path, md.as_bytes())?;

    let mut images = Vec::new();
    for f in &figures {
        let bytes = std::fs::read(&f.png).map_err(|source| FigureError::Io {
            path: f.png.clone(),
            source,
        })?;
        images.push((
            f.name.clone(),
            format!(
                "data:image/png;base64,{}",
                base64::engine::general_purpose::STANDARD.encode(bytes)
            ),
        ));
    }
    let md_inline = markdown(inputs, &figures, &fig3, &projection, &|f| {
        images
            .iter()
            .find(|(n, _)| *n == f.name)
            .map(|(_, uri)| uri.clone())
            .unwrap_or_default()
    });
    let html_path = dir.join("report.html");
    write(&html_path, html_page(&md_inline).as_bytes())?;
    Ok(ReportPaths {
        figures,
        markdown: markdown_path,
        html: html_path,
    })
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), FigureError> {
    std::fs::write(path, bytes).map_err(|source| FigureError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn figure_block(out: &mut String, f: &FigureFiles, src: &dyn Fn(&FigureFiles) -> String) {
    let svg = f
        .svg
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let _ = writeln!(out, "![{}]({})\n", f.title, src(f));
    let _ = writeln!(
        out,
        "*{}* ({} x {} px; vector: [{svg}]({svg}))\n",
        f.title, f.size_px.0, f.size_px.1
    );
}

/// A number in 3 significant digits, scientific when small or large.
fn number(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else if (0.01..1e4).contains(&x.abs()) {
        format!("{x:.3}")
    } else {
        format!("{x:.2e}")
    }
}

/// Largest |m_j(fault run) - m_j(fault-free run)| / TH_j over the observers blind to
/// the fault, from k_inj on (same seed, so the same noise): 0 up to rounding when the
/// decoupling is exact.
fn off_diagonal_departure(fault_free: &ScenarioTrace, faults: &[ScenarioTrace]) -> Option<f64> {
    let mut worst: Option<f64> = None;
    for t in faults.iter().filter(|t| t.seed == fault_free.seed) {
        let Some((f, _)) = t.fault else { continue };
        for j in (0..4).filter(|&j| j != f as usize) {
            let th = fault_free.result.observers[j].threshold;
            let d = t.m[j][t.k_inj..]
                .iter()
                .zip(&fault_free.m[j][fault_free.k_inj..])
                .map(|(a, b)| (a - b).abs() / th)
                .fold(0.0, f64::max);
            worst = Some(worst.map_or(d, |w| w.max(d)));
        }
    }
    worst
}

fn delay_text(d: Option<f64>) -> String {
    d.map_or("-".into(), |d| format!("{d:.3} s"))
}

fn observers_text(js: &[usize]) -> String {
    if js.is_empty() {
        "none".into()
    } else {
        js.iter()
            .map(|j| (j + 1).to_string())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn markdown(
    inputs: &ReportInputs,
    figures: &[FigureFiles],
    fig3: &[usize],
    projection: &[&ScenarioTrace],
    src: &dyn Fn(&FigureFiles) -> String,
) -> String {
    let mut out = String::new();
    let by_name = |prefix: &str| figures.iter().find(|f| f.name.starts_with(prefix));
    header_section(&mut out, inputs);
    checks_section(&mut out, inputs);
    fig3_section(&mut out, inputs, figures, fig3, src);
    if let Some(f) = by_name("fig4") {
        fig4_section(&mut out, inputs.fault_free, f, src);
    }
    if let Some(f) = by_name("fig5") {
        fig5_section(&mut out, inputs.fault_free, f, src);
    }
    if let Some(f) = by_name("fig6") {
        fig6_section(&mut out, projection, f, src);
    }
    if let Some(f) = by_name("fig7") {
        fig7_section(&mut out, inputs, f, src);
    }
    // Table 4.
    let _ = writeln!(out, "## Table 4, both observer forms\n");
    let _ = writeln!(out, "{}", markdown_table(inputs.table4));

    // Sweeps.
    if let Some(f) = by_name("sweeps") {
        let _ = writeln!(out, "## Detection rate and delay against fault magnitude\n");
        figure_block(&mut out, f, src);
        for s in inputs.sweeps {
            let _ = writeln!(out, "{}", sweep_table(&s.results));
        }
    }
    out
}

/// The title, the command and the configuration.
fn header_section(out: &mut String, inputs: &ReportInputs) {
    let _ = writeln!(
        out,
        "# TMS fault detection and diagnosis: figures and report\n"
    );
    let _ = writeln!(out, "Generated by `{}`.\n", inputs.command);
    let _ = writeln!(out, "{}\n", inputs.configuration);
    let _ = writeln!(
        out,
        "Each figure is drawn from this product's own runs (the traces are recorded by the loop that scores the Table 4 runs). The paper's parameters are partly unpublished, so numbers differ from the paper; the bar is its pattern (MODEL.md 7).\n"
    );
}

/// What the runs show: which observers crossed their thresholds, per fault.
fn checks_section(out: &mut String, inputs: &ReportInputs) {
    // Checks read off these runs.
    let ff = inputs.fault_free;
    let ff_cross = ff.crossing_observers();
    let grid: Vec<(usize, u64, Vec<usize>)> = inputs
        .faults
        .iter()
        .filter_map(|t| Some((t.fault?.0 as usize, t.seed, t.crossing_observers())))
        .collect();
    let diagonal_only = grid.iter().all(|(f, _, c)| c == &vec![*f]);
    let _ = writeln!(out, "## What these runs show\n");
    let _ = writeln!(
        out,
        "- Fault-free with the heat step (seed {}): observers whose m crosses its threshold after k_inj: **{}**.",
        ff.seed,
        observers_text(&ff_cross)
    );
    for (f, seed, c) in &grid {
        let _ = writeln!(
            out,
            "- F{} at its Table 2 magnitude (seed {seed}): observers crossing their threshold: **{}**.",
            f + 1,
            observers_text(c)
        );
    }
    let _ = writeln!(
        out,
        "- In the fault x observer grid only the diagonal crosses: **{}**.",
        if diagonal_only { "yes" } else { "no" }
    );
    if let Some(d) = off_diagonal_departure(ff, inputs.faults) {
        let _ = writeln!(
            out,
            "- The observers blind to a fault see what they saw fault-free: with the same seed (the same noise), their m_j after k_inj differs from the fault-free run's by at most {d:.1e} of TH_j (the noise passes through g at a shifted state)."
        );
    }
    if let Some(fa) = inputs.table4.first().and_then(|r| r.false_alarms()) {
        let _ = writeln!(
            out,
            "- Table 4 ({}): false alarms in {} of {} fault-free runs.",
            inputs.table4[0].observer_form, fa, inputs.table4[0].runs
        );
    }
    let _ = writeln!(out);
}

/// Fig 3 and its RMSE table.
fn fig3_section(
    out: &mut String,
    inputs: &ReportInputs,
    figures: &[FigureFiles],
    fig3: &[usize],
    src: &dyn Fn(&FigureFiles) -> String,
) {
    // Fig 3.
    let _ = writeln!(out, "## Fig 3: nonlinear versus linearised response\n");
    let _ = writeln!(
        out,
        "Noise-free, commands held at u0. The heat step acts through d1, which enters linearly, so the linear model is nearly exact there; each fault is shown alone (no heat step) at its Table 2 magnitude, where the pump drag k_L w^2, the fan flow w_fan^1.5 and the LMTD nonlinearities show.\n"
    );
    for &i in fig3 {
        figure_block(out, &figures[i], src);
    }
    let _ = write!(out, "| excitation |");
    for i in 0..6 {
        let _ = write!(out, " {} [{}] |", CHANNELS[i], CHANNEL_UNITS[i]);
    }
    let _ = writeln!(out, "\n|---|{}", "---:|".repeat(6));
    for t in inputs.linearisation {
        let _ = write!(out, "| {} |", t.excitation.label(inputs.heat_step_w));
        for i in 0..6 {
            let nr = t.nrmse_range[i].map_or("-".into(), crate::figures::percent);
            let _ = write!(out, " {} ({nr}) |", number(t.rmse[i]));
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(
        out,
        "\nEach cell: RMSE over the N samples (paper Eq 27) and, in brackets, NRMSE = RMSE / (max - min) of the nonlinear trajectory (Eq 28); \"-\" where the state does not move.\n"
    );
}

/// Fig 4 and the estimates' RMSE.
fn fig4_section(
    out: &mut String,
    ff: &ScenarioTrace,
    f: &FigureFiles,
    src: &dyn Fn(&FigureFiles) -> String,
) {
    let _ = writeln!(
        out,
        "## Fig 4: observer outputs against the noisy measurements\n"
    );
    let _ = writeln!(
            out,
            "With C = I and F = lambda I the innovation of observer j lies along W_j (MODEL.md 5), so each estimate follows the measurement in the five directions its residual does not watch: the estimates are about as noisy as the measurements (RMSE about sigma_y) and, like them, almost all inside the +-3 sigma band; only the direction W_j is smoothed (observer 4 on T_h_out, observer 3 on w_fan).\n"
        );
    figure_block(out, f, src);
    let _ = writeln!(
        out,
        "RMSE of xhat_j against the true state, t >= {} s:\n",
        crate::figures::SETTLE_SAMPLES as f64 * ff.sample_period_s
    );
    let _ = write!(out, "| observer |");
    for i in 0..6 {
        let _ = write!(out, " {} [{}] |", CHANNELS[i], CHANNEL_UNITS[i]);
    }
    let _ = writeln!(out, "\n|---|{}", "---:|".repeat(6));
    for j in 0..4 {
        let _ = write!(out, "| {} |", j + 1);
        match ff.estimate_rmse(j, crate::figures::SETTLE_SAMPLES) {
            Some(r) => {
                for v in r {
                    let _ = write!(out, " {v:.4} |");
                }
            }
            None => out.push_str(&" - |".repeat(6)),
        }
        let _ = writeln!(out);
    }
    let _ = write!(out, "| measurement y |");
    for i in 0..6 {
        let _ = write!(out, " {} |", ff.sigma_y[i]);
    }
    let _ = writeln!(
        out,
        "\n\n(the last row is sigma_y, the RMSE of the raw measurement)\n"
    );
}

/// Fig 5 and the fault-free thresholds.
fn fig5_section(
    out: &mut String,
    ff: &ScenarioTrace,
    f: &FigureFiles,
    src: &dyn Fn(&FigureFiles) -> String,
) {
    let _ = writeln!(
        out,
        "## Fig 5: residuals and thresholds, fault-free with the heat step\n"
    );
    figure_block(out, f, src);
    let _ = writeln!(
        out,
        "| observer | threshold TH | max m/TH after k_inj | detected |"
    );
    let _ = writeln!(out, "|---:|---:|---:|---|");
    for j in 0..4 {
        let o = &ff.result.observers[j];
        let _ = writeln!(
            out,
            "| {} | {:.4e} | {} | {} |",
            j + 1,
            o.threshold,
            ratio_text(o.max_over_threshold),
            ff.delay_s(j)
                .map_or("no".into(), |d| format!("yes, delay {d:.3} s"))
        );
    }
    let _ = writeln!(out);
}

/// Fig 6: the decoupled observers against the plain one.
fn fig6_section(
    out: &mut String,
    projection: &[&ScenarioTrace],
    f: &FigureFiles,
    src: &dyn Fn(&FigureFiles) -> String,
) {
    let _ = writeln!(
        out,
        "## Fig 6: decoupled observer against the plain observer\n"
    );
    let _ = writeln!(
            out,
            "The unstructured baseline of MODEL.md 5: a plain observer without decoupling, scored by its innovation 1-norm with the same window, threshold rule and persistence. It can detect, but one residual cannot isolate.\n"
        );
    figure_block(out, f, src);
    let _ = writeln!(
        out,
        "| fault | own observer: delay | Max/θ | plain: delay | Max/θ |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|");
    for t in projection {
        let Some((fault, m)) = t.fault else { continue };
        let j = fault as usize;
        let plain = t.result.plain;
        let _ = writeln!(
            out,
            "| F{} {} = {m} | {} | {} | {} | {} |",
            fault.number(),
            fault.symbol(),
            delay_text(t.delay_s(j)),
            ratio_text(t.result.observers[j].max_over_threshold),
            delay_text(t.plain_delay_s()),
            plain.map_or("-".into(), |p| ratio_text(p.max_over_threshold))
        );
    }
    let _ = writeln!(out);
}

/// Fig 7: every fault against every observer.
fn fig7_section(
    out: &mut String,
    inputs: &ReportInputs,
    f: &FigureFiles,
    src: &dyn Fn(&FigureFiles) -> String,
) {
    let _ = writeln!(out, "## Fig 7: each fault against each observer\n");
    figure_block(out, f, src);
    let _ = writeln!(
        out,
        "Detection delay (max m/TH after k_inj) per fault and observer, seed {}:\n",
        inputs.faults.first().map_or(0, |t| t.seed)
    );
    let _ = writeln!(
        out,
        "| fault | observer 1 | observer 2 | observer 3 | observer 4 |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|");
    for t in inputs.faults {
        let Some((fault, m)) = t.fault else { continue };
        let _ = write!(out, "| F{} {} = {m} |", fault.number(), fault.symbol());
        for j in 0..4 {
            let _ = write!(
                out,
                " {} ({}) |",
                delay_text(t.delay_s(j)),
                ratio_text(t.result.observers[j].max_over_threshold)
            );
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(out);
}

fn html_page(markdown: &str) -> String {
    use pulldown_cmark::{html, Options, Parser};
    let mut body = String::new();
    html::push_html(&mut body, Parser::new_ext(markdown, Options::ENABLE_TABLES));
    format!(
        r#"<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>TMS fault detection and diagnosis: figures and report</title>
<style>
body {{ font-family: sans-serif; max-width: 1400px; margin: 2em auto; padding: 0 1em; color: #222; }}
img {{ max-width: 100%; height: auto; border: 1px solid #ddd; }}
table {{ border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; }}
th {{ background: #f3f3f3; }}
code {{ background: #f3f3f3; padding: 0 0.2em; }}
</style>
</head>
<body>
{body}</body>
</html>
"#
    )
}
