//! The figures of `launcher commission`: what the fit explains of the held-out one-step
//! errors, and each observer's statistic against its threshold on the held-out data.

use crate::plot::{decimate, padded, titled, FONT, OBSERVER, THRESHOLD};
use crate::render::{write_figure, DrawResult, Figure};
use crate::{FigureError, FigureFiles};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use tms_evaluation::Commissioning;
use tms_plant::Fault;

/// One panel: one or two traces over time, optional horizontal reference lines.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    t: &[f64],
    traces: &[(&[f64], RGBColor, &str)],
    lines: &[f64],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let finite = |v: &&f64| v.is_finite();
    let all = traces
        .iter()
        .flat_map(|(y, _, _)| y.iter())
        .chain(lines.iter());
    let lo = all
        .clone()
        .filter(finite)
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = all
        .filter(finite)
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
    let (t0, t1) = (
        t.first().copied().unwrap_or(0.0),
        t.last()
            .copied()
            .unwrap_or(1.0)
            .max(t.first().copied().unwrap_or(0.0) + 1e-9),
    );
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 18))
        .margin(6)
        .margin_right(14)
        .x_label_area_size(38)
        .y_label_area_size(64)
        .build_cartesian_2d(t0..t1, padded(lo, hi))?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .x_labels(6)
        .label_style((FONT, 15))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()?;
    for &l in lines {
        chart.draw_series(DashedLineSeries::new(
            [(t0, l), (t1, l)],
            8,
            5,
            THRESHOLD.stroke_width(1),
        ))?;
    }
    for (y, colour, label) in traces {
        let ys: Vec<f64> = y
            .iter()
            .map(|v| if v.is_finite() { *v } else { lo })
            .collect();
        let pts = decimate(t, &ys, 900);
        let c = *colour;
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    if traces.len() > 1 {
        chart
            .configure_series_labels()
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

struct FitResiduals<'a>(&'a Commissioning);

impl Figure for FitResiduals<'_> {
    fn size_px(&self) -> (u32, u32) {
        (1600, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let b = &self.0.block_trace;
        let body = titled(
            root,
            "Held-out one-step errors: block means over their noise level",
            "grey: the design's parameters; colour: the fitted plant (and the transient model where kept); 0 is a perfect model",
            24,
        )?;
        for (j, area) in body.split_evenly((2, 2)).iter().enumerate() {
            panel(
                area,
                &format!("observer {} ({})", j + 1, Fault::ALL[j].name()),
                &b.t_s,
                &[
                    (&b.design[j], RGBColor(170, 170, 170), "design"),
                    (&b.fitted[j], OBSERVER[j], "fitted"),
                ],
                &[0.0],
            )?;
        }
        Ok(())
    }
}

struct HeldOut<'a>(&'a Commissioning, f64);

impl Figure for HeldOut<'_> {
    fn size_px(&self) -> (u32, u32) {
        (1600, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let (c, margin) = (self.0, self.1);
        let r = &c.ratio_trace;
        let body = titled(
            root,
            &format!("Held-out healthy data through the chosen detector: {}", c.chosen().label),
            &format!("statistic over its threshold, peak of each 0.1 s; dashed: the threshold (1) and the margin it must keep (1/{margin})"),
            24,
        )?;
        for (j, area) in body.split_evenly((2, 2)).iter().enumerate() {
            panel(
                area,
                &format!("observer {} ({})", j + 1, Fault::ALL[j].name()),
                &r.t_s,
                &[(&r.ratio[j], OBSERVER[j], "m / threshold")],
                &[1.0, 1.0 / margin],
            )?;
        }
        Ok(())
    }
}

/// `commissioning-fit` and `commissioning-holdout` in `dir` (PNG and SVG).
pub fn write_commissioning(
    dir: &Path,
    c: &Commissioning,
    margin: f64,
) -> Result<Vec<FigureFiles>, FigureError> {
    if c.ratio_trace.t_s.is_empty() || c.block_trace.t_s.is_empty() {
        return Err(FigureError::NoData("commissioning".into()));
    }
    Ok(vec![
        write_figure(
            dir,
            "commissioning-fit",
            "What the fit explains: held-out block means of each observer's one-step error, design against fitted",
            &FitResiduals(c),
        )?,
        write_figure(
            dir,
            "commissioning-holdout",
            "Each observer's statistic against its threshold on the held-out healthy data",
            &HeldOut(c, margin),
        )?,
    ])
}
