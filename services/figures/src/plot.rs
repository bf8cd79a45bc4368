//! Shared drawing pieces: colours, decimation, the residual-against-threshold panel.

use crate::render::DrawResult;
use plotters::coord::Shift;
use plotters::prelude::*;

/// Observer colours (tab10), observer j = 0..3; the plain observer is grey.
pub(crate) const OBSERVER: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];
pub(crate) const PLAIN: RGBColor = RGBColor(90, 90, 90);
pub(crate) const THRESHOLD: RGBColor = RGBColor(0, 0, 0);
pub(crate) const NONLINEAR: RGBColor = RGBColor(31, 119, 180);
pub(crate) const LINEAR: RGBColor = RGBColor(214, 39, 40);

pub(crate) const FONT: &str = "sans-serif";

/// Min-max decimation to about `2 * buckets` points: each bucket keeps its extremes in
/// time order, so peaks and threshold crossings survive at any zoom of a figure.
pub(crate) fn decimate(x: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    let n = x.len().min(y.len());
    if n <= 2 * buckets.max(1) {
        return x.iter().copied().zip(y.iter().copied()).take(n).collect();
    }
    let per = n.div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 2);
    for start in (0..n).step_by(per) {
        let end = (start + per).min(n);
        let (mut lo, mut hi) = (start, start);
        for k in start..end {
            if y[k] < y[lo] {
                lo = k;
            }
            if y[k] > y[hi] {
                hi = k;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push((x[a], y[a]));
        if b != a {
            out.push((x[b], y[b]));
        }
    }
    out
}

/// A linear range around [lo, hi] with a margin, never empty.
pub(crate) fn padded(lo: f64, hi: f64) -> std::ops::Range<f64> {
    let span = hi - lo;
    let pad = if span > 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        0.06 * span
    } else {
        // A flat trace: show it in a band of +-0.1 % (or +-1e-3) around its value.
        1e-3 * lo.abs().max(1.0)
    };
    (lo - pad)..(hi + pad)
}

/// A log range covering the positive values and the threshold.
pub(crate) fn log_bounds(values: &[&[f64]], extra: &[f64]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for v in values.iter().flat_map(|s| s.iter()).chain(extra) {
        if v.is_finite() && *v > 0.0 {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if !lo.is_finite() {
        return (1e-6, 1.0);
    }
    (lo / 1.5, hi * 3.0)
}

/// One residual against its threshold: what the paper's Figs 5 to 7 draw per observer.
pub(crate) struct ResidualPanel<'a> {
    pub caption: String,
    pub time_s: &'a [f64],
    pub m: &'a [f64],
    pub threshold: f64,
    pub colour: RGBColor,
    pub m_label: String,
    /// The sample of detection, when detected.
    pub k_detect: Option<usize>,
    pub k_inj: usize,
    /// Where the fault (or the heat step) starts, drawn as a vertical dotted line.
    pub event_s: Option<f64>,
    pub event_label: &'a str,
    /// y limits shared by a row or figure (log scale), or None for this panel's own.
    pub y_bounds: Option<(f64, f64)>,
    pub legend: bool,
    pub font_px: u32,
}

impl ResidualPanel<'_> {
    pub(crate) fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let fs = self.font_px;
        let t_end = self.time_s.last().copied().unwrap_or(1.0);
        let (lo, hi) = self
            .y_bounds
            .unwrap_or_else(|| log_bounds(&[self.m], &[self.threshold]));
        let mut chart = ChartBuilder::on(area)
            .caption(&self.caption, (FONT, fs + 2))
            .margin(6)
            .margin_right(14)
            .x_label_area_size(fs * 2 + 6)
            .y_label_area_size(fs * 4)
            .build_cartesian_2d(0.0..t_end, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .x_labels(6)
            .y_labels(5)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .label_style((FONT, fs))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        if let Some(t) = self.event_s {
            chart
                .draw_series(DashedLineSeries::new(
                    [(t, lo), (t, hi)],
                    3,
                    4,
                    RGBColor(150, 150, 150).stroke_width(1),
                ))?
                .label(self.event_label)
                .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RGBColor(150, 150, 150)));
        }
        let pts = decimate(self.time_s, self.m, 900);
        chart
            .draw_series(LineSeries::new(pts, self.colour.stroke_width(2)))?
            .label(&self.m_label)
            .legend({
                let c = self.colour;
                move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2))
            });
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, self.threshold), (t_end, self.threshold)],
                8,
                5,
                THRESHOLD.stroke_width(2),
            ))?
            .label("threshold TH")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], THRESHOLD.stroke_width(2)));
        let ratio = self.m[self.k_inj.min(self.m.len())..]
            .iter()
            .copied()
            .fold(0.0, f64::max)
            / self.threshold;
        let t_inj = self.time_s.get(self.k_inj).copied().unwrap_or(0.0);
        let note = match self.k_detect {
            Some(k) => {
                let t = self.time_s[k];
                chart.draw_series(std::iter::once(Circle::new(
                    (t, self.m[k]),
                    6,
                    RGBColor(200, 0, 0).filled(),
                )))?;
                chart.draw_series(std::iter::once(Circle::new(
                    (t, self.m[k]),
                    6,
                    BLACK.stroke_width(1),
                )))?;
                format!(
                    "detected t = {t:.3} s, delay {:.3} s; max m/TH = {}",
                    t - t_inj,
                    ratio_text(ratio)
                )
            }
            None => format!("not detected; max m/TH = {}", ratio_text(ratio)),
        };
        // The note sits in the top band of the plot, above the data (log axis).
        let y_note = hi / (hi / lo).powf(0.07);
        chart.draw_series(std::iter::once(Text::new(
            note,
            (0.02 * t_end, y_note),
            (FONT, fs).into_font().color(&BLACK),
        )))?;
        if self.legend {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .label_font((FONT, fs))
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(180, 180, 180))
                .draw()?;
        }
        Ok(())
    }
}

pub(crate) fn ratio_text(x: f64) -> String {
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

/// Draws a centred title across the top `height` pixels; returns the area below.
pub(crate) fn titled<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    subtitle: &str,
    font_px: u32,
) -> Result<DrawingArea<DB, Shift>, Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let height = if subtitle.is_empty() {
        font_px * 2
    } else {
        font_px * 3 + font_px / 2
    };
    let (top, body) = root.split_vertically(height);
    let (w, _) = top.dim_in_pixel();
    let centre = ((w / 2) as i32, (font_px / 2) as i32);
    let style = TextStyle::from((FONT, font_px).into_font())
        .pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Top,
        ))
        .color(&BLACK);
    top.draw_text(title, &style, centre)?;
    if !subtitle.is_empty() {
        let sub = TextStyle::from((FONT, font_px * 3 / 4).into_font())
            .pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Top,
            ))
            .color(&RGBColor(60, 60, 60));
        top.draw_text(
            subtitle,
            &sub,
            ((w / 2) as i32, (font_px * 2 - font_px / 4) as i32),
        )?;
    }
    Ok(body)
}
