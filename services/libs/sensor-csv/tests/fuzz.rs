//! Property tests of everything here that parses outside input: feed lines (with and
//! without a column mapping), feed headers, canonical CSV, capture files. No input may
//! panic; accepted values are finite and in range.
//!
//! Default run: a few thousand cases per target. The long run (over a million inputs
//! across this file and `services/libs/config/tests/fuzz.rs`):
//!     TMS_FUZZ_CASES=200000 cargo test --release -p sensor-csv -p tms-config --test fuzz

use proptest::prelude::*;
use sensor_csv::capture::{CaptureHeader, CaptureReader, CaptureRecord, CaptureWriter};
use sensor_csv::{CsvReader, FeedFormat, LineParser, COLUMNS};

fn cases() -> u32 {
    std::env::var("TMS_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3000)
}

/// Cells that look like what a logger sends, and what goes wrong with it.
fn cell() -> impl Strategy<Value = String> {
    prop_oneof![
        (-1e4f64..1e4).prop_map(|x| x.to_string()),
        Just("NaN".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just(String::new()),
        "[0-9eE+.-]{0,12}",
        "\\PC{0,8}",
    ]
}

fn line(sep: char) -> impl Strategy<Value = String> {
    prop::collection::vec(cell(), 0..14).prop_map(move |v| v.join(&sep.to_string()))
}

fn canonical_parser() -> LineParser {
    LineParser::new(&FeedFormat::default(), &COLUMNS).unwrap()
}

fn mapped_parser() -> (LineParser, FeedFormat) {
    let mut f: FeedFormat = toml::from_str(
        r#"separator = ";"
[columns]
t = { column = "ms", unit = "ms" }
T_fc = { column = "a", unit = "deg-c" }
w_pump = { column = "b", unit = "rpm" }
u_pump = { column = "c", unit = "percent" }
"#,
    )
    .unwrap();
    f.ranges = FeedFormat::default().ranges;
    let header = [
        "ms", "a", "T_h_out", "T_c_out", "b", "I_pump", "w_fan", "c", "u_fan",
    ];
    (LineParser::new(&f, &header).unwrap(), f)
}

fn check(m: &tms_plant::Measurement) -> Result<(), TestCaseError> {
    prop_assert!(m.t_s.is_finite());
    prop_assert!(m.y.iter().chain(m.u.iter()).all(|v| v.is_finite()));
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn canonical_lines(l in line(',')) {
        if let Ok(m) = canonical_parser().parse(&l) {
            check(&m)?;
        }
    }

    #[test]
    fn mapped_lines(l in line(';')) {
        let (p, _) = mapped_parser();
        if let Ok(m) = p.parse(&l) {
            check(&m)?;
            prop_assert!((200.0..=500.0).contains(&m.y[0]));
        }
    }

    #[test]
    fn arbitrary_bytes_as_a_line(b in prop::collection::vec(any::<u8>(), 0..200)) {
        let text = String::from_utf8_lossy(&b);
        if let Ok(m) = canonical_parser().parse(&text) {
            check(&m)?;
        }
    }

    #[test]
    fn headers(h in prop::collection::vec("[A-Za-z_]{0,8}", 0..12)) {
        let h: Vec<&str> = h.iter().map(String::as_str).collect();
        let _ = LineParser::new(&FeedFormat::default(), &h);
    }

    #[test]
    fn csv_files(lines in prop::collection::vec(line(','), 0..8)) {
        let mut text = COLUMNS.join(",");
        text.push('\n');
        for l in &lines {
            text.push_str(l);
            text.push('\n');
        }
        if let Ok(r) = CsvReader::new(text.as_bytes()) {
            for m in r.flatten() {
                check(&m)?;
            }
        }
    }

    #[test]
    fn capture_files(cut in 0usize..4000, flips in prop::collection::vec((0usize..4000, any::<u8>()), 0..4)) {
        let mut w = CaptureWriter::new(Vec::new(), &CaptureHeader::new(2e-3, "p", "x = 1\n", 0)).unwrap();
        for i in 0..40u64 {
            w.write(&CaptureRecord { seq: i, t_s: i as f64, y: [1.0; 6], u: [0.5; 2], valid: 0xff }).unwrap();
        }
        let mut bytes = w.finish().unwrap();
        for (at, b) in flips {
            if at < bytes.len() {
                bytes[at] ^= b;
            }
        }
        bytes.truncate(cut.min(bytes.len()));
        if let Ok(r) = CaptureReader::new(&bytes[..]) {
            for rec in r.take(200).flatten() {
                prop_assert!(rec.t_s.is_finite());
            }
        }
    }
}
