//! The figures: the paper's Figs 3 to 7 and the magnitude sweeps.

use crate::plot::{
    decimate, padded, titled, Log10Axis, ResidualPanel, FONT, LINEAR, NONLINEAR, OBSERVER, PLAIN,
};
use crate::render::{write_figure, DrawResult, Figure};
use crate::{FigureError, FigureFiles};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use tms_evaluation::{CampaignResult, LinearisationTrace, ScenarioTrace};
use tms_plant::{Fault, CHANNELS, CHANNEL_UNITS};

fn fault_label(fault: Option<(Fault, f64)>) -> String {
    match fault {
        None => "fault-free".into(),
        Some((f, m)) => format!("F{} {} {} = {m}", f.number(), f.name(), f.symbol()),
    }
}

/// A fraction as a percentage, in scientific notation when tiny.
pub(crate) fn percent(v: f64) -> String {
    let p = 100.0 * v;
    if p != 0.0 && p.abs() < 0.01 {
        format!("{p:.1e} %")
    } else {
        format!("{p:.2} %")
    }
}

fn unit_value(x: f64, unit: &str) -> String {
    if x == 0.0 {
        format!("0 {unit}")
    } else if x.abs() >= 0.01 && x.abs() < 1e4 {
        format!("{x:.3} {unit}")
    } else {
        format!("{x:.2e} {unit}")
    }
}

// ---------------------------------------------------------------- Fig 3

struct Linearisation<'a> {
    trace: &'a LinearisationTrace,
    label: String,
}

impl Figure for Linearisation<'_> {
    fn size_px(&self) -> (u32, u32) {
        (1600, 1200)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let t = self.trace;
        let body = titled(
            root,
            &format!("Nonlinear vs linearised response: {}", self.label),
            "nonlinear plant g: solid; linearisation at (x0, u0, d0): dashed; noise-free; RMSE over 0-20 s, NRMSE = RMSE / range (paper Eq 27-28)",
            24,
        )?;
        let panels = body.split_evenly((3, 2));
        for (i, area) in panels.iter().enumerate() {
            let nl: Vec<f64> = t.nonlinear.iter().map(|x| x[i]).collect();
            let li: Vec<f64> = t.linear.iter().map(|x| x[i]).collect();
            let lo = nl.iter().chain(&li).copied().fold(f64::INFINITY, f64::min);
            let hi = nl
                .iter()
                .chain(&li)
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            let unit = CHANNEL_UNITS[i];
            let nrmse = t.nrmse_range[i].map_or("- (state does not move)".to_string(), percent);
            let caption = format!(
                "{} [{unit}]: RMSE {}, NRMSE {nrmse}",
                CHANNELS[i],
                unit_value(t.rmse[i], unit)
            );
            let t_end = t.time_s.last().copied().unwrap_or(1.0);
            let mut chart = ChartBuilder::on(area)
                .caption(caption, (FONT, 18))
                .margin(8)
                .margin_right(16)
                .x_label_area_size(36)
                .y_label_area_size(80)
                .build_cartesian_2d(0.0..t_end, padded(lo, hi))?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(format!("{} [{unit}]", CHANNELS[i]))
                .label_style((FONT, 15))
                .y_label_formatter(&|v| tick(*v))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()?;
            chart
                .draw_series(LineSeries::new(
                    decimate(&t.time_s, &nl, 800),
                    NONLINEAR.stroke_width(3),
                ))?
                .label("nonlinear")
                .legend(|(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], NONLINEAR.stroke_width(3))
                });
            chart
                .draw_series(DashedLineSeries::new(
                    decimate(&t.time_s, &li, 800),
                    10,
                    6,
                    LINEAR.stroke_width(2),
                ))?
                .label("linearised")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], LINEAR.stroke_width(2)));
            if i == 0 {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::LowerRight)
                    .label_font((FONT, 15))
                    .background_style(WHITE.mix(0.85))
                    .border_style(RGBColor(180, 180, 180))
                    .draw()?;
            }
        }
        Ok(())
    }
}

/// Paper Fig 3: one figure per excitation, `fig3-linearisation-<slug>`.
pub fn write_linearisation(
    dir: &Path,
    traces: &[LinearisationTrace],
    heat_step_w: [f64; 2],
) -> Result<Vec<FigureFiles>, FigureError> {
    traces
        .iter()
        .map(|t| {
            let label = t.excitation.label(heat_step_w);
            let name = format!("fig3-linearisation-{}", t.excitation.slug());
            let title = format!("Fig 3: nonlinear vs linearised response, {label}");
            write_figure(dir, &name, &title, &Linearisation { trace: t, label })
        })
        .collect()
}

// ---------------------------------------------------------------- Fig 4

struct Estimates<'a> {
    trace: &'a ScenarioTrace,
    /// The zoomed time window of the right-hand column [s].
    zoom_s: (f64, f64),
}

/// Samples skipped before an estimate's RMSE: the observers start at x0 and settle
/// within a few tau_obs (0.05 s); 500 samples is 1 s at the reference t_s.
pub(crate) const SETTLE_SAMPLES: usize = 500;

/// The three temperatures: the paper's Fig 4 shows these.
const TEMPERATURES: [usize; 3] = [0, 1, 2];

impl Estimates<'_> {
    /// Channel `i`'s panel title: over the whole run with the estimates' RMSE, or the
    /// zoom's window.
    fn caption(&self, i: usize, (t0, t1): (f64, f64)) -> String {
        let tr = self.trace;
        let (unit, sigma) = (CHANNEL_UNITS[i], tr.sigma_y[i]);
        if t0 > 0.0 {
            return format!("{} [{unit}], zoom {t0}-{t1} s", CHANNELS[i]);
        }
        let rmse: Vec<String> = (0..4)
            .map(|j| {
                let e = tr
                    .estimate_rmse(j, SETTLE_SAMPLES)
                    .map_or(f64::NAN, |r| r[i]);
                format!("{e:.3}")
            })
            .collect();
        format!(
            "{} [{unit}], sigma_y = {sigma} {unit}; xhat RMSE (t >= {} s), observers 1-4: {} {unit}",
            CHANNELS[i],
            SETTLE_SAMPLES as f64 * tr.sample_period_s,
            rmse.join(" / ")
        )
    }

    fn panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        i: usize,
        window: (f64, f64),
        legend: bool,
    ) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let tr = self.trace;
        let (t0, t1) = window;
        let ks: Vec<usize> = (0..tr.time_s.len())
            .filter(|&k| tr.time_s[k] >= t0 && tr.time_s[k] <= t1)
            .collect();
        if ks.is_empty() {
            return Err(format!("no sample in the window {t0}-{t1} s").into());
        }
        let time: Vec<f64> = ks.iter().map(|&k| tr.time_s[k]).collect();
        let sigma = tr.sigma_y[i];
        let x: Vec<f64> = ks.iter().map(|&k| tr.x_true[k][i]).collect();
        let y: Vec<f64> = ks.iter().map(|&k| tr.y[k][i]).collect();
        let est: Vec<Vec<f64>> = (0..4)
            .map(|j| ks.iter().map(|&k| tr.estimates[j][k][i]).collect())
            .collect();
        let all = || y.iter().chain(est.iter().flatten()).chain(&x).copied();
        let xlo = x.iter().copied().fold(f64::INFINITY, f64::min);
        let xhi = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lo = all().fold(f64::INFINITY, f64::min).min(xlo - 3.0 * sigma);
        let hi = all()
            .fold(f64::NEG_INFINITY, f64::max)
            .max(xhi + 3.0 * sigma);
        let unit = CHANNEL_UNITS[i];
        let mut chart = ChartBuilder::on(area)
            .caption(self.caption(i, window), (FONT, 17))
            .margin(8)
            .margin_right(16)
            .x_label_area_size(36)
            .y_label_area_size(80)
            .build_cartesian_2d(t0..t1, padded(lo, hi))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(format!("{} [{unit}]", CHANNELS[i]))
            .label_style((FONT, 15))
            .y_label_formatter(&|v| tick(*v))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        let band_colour = RGBColor(31, 119, 180).mix(0.15);
        if sigma > 0.0 {
            let band = decimate(&time, &x, 600);
            let mut poly: Vec<(f64, f64)> =
                band.iter().map(|&(t, v)| (t, v + 3.0 * sigma)).collect();
            poly.extend(band.iter().rev().map(|&(t, v)| (t, v - 3.0 * sigma)));
            chart
                .draw_series(std::iter::once(Polygon::new(poly, band_colour.filled())))?
                .label("x +- 3 sigma_y")
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 20, y + 5)], band_colour.filled())
                });
        }
        let grey = RGBColor(150, 150, 150);
        chart
            .draw_series(LineSeries::new(
                decimate(&time, &y, 700),
                grey.stroke_width(1),
            ))?
            .label("measurement y")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], grey));
        if ks.len() <= 1000 {
            chart.draw_series(
                time.iter()
                    .zip(&y)
                    .map(|(&t, &v)| Circle::new((t, v), 2, grey.filled())),
            )?;
        }
        for j in 0..4 {
            let c = OBSERVER[j];
            chart
                .draw_series(LineSeries::new(
                    decimate(&time, &est[j], 700),
                    c.mix(0.8).stroke_width(1),
                ))?
                .label(format!("xhat observer {}", j + 1))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
        }
        chart
            .draw_series(LineSeries::new(
                decimate(&time, &x, 700),
                BLACK.stroke_width(2),
            ))?
            .label("true x")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        if legend {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .label_font((FONT, 14))
                .background_style(WHITE.mix(0.9))
                .border_style(RGBColor(180, 180, 180))
                .draw()?;
        }
        Ok(())
    }
}

impl Figure for Estimates<'_> {
    fn size_px(&self) -> (u32, u32) {
        (1600, 1200)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let tr = self.trace;
        let body = titled(
            root,
            &format!(
                "Observer outputs vs noisy measurements, temperatures, {}, heat step at {} s, seed {}",
                fault_label(tr.fault),
                tr.heat_step_k as f64 * tr.sample_period_s,
                tr.seed
            ),
            "shaded: true output +- 3 sigma_y; grey: measurement y; black: true output x; colours: xhat of observers 1-4; right: zoom",
            24,
        )?;
        let panels = body.split_evenly((3, 2));
        let t_end = tr.time_s.last().copied().unwrap_or(1.0);
        for (row, &i) in TEMPERATURES.iter().enumerate() {
            self.panel(&panels[2 * row], i, (0.0, t_end), row == 0)?;
            self.panel(&panels[2 * row + 1], i, self.zoom_s, false)?;
        }
        Ok(())
    }
}

/// A tick label without trailing zeros: 354, 353.8, 320.65.
fn tick(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// Paper Fig 4: `fig4-observer-outputs`, the three temperatures over the run and in the
/// zoomed window `zoom_s`.
pub fn write_estimates(
    dir: &Path,
    trace: &ScenarioTrace,
    zoom_s: (f64, f64),
) -> Result<FigureFiles, FigureError> {
    if trace
        .estimates
        .iter()
        .any(|e| e.len() != trace.time_s.len())
    {
        return Err(FigureError::NoData(
            "fig4: the trace was recorded without estimates".into(),
        ));
    }
    write_figure(
        dir,
        "fig4-observer-outputs",
        &format!(
            "Fig 4: observer outputs against the noisy measurements with a +-3 sigma band, temperatures ({}, seed {}; right: {}-{} s)",
            fault_label(trace.fault),
            trace.seed,
            zoom_s.0,
            zoom_s.1
        ),
        &Estimates { trace, zoom_s },
    )
}

// ---------------------------------------------------------------- Fig 5

struct FaultFree<'a> {
    trace: &'a ScenarioTrace,
}

impl Figure for FaultFree<'_> {
    fn size_px(&self) -> (u32, u32) {
        (1600, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let tr = self.trace;
        let body = titled(
            root,
            &format!(
                "Residuals and thresholds of the four observers, fault-free with the heat step, seed {}",
                tr.seed
            ),
            "solid: m_j = moving average of |r_j| over M samples; dashed: TH_j from the run's own baseline k < k_inj; dotted: heat step; red dot: detection; log scale",
            24,
        )?;
        let t_step = tr.heat_step_k as f64 * tr.sample_period_s;
        for (j, area) in body.split_evenly((2, 2)).iter().enumerate() {
            ResidualPanel {
                caption: format!("observer {} ({})", j + 1, Fault::ALL[j].name()),
                time_s: &tr.time_s,
                m: &tr.m[j],
                threshold: tr.result.observers[j].threshold,
                colour: OBSERVER[j],
                k_detect: tr.result.observers[j].k_detect,
                k_inj: tr.k_inj,
                event_s: Some(t_step),
                font_px: 16,
            }
            .draw(area)?;
        }
        Ok(())
    }
}

/// Paper Fig 5: `fig5-fault-free-residuals`.
pub fn write_fault_free_residuals(
    dir: &Path,
    trace: &ScenarioTrace,
) -> Result<FigureFiles, FigureError> {
    write_figure(
        dir,
        "fig5-fault-free-residuals",
        &format!(
            "Fig 5: residual magnitudes and thresholds of all four observers, fault-free with the heat step (seed {})",
            trace.seed
        ),
        &FaultFree { trace },
    )
}

// ---------------------------------------------------------------- Fig 6

struct Projection<'a> {
    traces: &'a [&'a ScenarioTrace],
}

impl Figure for Projection<'_> {
    fn size_px(&self) -> (u32, u32) {
        (1600, 500 * self.traces.len() as u32 + 80)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let body = titled(
            root,
            "Decoupled observer (W-projected residual) vs plain observer (innovation 1-norm)",
            "solid: m (same window, MAD threshold rule and persistence for both); dashed: threshold; dotted: fault onset; red dot: detection; the plain observer has no H, T or W",
            24,
        )?;
        let rows = body.split_evenly((self.traces.len(), 2));
        for (row, tr) in self.traces.iter().enumerate() {
            let Some((f, _)) = tr.fault else {
                return Err("Fig 6 needs fault traces".into());
            };
            let j = f as usize;
            let plain = tr.result.plain.ok_or("Fig 6 needs the plain observer")?;
            let t_inj = tr.k_inj as f64 * tr.sample_period_s;
            ResidualPanel {
                caption: format!("{}: observer {} (decoupled)", fault_label(tr.fault), j + 1),
                time_s: &tr.time_s,
                m: &tr.m[j],
                threshold: tr.result.observers[j].threshold,
                colour: OBSERVER[j],
                k_detect: tr.result.observers[j].k_detect,
                k_inj: tr.k_inj,
                event_s: Some(t_inj),
                font_px: 16,
            }
            .draw(&rows[2 * row])?;
            ResidualPanel {
                caption: format!("{}: plain observer", fault_label(tr.fault)),
                time_s: &tr.time_s,
                m: &tr.plain_m,
                threshold: plain.threshold,
                colour: PLAIN,
                k_detect: plain.k_detect,
                k_inj: tr.k_inj,
                event_s: Some(t_inj),
                font_px: 16,
            }
            .draw(&rows[2 * row + 1])?;
        }
        Ok(())
    }
}

/// Paper Fig 6: `fig6-decoupled-vs-plain`, one row per fault trace (recorded with the
/// plain observer).
pub fn write_projection_vs_plain(
    dir: &Path,
    traces: &[&ScenarioTrace],
) -> Result<FigureFiles, FigureError> {
    if traces.is_empty() || traces.iter().any(|t| t.plain_m.len() != t.time_s.len()) {
        return Err(FigureError::NoData(
            "fig6: fault traces recorded with the plain observer".into(),
        ));
    }
    let faults: Vec<String> = traces
        .iter()
        .filter_map(|t| t.fault.map(|(f, _)| format!("F{}", f.number())))
        .collect();
    write_figure(
        dir,
        "fig6-decoupled-vs-plain",
        &format!(
            "Fig 6: the decoupled observer against the plain observer for {}",
            faults.join(" and ")
        ),
        &Projection { traces },
    )
}

// ---------------------------------------------------------------- Fig 7

struct Grid<'a> {
    traces: &'a [ScenarioTrace],
}

impl Figure for Grid<'_> {
    fn size_px(&self) -> (u32, u32) {
        (2000, 1500)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let body = titled(
            root,
            "Each fault against each observer: m_j (solid), TH_j (dashed), detection marker and delay",
            "rows: fault injected at k_inj (Table 2 magnitude, with the heat step); columns: observer 1-4; dotted: fault onset; red dot: detection; log scale",
            26,
        )?;
        let n = self.traces.len();
        let panels = body.split_evenly((n, 4));
        for (row, tr) in self.traces.iter().enumerate() {
            let t_inj = tr.k_inj as f64 * tr.sample_period_s;
            for j in 0..4 {
                let fault = tr.fault.map(|(f, _)| f.number()).unwrap_or(0);
                ResidualPanel {
                    caption: format!(
                        "F{fault} {} -> observer {}{}",
                        tr.fault.map_or("", |(f, _)| f.name()),
                        j + 1,
                        if fault == j + 1 { " (own)" } else { "" }
                    ),
                    time_s: &tr.time_s,
                    m: &tr.m[j],
                    threshold: tr.result.observers[j].threshold,
                    colour: OBSERVER[j],
                    k_detect: tr.result.observers[j].k_detect,
                    k_inj: tr.k_inj,
                    event_s: Some(t_inj),
                    font_px: 14,
                }
                .draw(&panels[row * 4 + j])?;
            }
        }
        Ok(())
    }
}

/// Paper Fig 7: `fig7-fault-observer-grid`, one row per fault trace.
pub fn write_fault_grid(dir: &Path, traces: &[ScenarioTrace]) -> Result<FigureFiles, FigureError> {
    if traces.is_empty() {
        return Err(FigureError::NoData("fig7: no fault traces".into()));
    }
    write_figure(
        dir,
        "fig7-fault-observer-grid",
        &format!(
            "Fig 7: the {} x 4 grid, each fault against each observer (seed {})",
            traces.len(),
            traces[0].seed
        ),
        &Grid { traces },
    )
}

// ---------------------------------------------------------------- sweeps

/// A magnitude sweep of one fault: one campaign per observer form, each with one case per
/// magnitude (as `launcher evaluate --fault F --magnitudes ...` runs it).
#[derive(Debug, Clone)]
pub struct Sweep {
    pub fault: Fault,
    pub results: Vec<CampaignResult>,
}

/// Line style per observer form of a sweep: colour and dash (0: solid).
const FORM_STYLE: [(RGBColor, u32); 3] = [
    (RGBColor(31, 119, 180), 0),
    (RGBColor(255, 127, 14), 10),
    (RGBColor(148, 103, 189), 4),
];

fn form_line<DB: DrawingBackend>(
    chart: &mut ChartContext<DB, Cartesian2d<Log10Axis, RangedCoordf64>>,
    points: Vec<(f64, f64)>,
    form: usize,
    width: u32,
    label: Option<String>,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (colour, dash) = FORM_STYLE[form % FORM_STYLE.len()];
    let style = colour.stroke_width(width);
    let series = if dash == 0 {
        chart.draw_series(LineSeries::new(points, style))?
    } else {
        chart.draw_series(DashedLineSeries::new(points, dash, dash * 3 / 5, style))?
    };
    if let Some(l) = label {
        series.label(l).legend(move |(x, y)| {
            PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(width))
        });
    }
    Ok(())
}

struct Sweeps<'a> {
    sweeps: &'a [Sweep],
}

impl Figure for Sweeps<'_> {
    fn size_px(&self) -> (u32, u32) {
        (500 * self.sweeps.len().max(1) as u32, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let runs = self
            .sweeps
            .first()
            .and_then(|s| s.results.first())
            .map_or(0, |r| r.runs);
        let body = titled(
            root,
            &format!("Detection rate and delay against fault magnitude, R = {runs} runs per point"),
            "top: runs detected by the matching observer (dots) and runs with a cross-detection (x, thin); bottom: delay mean +- std of the detecting runs; grey dotted: Table 2 magnitude",
            22,
        )?;
        let n = self.sweeps.len();
        let panels = body.split_evenly((2, n));
        for (c, sw) in self.sweeps.iter().enumerate() {
            let column = SweepColumn::new(sw);
            column.rate(&panels[c], c == 0)?;
            column.delay(&panels[n + c])?;
        }
        Ok(())
    }
}

/// One fault's column of the sweeps figure: its log magnitude axis and title.
struct SweepColumn<'a> {
    sw: &'a Sweep,
    title: String,
    /// Its own observer.
    own: usize,
    ref_m: f64,
    xlo: f64,
    xhi: f64,
}

fn lx(m: f64) -> f64 {
    m.log10()
}

impl<'a> SweepColumn<'a> {
    fn new(sw: &'a Sweep) -> Self {
        let mags: Vec<f64> = sw
            .results
            .iter()
            .flat_map(|r| r.cases.iter().map(|c| c.magnitude))
            .filter(|m| *m > 0.0)
            .collect();
        let ref_m = sw.fault.reference_magnitude();
        // Magnitudes span decades (the limits of F1-F3 are below 1 %): log axis.
        let (mlo, mhi) = mags
            .iter()
            .fold((ref_m, ref_m), |(lo, hi), &m| (lo.min(m), hi.max(m)));
        let (xlo, xhi) = (mlo.log10() - 0.12, mhi.log10() + 0.12);
        let title = format!(
            "F{} {} ({})",
            sw.fault.number(),
            sw.fault.name(),
            sw.fault.symbol()
        );
        let own = sw.fault as usize;

        Self {
            sw,
            title,
            own,
            ref_m,
            xlo,
            xhi,
        }
    }

    /// The top panel: runs detected by the own observer, and cross-detections.
    fn rate<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, legend: bool) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let (sw, title, own) = (self.sw, &self.title, self.own);
        let (ref_m, xlo, xhi) = (self.ref_m, self.xlo, self.xhi);
        let grey = RGBColor(150, 150, 150);
        let mut rate = ChartBuilder::on(area)
            .caption(format!("{title}: detected [%]"), (FONT, 17))
            .margin(8)
            .margin_right(16)
            .x_label_area_size(36)
            .y_label_area_size(52)
            .build_cartesian_2d(Log10Axis::new(xlo, xhi), -5.0..105.0)?;
        rate.configure_mesh()
            .x_desc(format!("{} (log scale)", sw.fault.symbol()))
            .y_desc("runs [%]")
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style((FONT, 14))
            .light_line_style(RGBColor(240, 240, 240))
            .draw()?;
        rate.draw_series(DashedLineSeries::new(
            [(lx(ref_m), -5.0), (lx(ref_m), 105.0)],
            2,
            4,
            grey.stroke_width(1),
        ))?;
        for (f, r) in sw.results.iter().enumerate() {
            let (col, _) = FORM_STYLE[f % FORM_STYLE.len()];
            let pts: Vec<(f64, f64)> = r
                .cases
                .iter()
                .map(|cs| (lx(cs.magnitude), cs.per_observer[own].detected_pct))
                .collect();
            form_line(
                &mut rate,
                pts.clone(),
                f,
                3,
                Some(format!("{}: detected", r.observer_form)),
            )?;
            rate.draw_series(pts.iter().map(|&p| Circle::new(p, 4, col.filled())))?;
            let cross: Vec<(f64, f64)> = r
                .cases
                .iter()
                .map(|cs| {
                    (
                        lx(cs.magnitude),
                        100.0 * cs.runs_with_cross_detection as f64 / r.runs.max(1) as f64,
                    )
                })
                .collect();
            form_line(
                &mut rate,
                cross.clone(),
                f,
                1,
                Some(format!("{}: cross-detection", r.observer_form)),
            )?;
            rate.draw_series(cross.iter().map(|&p| Cross::new(p, 5, col.stroke_width(2))))?;
        }
        if legend {
            rate.configure_series_labels()
                .position(SeriesLabelPosition::MiddleRight)
                .label_font((FONT, 13))
                .background_style(WHITE.mix(0.9))
                .border_style(RGBColor(180, 180, 180))
                .draw()?;
        }

        Ok(())
    }

    /// The bottom panel: the delay of the detecting runs, mean +- std.
    fn delay<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let (sw, title, own) = (self.sw, &self.title, self.own);
        let (ref_m, xlo, xhi) = (self.ref_m, self.xlo, self.xhi);
        let grey = RGBColor(150, 150, 150);
        let delays: Vec<(usize, f64, f64, f64)> = sw
            .results
            .iter()
            .enumerate()
            .flat_map(|(f, r)| {
                r.cases.iter().filter_map(move |cs| {
                    let s = &cs.per_observer[own];
                    Some((
                        f,
                        lx(cs.magnitude),
                        s.delay_mean_s?,
                        s.delay_std_s.unwrap_or(0.0),
                    ))
                })
            })
            .collect();
        let dhi = delays
            .iter()
            .map(|d| d.2 + d.3)
            .fold(0.0f64, f64::max)
            .max(0.05)
            * 1.1;
        let mut delay = ChartBuilder::on(area)
            .caption(format!("{title}: delay [s]"), (FONT, 17))
            .margin(8)
            .margin_right(16)
            .x_label_area_size(36)
            .y_label_area_size(52)
            .build_cartesian_2d(Log10Axis::new(xlo, xhi), 0.0..dhi)?;
        delay
            .configure_mesh()
            .x_desc(format!("{} (log scale)", sw.fault.symbol()))
            .y_desc("delay of detecting runs [s]")
            .label_style((FONT, 14))
            .light_line_style(RGBColor(240, 240, 240))
            .draw()?;
        delay.draw_series(DashedLineSeries::new(
            [(lx(ref_m), 0.0), (lx(ref_m), dhi)],
            2,
            4,
            grey.stroke_width(1),
        ))?;
        for f in 0..sw.results.len() {
            let (col, _) = FORM_STYLE[f % FORM_STYLE.len()];
            // Offset the forms a little so that equal values stay visible.
            let dx = 0.012 * f as f64;
            let pts: Vec<(f64, f64, f64)> = delays
                .iter()
                .filter(|d| d.0 == f)
                .map(|d| (d.1 + dx, d.2, d.3))
                .collect();
            form_line(
                &mut delay,
                pts.iter().map(|d| (d.0, d.1)).collect(),
                f,
                1,
                None,
            )?;
            delay.draw_series(pts.iter().map(|&(x, m, sd)| {
                ErrorBar::new_vertical(x, (m - sd).max(0.0), m, m + sd, col.stroke_width(2), 8)
            }))?;
            delay.draw_series(
                pts.iter()
                    .map(|&(x, m, _)| Circle::new((x, m), 4, col.filled())),
            )?;
        }
        Ok(())
    }
}

/// The sweeps: `sweeps-detection-vs-magnitude`, rate and delay per fault.
pub fn write_sweeps(dir: &Path, sweeps: &[Sweep]) -> Result<FigureFiles, FigureError> {
    if sweeps.is_empty() || sweeps.iter().any(|s| s.results.is_empty()) {
        return Err(FigureError::NoData("sweeps: no campaign".into()));
    }
    let runs = sweeps[0].results[0].runs;
    write_figure(
        dir,
        "sweeps-detection-vs-magnitude",
        &format!(
            "Detection rate and delay against magnitude for each fault, R = {runs} runs per point"
        ),
        &Sweeps { sweeps },
    )
}
