//! The canonical sensor CSV: `t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan`,
//! SI units (s, K, rad/s, A, PWM fraction), one row per 500 Hz sample.
//!
//! The reader streams: rows already read stay valid when a later row is bad, and every
//! error names the line and the column. Columns may come in any order; extra columns are
//! ignored. Values are written in Rust's shortest round-trip form, so a simulated feed
//! read back is bit-identical to the one in memory.

pub mod capture;
pub mod mapping;

pub use mapping::{
    sample_time_of, ColumnSource, FeedFormat, FormatError, LineParser, Placement, RowError,
    Sequencer, TimeError, Unit, RATE_INTERVALS, RATE_TOLERANCE,
};

use std::io::{Read, Write};
use tms_plant::{Measurement, Vector2, Vector6};

/// Column names in canonical order.
pub const COLUMNS: [&str; 9] = [
    "t", "T_fc", "T_h_out", "T_c_out", "w_pump", "I_pump", "w_fan", "u_pump", "u_fan",
];
/// Units of the columns, in the same order.
pub const UNITS: [&str; 9] = ["s", "K", "K", "K", "rad/s", "A", "rad/s", "1", "1"];

#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    #[error("line {line}: missing column `{column}` (header has: {header})")]
    MissingColumn {
        line: u64,
        column: &'static str,
        header: String,
    },
    #[error("line {line}: column `{column}` appears twice in the header")]
    DuplicateColumn { line: u64, column: &'static str },
    #[error("line {line}: {found} fields, the header has {expected}")]
    FieldCount {
        line: u64,
        expected: usize,
        found: usize,
    },
    #[error("line {line}, column `{column}`: `{value}` is not a number")]
    NotANumber {
        line: u64,
        column: &'static str,
        value: String,
    },
    #[error("line {line}, column `{column}`: `{value}` is not finite")]
    NonFinite {
        line: u64,
        column: &'static str,
        value: String,
    },
    #[error("line {line}: {source}")]
    Syntax { line: u64, source: csv::Error },
    #[error("empty file: no header line")]
    Empty,
}

/// Writes the header and one row per measurement.
pub fn write_csv<W: Write>(
    w: W,
    samples: impl IntoIterator<Item = Measurement>,
) -> Result<(), csv::Error> {
    let mut out = csv::WriterBuilder::new().from_writer(w);
    out.write_record(COLUMNS)?;
    let mut row: Vec<String> = Vec::with_capacity(9);
    for m in samples {
        row.clear();
        row.push(m.t_s.to_string());
        row.extend(m.y.iter().map(|v| v.to_string()));
        row.extend(m.u.iter().map(|v| v.to_string()));
        out.write_record(&row)?;
    }
    out.flush()?;
    Ok(())
}

/// A streaming reader of canonical CSV rows.
pub struct CsvReader<R: Read> {
    rdr: csv::Reader<R>,
    /// Position of each canonical column in the file's rows.
    map: [usize; 9],
    width: usize,
    record: csv::StringRecord,
    k: usize,
    failed: bool,
}

impl<R: Read> CsvReader<R> {
    /// Reads and checks the header.
    pub fn new(input: R) -> Result<Self, CsvError> {
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(input);
        let mut header = csv::StringRecord::new();
        let got = rdr
            .read_record(&mut header)
            .map_err(|source| CsvError::Syntax { line: 1, source })?;
        if !got {
            return Err(CsvError::Empty);
        }
        let line = header.position().map_or(1, |p| p.line());
        let mut map = [usize::MAX; 9];
        for (i, name) in header.iter().enumerate() {
            if let Some(c) = COLUMNS.iter().position(|c| *c == name) {
                if map[c] != usize::MAX {
                    return Err(CsvError::DuplicateColumn {
                        line,
                        column: COLUMNS[c],
                    });
                }
                map[c] = i;
            }
        }
        if let Some(c) = map.iter().position(|&i| i == usize::MAX) {
            return Err(CsvError::MissingColumn {
                line,
                column: COLUMNS[c],
                header: header.iter().collect::<Vec<_>>().join(","),
            });
        }
        Ok(Self {
            width: header.len(),
            rdr,
            map,
            record: csv::StringRecord::new(),
            k: 0,
            failed: false,
        })
    }

    fn parse_row(&mut self) -> Result<Option<Measurement>, CsvError> {
        loop {
            let got = self.rdr.read_record(&mut self.record).map_err(|source| {
                let line = source.position().map_or(0, |p| p.line());
                CsvError::Syntax { line, source }
            })?;
            if !got {
                return Ok(None);
            }
            // Blank lines carry nothing; skip them rather than fail.
            if self.record.len() == 1 && self.record[0].is_empty() {
                continue;
            }
            break;
        }
        let line = self.record.position().map_or(0, |p| p.line());
        if self.record.len() != self.width {
            return Err(CsvError::FieldCount {
                line,
                expected: self.width,
                found: self.record.len(),
            });
        }
        let mut v = [0.0f64; 9];
        for (c, slot) in v.iter_mut().enumerate() {
            let text = &self.record[self.map[c]];
            let x: f64 = text.parse().map_err(|_| CsvError::NotANumber {
                line,
                column: COLUMNS[c],
                value: text.to_string(),
            })?;
            if !x.is_finite() {
                return Err(CsvError::NonFinite {
                    line,
                    column: COLUMNS[c],
                    value: text.to_string(),
                });
            }
            *slot = x;
        }
        let k = self.k;
        self.k += 1;
        Ok(Some(Measurement {
            k,
            t_s: v[0],
            y: Vector6::new(v[1], v[2], v[3], v[4], v[5], v[6]),
            u: Vector2::new(v[7], v[8]),
        }))
    }
}

impl<R: Read> Iterator for CsvReader<R> {
    type Item = Result<Measurement, CsvError>;

    /// Rows in order; after the first error the iterator ends.
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        match self.parse_row() {
            Ok(Some(m)) => Some(Ok(m)),
            Ok(None) => None,
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

/// A recording that cannot be opened or read; every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("cannot open {path}: {source}")]
    Open {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: bad header: {source}")]
    Header { path: String, source: CsvError },
    #[error("{path}: {source}")]
    Csv { path: String, source: CsvError },
    #[error("{path}: {source}")]
    Capture {
        path: String,
        source: capture::CaptureError,
    },
}

/// A recording on disk, canonical CSV or capture file (told apart by the capture magic).
pub type Recording = Box<dyn Iterator<Item = Result<Measurement, RecordingError>>>;

/// Opens a recording; every error names the file.
pub fn open_recording(path: &std::path::Path) -> Result<Recording, RecordingError> {
    let name = path.display().to_string();
    let open = || {
        std::fs::File::open(path).map_err(|source| RecordingError::Open {
            path: name.clone(),
            source,
        })
    };
    let mut file = open()?;
    let mut magic = [0u8; 8];
    let n = file
        .read(&mut magic)
        .map_err(|source| RecordingError::Read {
            path: name.clone(),
            source,
        })?;
    let buf = std::io::BufReader::with_capacity(1 << 16, open()?);
    if capture::is_capture(&magic[..n]) {
        let capture = |path: &String| {
            let path = path.clone();
            move |source| RecordingError::Capture { path, source }
        };
        let r = capture::CaptureReader::new(buf).map_err(capture(&name))?;
        return Ok(Box::new(r.enumerate().map(move |(k, rec)| {
            rec.map(|r| r.measurement(k)).map_err(capture(&name))
        })));
    }
    let r = CsvReader::new(buf).map_err(|source| RecordingError::Header {
        path: name.clone(),
        source,
    })?;
    Ok(Box::new(r.map(move |row| {
        row.map_err(|source| RecordingError::Csv {
            path: name.clone(),
            source,
        })
    })))
}

/// Timestamps a recording's sample time is measured on ([`sample_time_of`]).
pub const RATE_PROBE_ROWS: usize = 256;

/// The sample time of a recording, from the timestamps of its first rows (None when it
/// has too few). A bad row among them is left for the reading that follows to report,
/// with its line.
pub fn recording_sample_time(path: &std::path::Path) -> Result<Option<f64>, RecordingError> {
    let times: Vec<f64> = open_recording(path)?
        .take(RATE_PROBE_ROWS)
        .map_while(Result::ok)
        .map(|m| m.t_s)
        .collect();
    Ok(sample_time_of(&times))
}
