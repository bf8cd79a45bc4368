//! Wall-clock stamps a person reads (UTC, RFC 3339 with nanoseconds), the durations and
//! instants they type (`90s`, `15m`, `2h`, `1d`; an RFC 3339 time or `1h` ago), and the
//! id of one run of a pipeline. The clock itself is the caller's: these only convert.

use serde::{Deserialize, Serialize};

/// A time or duration that could not be read; the message says what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimeError {
    #[error("`{0}` is not a time: expected RFC 3339 (2026-12-14T10:15:30Z, 2026-12-14T11:15:30.5+01:00) or a duration ago (90s, 15m, 2h, 1d)")]
    Instant(String),
    #[error("`{0}` is not a duration: expected a number with an optional unit s, m, h or d (90, 90s, 15m, 2h, 1.5d)")]
    Duration(String),
    #[error("{0} ns since 1970 is outside the years 0000..9999")]
    Range(i128),
}

/// UTC, RFC 3339, always nine fractional digits: `2026-12-14T10:15:30.123456789Z`
/// (fixed width, so the journal's lines sort and align as text).
pub fn rfc3339_ns(unix_ns: i128) -> Result<String, TimeError> {
    let t = time::OffsetDateTime::from_unix_timestamp_nanos(unix_ns)
        .map_err(|_| TimeError::Range(unix_ns))?;
    Ok(format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:09}Z",
        t.year(),
        u8::from(t.month()),
        t.day(),
        t.hour(),
        t.minute(),
        t.second(),
        t.nanosecond()
    ))
}

/// An RFC 3339 time (any offset) as nanoseconds since 1970 UTC.
pub fn parse_rfc3339(s: &str) -> Result<i128, TimeError> {
    time::OffsetDateTime::parse(s, &time::format_description::well_known::Rfc3339)
        .map(|t| t.unix_timestamp_nanos())
        .map_err(|_| TimeError::Instant(s.to_string()))
}

/// A duration [s]: a number with an optional unit `s`, `m`, `h` or `d`.
pub fn parse_duration_s(s: &str) -> Result<f64, TimeError> {
    let bad = || TimeError::Duration(s.to_string());
    let t = s.trim();
    let (num, unit) = match t.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => (&t[..i], c),
        _ => (t, 's'),
    };
    let scale = match unit {
        's' => 1.0,
        'm' => 60.0,
        'h' => 3600.0,
        'd' => 86_400.0,
        _ => return Err(bad()),
    };
    let v: f64 = num.parse().map_err(|_| bad())?;
    (v.is_finite() && v >= 0.0)
        .then_some(v * scale)
        .ok_or_else(bad)
}

/// `--since`/`--until`: an RFC 3339 time, or a duration before `now_ns` (`1h`: an hour
/// ago).
pub fn parse_instant(s: &str, now_ns: i128) -> Result<i128, TimeError> {
    if let Ok(ns) = parse_rfc3339(s) {
        return Ok(ns);
    }
    match parse_duration_s(s) {
        Ok(d) if s.trim().ends_with(|c: char| c.is_ascii_alphabetic()) => {
            Ok(now_ns - (d * 1e9) as i128)
        }
        _ => Err(TimeError::Instant(s.to_string())),
    }
}

/// The id of one run of a pipeline (one `launcher start`, or one aggregator start under
/// systemd): a UUID version 7, so ids sort by their start time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct RunId(pub [u8; 16]);

impl RunId {
    /// From the start time [ms since 1970] and 10 random bytes.
    pub fn v7(unix_ms: u64, random: [u8; 10]) -> Self {
        let mut b = [0u8; 16];
        b[..6].copy_from_slice(&unix_ms.to_be_bytes()[2..]);
        b[6..].copy_from_slice(&random);
        b[6] = 0x70 | (b[6] & 0x0f);
        b[8] = 0x80 | (b[8] & 0x3f);
        Self(b)
    }

    pub fn is_nil(&self) -> bool {
        self.0 == [0; 16]
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, b) in self.0.iter().enumerate() {
            if matches!(i, 4 | 6 | 8 | 10) {
                f.write_str("-")?;
            }
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

/// A run id that is not a UUID (`8-4-4-4-12` hexadecimal digits).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("run id `{0}` is not a UUID (xxxxxxxx-xxxx-xxxx-xxxx-xxxxxxxxxxxx, hexadecimal)")]
pub struct BadRunId(pub String);

impl std::str::FromStr for RunId {
    type Err = BadRunId;
    fn from_str(s: &str) -> Result<Self, BadRunId> {
        let bad = || BadRunId(s.to_string());
        let groups: Vec<&str> = s.split('-').collect();
        if groups.iter().map(|g| g.len()).collect::<Vec<_>>() != [8, 4, 4, 4, 12] {
            return Err(bad());
        }
        let hex: String = groups.concat();
        let mut b = [0u8; 16];
        for (i, byte) in b.iter_mut().enumerate() {
            *byte = u8::from_str_radix(hex.get(2 * i..2 * i + 2).ok_or_else(bad)?, 16)
                .map_err(|_| bad())?;
        }
        Ok(Self(b))
    }
}

impl Serialize for RunId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for RunId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_have_nine_digits_and_parse_back() {
        let ns = 1_797_243_330_123_456_789i128;
        let s = rfc3339_ns(ns).unwrap();
        assert_eq!(s, "2026-12-14T10:15:30.123456789Z");
        assert_eq!(parse_rfc3339(&s).unwrap(), ns);
        assert_eq!(rfc3339_ns(0).unwrap(), "1970-01-01T00:00:00.000000000Z");
        assert_eq!(
            parse_rfc3339("2026-12-14T11:15:30.123456789+01:00").unwrap(),
            ns
        );
        assert!(parse_rfc3339("2026-12-14 10:15").is_err());
        assert!(rfc3339_ns(i128::MAX).is_err());
    }

    #[test]
    fn durations_and_instants_ago() {
        assert_eq!(parse_duration_s("90").unwrap(), 90.0);
        assert_eq!(parse_duration_s("15m").unwrap(), 900.0);
        assert_eq!(parse_duration_s("1.5h").unwrap(), 5400.0);
        assert_eq!(parse_duration_s("2d").unwrap(), 172_800.0);
        for bad in ["", "h", "5w", "-3s", "inf", "1e400"] {
            assert!(parse_duration_s(bad).is_err(), "{bad}");
        }
        let now = 10_000_000_000_000i128;
        assert_eq!(parse_instant("1h", now).unwrap(), now - 3_600_000_000_000);
        assert_eq!(
            parse_instant("1970-01-01T00:00:01Z", now).unwrap(),
            1_000_000_000
        );
        let e = parse_instant("90", now).unwrap_err().to_string();
        assert!(e.contains("RFC 3339"), "a bare number is neither: {e}");
    }

    #[test]
    fn run_ids_are_uuid_v7_that_sort_by_time() {
        let a = RunId::v7(1_797_329_730_123, [0xff; 10]);
        let b = RunId::v7(1_797_329_730_124, [0; 10]);
        assert!(a < b);
        let s = a.to_string();
        assert_eq!(s.len(), 36);
        assert_eq!(&s[14..15], "7", "version 7: {s}");
        assert!(matches!(&s[19..20], "8" | "9" | "a" | "b"), "variant: {s}");
        assert_eq!(s.parse::<RunId>().unwrap(), a);
        assert!("not-a-uuid".parse::<RunId>().is_err());
        assert!("0000000g-0000-0000-0000-000000000000"
            .parse::<RunId>()
            .is_err());
        assert!(RunId::default().is_nil());
    }
}
