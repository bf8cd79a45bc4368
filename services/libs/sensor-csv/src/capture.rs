//! Capture files: the live sample stream recorded losslessly (`launcher record`).
//!
//! Layout: the 8 magic bytes `TMSCAP01`, a bincode [`CaptureHeader`] (schema version,
//! channel names and units, sample time, the configuration in force), then one bincode
//! [`CaptureRecord`] per sample until the end of the file. bincode (2.x, pinned) is used
//! only in this module.

use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use tms_plant::{Measurement, Vector2, Vector6};

pub const MAGIC: &[u8; 8] = b"TMSCAP01";
/// Version of the capture layout (and of the bus schema it records).
pub const CAPTURE_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureHeader {
    pub version: u32,
    /// Names of the 9 columns, as the canonical CSV: t, six channels, two commands.
    pub channels: Vec<String>,
    pub units: Vec<String>,
    pub t_s: f64,
    /// The pipeline it was recorded from.
    pub pipeline: String,
    pub created_unix_s: u64,
    /// The configuration (TOML) the pipeline ran with.
    pub config_toml: String,
}

impl CaptureHeader {
    pub fn new(t_s: f64, pipeline: &str, config_toml: &str, created_unix_s: u64) -> Self {
        Self {
            version: CAPTURE_VERSION,
            channels: crate::COLUMNS.iter().map(|s| s.to_string()).collect(),
            units: crate::UNITS.iter().map(|s| s.to_string()).collect(),
            t_s,
            pipeline: pipeline.to_string(),
            created_unix_s,
            config_toml: config_toml.to_string(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CaptureRecord {
    /// Sequence number on the sample grid (gaps show as jumps).
    pub seq: u64,
    pub t_s: f64,
    pub y: [f64; 6],
    pub u: [f64; 2],
    pub valid: u32,
}

impl CaptureRecord {
    pub fn measurement(&self, k: usize) -> Measurement {
        Measurement {
            k,
            t_s: self.t_s,
            y: Vector6::from(self.y),
            u: Vector2::from(self.u),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("not a capture file (no TMSCAP01 magic)")]
    NotACapture,
    #[error("capture version {0}, this build reads {CAPTURE_VERSION}")]
    Version(u32),
    #[error("capture record {record}: {detail}")]
    Corrupt { record: u64, detail: String },
    #[error("capture: {0}")]
    Io(#[from] std::io::Error),
    #[error("capture: {0}")]
    Encode(String),
}

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Decoding refuses anything claiming more than 16 MiB: a damaged length field must
/// not make the reader allocate without bound.
fn decode_config() -> bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<{ 1 << 24 }>,
> {
    bincode::config::standard().with_limit::<{ 1 << 24 }>()
}

pub struct CaptureWriter<W: Write> {
    w: W,
}

impl<W: Write> CaptureWriter<W> {
    pub fn new(mut w: W, header: &CaptureHeader) -> Result<Self, CaptureError> {
        w.write_all(MAGIC)?;
        bincode::serde::encode_into_std_write(header, &mut w, config())
            .map_err(|e| CaptureError::Encode(e.to_string()))?;
        Ok(Self { w })
    }

    pub fn write(&mut self, r: &CaptureRecord) -> Result<(), CaptureError> {
        bincode::serde::encode_into_std_write(r, &mut self.w, config())
            .map_err(|e| CaptureError::Encode(e.to_string()))?;
        Ok(())
    }

    pub fn finish(mut self) -> Result<W, CaptureError> {
        self.w.flush()?;
        Ok(self.w)
    }
}

/// Streams the records of a capture; after an error it ends.
pub struct CaptureReader<R: Read> {
    r: R,
    pub header: CaptureHeader,
    next: u64,
    failed: bool,
}

/// True if the bytes start like a capture file.
pub fn is_capture(prefix: &[u8]) -> bool {
    prefix.starts_with(MAGIC)
}

impl<R: Read> CaptureReader<R> {
    pub fn new(mut r: R) -> Result<Self, CaptureError> {
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)
            .map_err(|_| CaptureError::NotACapture)?;
        if &magic != MAGIC {
            return Err(CaptureError::NotACapture);
        }
        let header: CaptureHeader = bincode::serde::decode_from_std_read(&mut r, decode_config())
            .map_err(|e| CaptureError::Corrupt {
            record: 0,
            detail: format!("header: {e}"),
        })?;
        if header.version != CAPTURE_VERSION {
            return Err(CaptureError::Version(header.version));
        }
        Ok(Self {
            r,
            header,
            next: 0,
            failed: false,
        })
    }
}

impl<R: Read> Iterator for CaptureReader<R> {
    type Item = Result<CaptureRecord, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        match bincode::serde::decode_from_std_read::<CaptureRecord, _, _>(
            &mut self.r,
            decode_config(),
        ) {
            Ok(rec) => {
                self.next += 1;
                if !(rec.t_s.is_finite() && rec.y.iter().chain(&rec.u).all(|v| v.is_finite())) {
                    self.failed = true;
                    return Some(Err(CaptureError::Corrupt {
                        record: self.next,
                        detail: "non-finite value".into(),
                    }));
                }
                Some(Ok(rec))
            }
            Err(bincode::error::DecodeError::UnexpectedEnd { .. }) => None,
            Err(bincode::error::DecodeError::Io { inner, .. })
                if inner.kind() == std::io::ErrorKind::UnexpectedEof =>
            {
                None
            }
            Err(e) => {
                self.failed = true;
                Some(Err(CaptureError::Corrupt {
                    record: self.next + 1,
                    detail: e.to_string(),
                }))
            }
        }
    }
}
