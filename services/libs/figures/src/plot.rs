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

/// Samples left out of a residual panel's y range: the observers start at x0 and the
/// moving average holds fewer than M samples at first (1 s at the reference t_s).
pub(crate) const RANGE_SKIP_SAMPLES: usize = 500;

/// log10 bounds covering the positive values and the extras, with a margin.
pub(crate) fn log10_bounds(values: &[f64], extra: &[f64]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for v in values.iter().chain(extra) {
        if v.is_finite() && *v > 0.0 {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if !lo.is_finite() {
        return (-6.0, 0.0);
    }
    let (lo, hi) = (lo.log10(), hi.log10());
    let span = (hi - lo).max(0.3);
    (lo - 0.08 * span, hi + 0.2 * span)
}

/// Tick positions (log10 units) between `lo` and `hi`: 1-2-5 steps, or decades when
/// the range is wide.
pub(crate) fn log10_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let within = |mantissas: &[f64], every: i32| -> Vec<f64> {
        let mut out = Vec::new();
        let (e0, e1) = (lo.floor() as i32, hi.ceil() as i32);
        for e in e0..=e1 {
            if (e - e0) % every != 0 {
                continue;
            }
            for m in mantissas {
                let v = m.log10() + f64::from(e);
                if v >= lo && v <= hi {
                    out.push(v);
                }
            }
        }
        out
    };
    let fine = within(&[1.0, 2.0, 3.0, 5.0, 7.0], 1);
    if fine.len() < 3 {
        return within(&[1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0], 1);
    }
    if fine.len() <= 8 {
        return fine;
    }
    let mid = within(&[1.0, 2.0, 5.0], 1);
    if mid.len() <= 8 {
        return mid;
    }
    let mut every = 1;
    loop {
        let decades = within(&[1.0], every);
        if decades.len() <= 8 {
            return decades;
        }
        every += 1;
    }
}

/// A tick label for 10^v: plain decimals in [1e-3, 1e4), else scientific.
pub(crate) fn pow10_label(v: f64) -> String {
    let x = 10f64.powf(v);
    let rounded = {
        let digits = 2 - x.log10().floor() as i32;
        let f = 10f64.powi(digits);
        (x * f).round() / f
    };
    if (1e-3..1e4).contains(&rounded) {
        let s = format!("{rounded:.6}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{rounded:.0e}")
    }
}

/// A y axis in log10 units whose bold ticks are [`log10_ticks`] labelled as 10^v, with
/// light lines at every 1..9 mantissa when the range is within three decades.
#[derive(Clone)]
pub(crate) struct Log10Axis {
    inner: plotters::coord::types::RangedCoordf64,
    ticks: Vec<f64>,
    minor: Vec<f64>,
}

impl Log10Axis {
    pub(crate) fn new(lo: f64, hi: f64) -> Self {
        let minor = if hi - lo <= 3.0 {
            (lo.floor() as i32..=hi.ceil() as i32)
                .flat_map(|e| (1..10).map(move |m| f64::from(m).log10() + f64::from(e)))
                .filter(|v| *v >= lo && *v <= hi)
                .collect()
        } else {
            Vec::new()
        };
        Self {
            inner: (lo..hi).into(),
            ticks: log10_ticks(lo, hi),
            minor,
        }
    }
}

impl plotters::coord::ranged1d::Ranged for Log10Axis {
    type FormatOption = plotters::coord::ranged1d::NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<H: plotters::coord::ranged1d::KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() && !self.minor.is_empty() {
            self.minor.clone()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

impl plotters::coord::ranged1d::ValueFormatter<f64> for Log10Axis {
    fn format(value: &f64) -> String {
        pow10_label(*value)
    }
}

/// One residual against its threshold: what the paper's Figs 5 to 7 draw per observer.
/// The y axis is logarithmic (drawn as log10 with labelled ticks).
pub(crate) struct ResidualPanel<'a> {
    pub caption: String,
    pub time_s: &'a [f64],
    pub m: &'a [f64],
    pub threshold: f64,
    pub colour: RGBColor,
    /// The sample of detection, when detected.
    pub k_detect: Option<usize>,
    pub k_inj: usize,
    /// Where the fault (or the heat step) starts, drawn as a vertical dotted line.
    pub event_s: Option<f64>,
    pub font_px: u32,
}

impl ResidualPanel<'_> {
    pub(crate) fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let fs = self.font_px;
        let t_end = self.time_s.last().copied().unwrap_or(1.0);
        let skip = RANGE_SKIP_SAMPLES.min(self.m.len() / 10);
        let (lo, hi) = log10_bounds(&self.m[skip..], &[self.threshold]);
        let to_y = |v: f64| {
            if v > 0.0 {
                v.log10().clamp(lo, hi)
            } else {
                lo
            }
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&self.caption, (FONT, fs + 2))
            .margin(6)
            .margin_right(14)
            .x_label_area_size(fs * 2 + 6)
            .y_label_area_size(fs * 4)
            .build_cartesian_2d(0.0..t_end, Log10Axis::new(lo, hi))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .x_labels(6)
            .x_label_formatter(&|v| format!("{v}"))
            .label_style((FONT, fs))
            .light_line_style(RGBColor(240, 240, 240))
            .draw()?;
        if let Some(t) = self.event_s {
            chart.draw_series(DashedLineSeries::new(
                [(t, lo), (t, hi)],
                3,
                4,
                RGBColor(150, 150, 150).stroke_width(1),
            ))?;
        }
        let m_log: Vec<f64> = self.m.iter().map(|&v| to_y(v)).collect();
        let pts = decimate(self.time_s, &m_log, 900);
        chart.draw_series(LineSeries::new(pts, self.colour.stroke_width(2)))?;
        let th = to_y(self.threshold);
        chart.draw_series(DashedLineSeries::new(
            [(0.0, th), (t_end, th)],
            8,
            5,
            THRESHOLD.stroke_width(2),
        ))?;
        let ratio = self.m[self.k_inj.min(self.m.len())..]
            .iter()
            .copied()
            .fold(0.0, f64::max)
            / self.threshold;
        let t_inj = self.time_s.get(self.k_inj).copied().unwrap_or(0.0);
        let note = match self.k_detect {
            Some(k) => {
                let t = self.time_s[k];
                let p = (t, to_y(self.m[k]));
                chart.draw_series([
                    Circle::new(p, 6, RGBColor(200, 0, 0).filled()),
                    Circle::new(p, 6, BLACK.stroke_width(1)),
                ])?;
                format!(
                    "detected t = {t:.3} s, delay {:.3} s; max m/TH = {}",
                    t - t_inj,
                    ratio_text(ratio)
                )
            }
            None => format!("not detected; max m/TH = {}", ratio_text(ratio)),
        };
        // The note sits in the top band of the plot, above the data.
        chart.draw_series(std::iter::once(Text::new(
            note,
            (0.02 * t_end, hi - 0.03 * (hi - lo)),
            (FONT, fs).into_font().color(&BLACK),
        )))?;
        Ok(())
    }
}

pub(crate) use tms_evaluation::report::ratio_text;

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
