//! A user's own feed: column names, units, validity ranges, and the placement of each
//! sample on the nominal 500 Hz grid (gaps, repeats, time going backwards).
//!
//! Pure: it parses text lines handed to it; where the lines come from is the ingest
//! process's business.

use crate::COLUMNS;
use serde::{Deserialize, Serialize};
use tms_plant::{Measurement, Vector2, Vector6};

/// Units a feed may use; each converts to the canonical SI unit of its channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Unit {
    /// Canonical: K, rad/s, A, fraction, s.
    Si,
    /// Degrees Celsius (temperatures).
    DegC,
    /// Degrees Fahrenheit (temperatures).
    DegF,
    /// Revolutions per minute (speeds).
    Rpm,
    /// Percent (PWM commands).
    Percent,
    /// Milliseconds (the time column).
    Ms,
    /// Microseconds (the time column).
    Us,
}

impl Unit {
    #[inline]
    pub fn to_si(self, x: f64) -> f64 {
        match self {
            Unit::Si => x,
            Unit::DegC => x + 273.15,
            Unit::DegF => (x - 32.0) * 5.0 / 9.0 + 273.15,
            Unit::Rpm => x * (2.0 * std::f64::consts::PI / 60.0),
            Unit::Percent => x / 100.0,
            Unit::Ms => x * 1e-3,
            Unit::Us => x * 1e-6,
        }
    }
}

/// Where a canonical column comes from in the user's feed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColumnSource {
    /// The feed's column name.
    pub column: String,
    #[serde(default = "si")]
    pub unit: Unit,
}

fn si() -> Unit {
    Unit::Si
}

/// The feed's layout. Canonical names and SI units unless mapped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeedFormat {
    /// Column names in order, for a feed without a header line; None: the first line is
    /// the header.
    pub header: Option<Vec<String>>,
    /// Field separator.
    pub separator: char,
    /// Canonical column (t, T_fc, ..., u_fan) -> the feed's column and unit.
    pub columns: std::collections::BTreeMap<String, ColumnSource>,
    /// Lowest and highest plausible SI value per canonical column; outside is rejected.
    pub ranges: std::collections::BTreeMap<String, [f64; 2]>,
}

impl Default for FeedFormat {
    fn default() -> Self {
        let ranges = [
            ("T_fc", [200.0, 500.0]),
            ("T_h_out", [200.0, 500.0]),
            ("T_c_out", [200.0, 500.0]),
            ("w_pump", [-100.0, 3000.0]),
            ("I_pump", [-100.0, 500.0]),
            ("w_fan", [-100.0, 3000.0]),
            ("u_pump", [-0.05, 1.05]),
            ("u_fan", [-0.05, 1.05]),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        Self {
            header: None,
            separator: ',',
            columns: Default::default(),
            ranges,
        }
    }
}

/// Why a line was rejected; each is counted separately.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RowError {
    #[error("{found} fields, the header has {expected}")]
    FieldCount { expected: usize, found: usize },
    #[error("column `{column}`: `{value}` is not a number")]
    NotANumber { column: &'static str, value: String },
    #[error("column `{column}`: `{value}` is not finite")]
    NonFinite { column: &'static str, value: String },
    #[error("column `{column}`: {value} outside the plausible range [{lo}, {hi}]")]
    OutOfRange {
        column: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("not valid UTF-8")]
    NotText,
}

impl RowError {
    /// Short counter name.
    pub fn kind(&self) -> &'static str {
        match self {
            RowError::FieldCount { .. } => "malformed",
            RowError::NotANumber { .. } => "not_a_number",
            RowError::NonFinite { .. } => "non_finite",
            RowError::OutOfRange { .. } => "out_of_range",
            RowError::NotText => "malformed",
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FormatError {
    #[error("unknown canonical column `{0}` in the feed mapping (use one of {cols})", cols = COLUMNS.join(", "))]
    UnknownColumn(String),
    #[error("the feed has no column `{wanted}` (for `{canonical}`); its header: {header}")]
    MissingColumn {
        canonical: &'static str,
        wanted: String,
        header: String,
    },
}

/// A header resolved against the format: parses lines into measurements.
#[derive(Debug, Clone)]
pub struct LineParser {
    separator: char,
    width: usize,
    /// Field index and unit of each canonical column.
    fields: [(usize, Unit); 9],
    ranges: [[f64; 2]; 9],
}

impl LineParser {
    pub fn new(format: &FeedFormat, header: &[&str]) -> Result<Self, FormatError> {
        for k in format.columns.keys().chain(format.ranges.keys()) {
            if !COLUMNS.contains(&k.as_str()) {
                return Err(FormatError::UnknownColumn(k.clone()));
            }
        }
        let mut fields = [(0usize, Unit::Si); 9];
        let mut ranges = [[f64::NEG_INFINITY, f64::INFINITY]; 9];
        for (c, canonical) in COLUMNS.iter().enumerate() {
            let (wanted, unit) = match format.columns.get(*canonical) {
                Some(src) => (src.column.as_str(), src.unit),
                None => (*canonical, Unit::Si),
            };
            let Some(i) = header.iter().position(|h| h.trim() == wanted) else {
                return Err(FormatError::MissingColumn {
                    canonical,
                    wanted: wanted.to_string(),
                    header: header.join(&format.separator.to_string()),
                });
            };
            fields[c] = (i, unit);
            if let Some(r) = format.ranges.get(*canonical) {
                ranges[c] = *r;
            }
        }
        Ok(Self {
            separator: format.separator,
            width: header.len(),
            fields,
            ranges,
        })
    }

    /// One line (without its newline) into t, y and u in SI units; `k` is left 0.
    pub fn parse(&self, line: &str) -> Result<Measurement, RowError> {
        let mut cells = [""; 64];
        let mut n = 0;
        for cell in line.split(self.separator) {
            if n < cells.len() {
                cells[n] = cell;
            }
            n += 1;
        }
        if n != self.width || n > cells.len() {
            return Err(RowError::FieldCount {
                expected: self.width,
                found: n,
            });
        }
        let mut v = [0.0f64; 9];
        for c in 0..9 {
            let (i, unit) = self.fields[c];
            let text = cells[i].trim();
            let raw: f64 = text.parse().map_err(|_| RowError::NotANumber {
                column: COLUMNS[c],
                value: text.chars().take(40).collect(),
            })?;
            if !raw.is_finite() {
                return Err(RowError::NonFinite {
                    column: COLUMNS[c],
                    value: text.to_string(),
                });
            }
            let x = unit.to_si(raw);
            let [lo, hi] = self.ranges[c];
            if !(lo..=hi).contains(&x) {
                return Err(RowError::OutOfRange {
                    column: COLUMNS[c],
                    value: x,
                    lo,
                    hi,
                });
            }
            v[c] = x;
        }
        Ok(Measurement {
            k: 0,
            t_s: v[0],
            y: Vector6::new(v[1], v[2], v[3], v[4], v[5], v[6]),
            u: Vector2::new(v[7], v[8]),
        })
    }
}

/// Where a timestamp falls on the nominal sample grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// The next sample, with `missing` samples skipped before it (a gap when > 0).
    Next { seq: u64, missing: u64 },
    /// Same grid slot as the previous sample: a duplicate.
    Repeat,
    /// Earlier than the previous sample.
    Backwards,
}

/// A recorded row whose time does not move forward on the sample grid.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TimeError {
    #[error("time {t_s} s falls on the same {sample_s} s sample as the previous row ({prev_s} s)")]
    Repeated {
        t_s: f64,
        sample_s: f64,
        prev_s: f64,
    },
    #[error("time {t_s} s is before the previous row's {prev_s} s")]
    Backwards { t_s: f64, prev_s: f64 },
    /// The feed is not sampled at the design's rate: on the design's grid every sample
    /// would be a gap (or a repeat), and nothing could be decided.
    #[error(
        "the feed is sampled every {feed_s} s ({feed_hz:.1} Hz, the median of its first {intervals} intervals) but the design's sample time is [plant] t_s = {design_s} s ({design_hz:.1} Hz): set [plant] t_s = {feed_s} in the config (the model is discretised at t_s) and recalibrate"
    )]
    Rate {
        feed_s: f64,
        feed_hz: f64,
        design_s: f64,
        design_hz: f64,
        intervals: usize,
    },
}

/// The sample time of a feed from its first timestamps: their span over the samples it
/// holds (each interval counted as round(interval / median interval) samples, so a gap
/// counts its missing samples and the jitter of the stamps in between cancels), snapped
/// to a whole rate in Hz when within 0.1 % of one (rigs sample at 100, 200, 500 Hz).
/// None with fewer than 4 intervals forward.
pub fn sample_time_of(times: &[f64]) -> Option<f64> {
    let forward = || {
        times
            .windows(2)
            .map(|w| w[1] - w[0])
            .filter(|d| d.is_finite() && *d > 0.0)
    };
    let mut dt: Vec<f64> = forward().collect();
    if dt.len() < 4 {
        return None;
    }
    dt.sort_by(f64::total_cmp);
    let median = dt[dt.len() / 2];
    let (span, samples) = forward().fold((0.0, 0.0), |(span, n), d| {
        let steps = (d / median).round();
        if steps >= 1.0 {
            (span + d, n + steps)
        } else {
            (span, n)
        }
    });
    let mean = span / samples;
    let hz = 1.0 / mean;
    if (hz - hz.round()).abs() <= 1e-3 * hz && hz.round() > 0.0 {
        Some(1.0 / hz.round())
    } else {
        Some((mean * 1e7).round() / 1e7)
    }
}

/// How many intervals [`Sequencer`] looks at before it compares the feed's rate with the
/// design's, and how far the median may be from t_s (timestamp jitter and a dropped
/// sample or two leave the median alone).
pub const RATE_INTERVALS: usize = 16;
pub const RATE_TOLERANCE: f64 = 0.2;

/// How fast [`Sequencer`]'s grid follows the timestamps: slow enough to average a
/// stamp's jitter away, fast enough to follow a clock that runs a little fast or slow.
const GRID_GAIN: f64 = 0.05;

/// Places samples on the t_s grid by their timestamps: sequence numbers count the
/// missing samples, so every process sees a gap the same way. The grid is tracked
/// (each stamp pulls it by [`GRID_GAIN`] of its offset), so a stamp may be off its slot
/// by up to half a sample, whatever the rate, and a drifting clock is followed.
#[derive(Debug, Clone)]
pub struct Sequencer {
    t_s: f64,
    /// The last sample: its timestamp, sequence number and the grid's time for it.
    last: Option<(f64, u64, f64)>,
    /// The first intervals between timestamps, until the rate is checked.
    intervals: Vec<f64>,
    rate: Option<TimeError>,
}

impl Sequencer {
    pub fn new(t_s: f64) -> Self {
        Self {
            t_s,
            last: None,
            intervals: Vec::with_capacity(RATE_INTERVALS),
            rate: None,
        }
    }

    /// The feed's rate is not the design's (known after [`RATE_INTERVALS`] intervals).
    pub fn rate_error(&self) -> Option<TimeError> {
        self.rate
    }

    fn note_interval(&mut self, dt: f64) {
        if self.intervals.len() >= RATE_INTERVALS {
            return;
        }
        self.intervals.push(dt);
        if self.intervals.len() == RATE_INTERVALS {
            self.check_rate();
        }
    }

    /// Compares the median of the intervals seen so far with t_s.
    fn check_rate(&mut self) {
        if self.rate.is_some() || self.intervals.len() < 4 {
            return;
        }
        let mut sorted = self.intervals.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        if (median / self.t_s - 1.0).abs() > RATE_TOLERANCE {
            // Rounded to a microsecond: what a user would type.
            let feed_s = (median * 1e6).round() / 1e6;
            self.rate = Some(TimeError::Rate {
                feed_s,
                feed_hz: 1.0 / median,
                design_s: self.t_s,
                design_hz: 1.0 / self.t_s,
                intervals: sorted.len(),
            });
        }
    }

    /// For recorded files, where a repeated or backwards time is an error: the sequence
    /// number and the samples missing before it, or what is wrong.
    pub fn place_strict(&mut self, t: f64) -> Result<(u64, u64), TimeError> {
        let prev_s = self.last.map_or(f64::NAN, |l| l.0);
        match self.place_checked(t)? {
            Placement::Next { seq, missing } => Ok((seq, missing)),
            Placement::Repeat => Err(TimeError::Repeated {
                t_s: t,
                sample_s: self.t_s,
                prev_s,
            }),
            Placement::Backwards => Err(TimeError::Backwards { t_s: t, prev_s }),
        }
    }

    /// [`Sequencer::place`], refused once the feed's rate is known not to be the
    /// design's (the one refusal of a feed at another rate, for recordings and live feeds
    /// alike). A live feed counts repeats and backwards times; a recording refuses them.
    pub fn place_checked(&mut self, t: f64) -> Result<Placement, TimeError> {
        let placed = self.place(t);
        if !matches!(placed, Placement::Next { .. }) {
            // A repeat before the rate is known may be a faster feed: say that instead.
            self.check_rate();
        }
        match self.rate {
            Some(e) => Err(e),
            None => Ok(placed),
        }
    }

    pub fn place(&mut self, t: f64) -> Placement {
        let Some((last_t, last_seq, grid_t)) = self.last else {
            self.last = Some((t, 0, t));
            return Placement::Next { seq: 0, missing: 0 };
        };
        if t > last_t {
            self.note_interval(t - last_t);
        }
        if t < last_t {
            return Placement::Backwards;
        }
        let steps = ((t - grid_t) / self.t_s).round();
        if steps <= 0.0 {
            return Placement::Repeat;
        }
        let seq = last_seq + steps as u64;
        let slot = grid_t + steps * self.t_s;
        self.last = Some((t, seq, slot + GRID_GAIN * (t - slot)));
        Placement::Next {
            seq,
            missing: steps as u64 - 1,
        }
    }
}
