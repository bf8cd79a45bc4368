use proptest::prelude::*;
use sensor_csv::{write_csv, CsvError, CsvReader};
use tms_plant::{Measurement, Vector2, Vector6};

fn sample(k: usize, base: f64) -> Measurement {
    Measurement {
        k,
        t_s: k as f64 * 2e-3,
        y: Vector6::new(base, base + 1.0 / 3.0, 320.1, 599.98, 32.6, 300.0),
        u: Vector2::new(0.8, 0.75),
    }
}

fn read_all(text: &str) -> Result<Vec<Measurement>, CsvError> {
    CsvReader::new(text.as_bytes())?.collect()
}

#[test]
fn round_trip_is_bit_exact() {
    let rows: Vec<_> = (0..50)
        .map(|k| sample(k, 353.0 + k as f64 * 1e-7))
        .collect();
    let mut buf = Vec::new();
    write_csv(&mut buf, rows.clone()).unwrap();
    let text = String::from_utf8(buf).unwrap();
    assert!(text.starts_with("t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan\n"));
    assert_eq!(read_all(&text).unwrap(), rows);
}

#[test]
fn columns_in_another_order_with_extras() {
    let text = "u_fan,extra,t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump\n0.75,x,0,353,343,320,600,32,300,0.8\n";
    let rows = read_all(text).unwrap();
    assert_eq!(rows[0].u, Vector2::new(0.8, 0.75));
    assert_eq!(rows[0].y[0], 353.0);
}

#[test]
fn missing_column_is_named() {
    let text = "t,T_fc,T_h_out,T_c_out,w_pump,w_fan,u_pump,u_fan\n0,1,2,3,4,5,6,7\n";
    let err = read_all(text).unwrap_err().to_string();
    assert!(
        err.contains("missing column `I_pump`") && err.contains("line 1"),
        "{err}"
    );
}

#[test]
fn non_numeric_cell_names_line_and_column() {
    let text = "t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan\n0,1,2,3,4,5,6,7,8\n0.002,1,2,abc,4,5,6,7,8\n";
    let mut rdr = CsvReader::new(text.as_bytes()).unwrap();
    assert!(
        rdr.next().unwrap().is_ok(),
        "the good row before the bad one is kept"
    );
    let err = rdr.next().unwrap().unwrap_err().to_string();
    assert_eq!(err, "line 3, column `T_c_out`: `abc` is not a number");
    assert!(rdr.next().is_none());
}

#[test]
fn non_finite_value_is_rejected() {
    for bad in ["NaN", "inf", "-inf"] {
        let text = format!(
            "t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan\n0,1,2,3,4,{bad},6,7,8\n"
        );
        let err = read_all(&text).unwrap_err().to_string();
        assert!(
            err.contains("line 2, column `I_pump`") && err.contains("not finite"),
            "{err}"
        );
    }
}

#[test]
fn short_row_and_empty_file() {
    let text = "t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan\n0,1,2,3\n";
    let err = read_all(text).unwrap_err().to_string();
    assert!(err.contains("line 2: 4 fields, the header has 9"), "{err}");
    assert!(matches!(read_all(""), Err(CsvError::Empty)));
}

proptest! {
    /// Whatever bytes arrive, the reader returns rows or an error; it never panics.
    #[test]
    fn arbitrary_input_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let head = b"t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan\n";
        let mut input = head.to_vec();
        input.extend(bytes);
        if let Ok(r) = CsvReader::new(&input[..]) {
            for m in r.flatten() {
                prop_assert!(m.y.iter().all(|v| v.is_finite()));
            }
        }
    }
}

mod capture {
    use proptest::prelude::*;
    use sensor_csv::capture::{
        CaptureError, CaptureHeader, CaptureReader, CaptureRecord, CaptureWriter,
    };

    fn capture(n: usize) -> Vec<u8> {
        let mut w =
            CaptureWriter::new(Vec::new(), &CaptureHeader::new(2e-3, "p", "[plant]\n", 0)).unwrap();
        for i in 0..n {
            w.write(&CaptureRecord {
                seq: i as u64,
                t_s: i as f64 * 2e-3,
                y: [350.0 + i as f64; 6],
                u: [0.8, 0.75],
                valid: 0xff,
            })
            .unwrap();
        }
        w.finish().unwrap()
    }

    #[test]
    fn round_trip_and_header() {
        let bytes = capture(100);
        let r = CaptureReader::new(&bytes[..]).unwrap();
        assert_eq!(r.header.channels[1], "T_fc");
        assert_eq!(r.header.config_toml, "[plant]\n");
        let recs: Vec<_> = r.collect::<Result<_, _>>().unwrap();
        assert_eq!(recs.len(), 100);
        assert_eq!(recs[99].y[0], 449.0);
    }

    #[test]
    fn not_a_capture_is_named() {
        assert!(matches!(
            CaptureReader::new(&b"t,T_fc\n1,2\n"[..]),
            Err(CaptureError::NotACapture)
        ));
    }

    proptest! {
        /// Any damage to a capture gives records and then an end or an error; no panic.
        #[test]
        fn damaged_captures_never_panic(cut in 0usize..3000, flip in 0usize..3000, byte in any::<u8>()) {
            let mut bytes = capture(60);
            if flip < bytes.len() {
                bytes[flip] ^= byte;
            }
            bytes.truncate(cut.min(bytes.len()));
            if let Ok(r) = CaptureReader::new(&bytes[..]) {
                for rec in r.take(1000).flatten() {
                    prop_assert!(rec.t_s.is_finite());
                }
            }
        }
    }
}

/// The recording and timing errors keep the messages the commands print.
#[test]
fn recording_and_time_errors_name_the_file_and_the_times() {
    let missing = std::path::Path::new("/nonexistent/recording.csv");
    let e = sensor_csv::open_recording(missing).err().unwrap();
    assert!(
        e.to_string()
            .starts_with("cannot open /nonexistent/recording.csv: "),
        "{e}"
    );
    let dir = std::env::temp_dir().join(format!("sensor-csv-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "t,T_fc\n0,300\n").unwrap();
    let e = sensor_csv::open_recording(&bad).err().unwrap();
    let text = e.to_string();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(
        text.starts_with(&format!(
            "{}: bad header: line 1: missing column",
            bad.display()
        )),
        "{text}"
    );
    let mut seq = sensor_csv::Sequencer::new(0.002);
    assert_eq!(seq.place_strict(0.0), Ok((0, 0)));
    assert_eq!(seq.place_strict(0.006), Ok((3, 2)));
    assert_eq!(
        seq.place_strict(0.0065).unwrap_err().to_string(),
        "time 0.0065 s falls on the same 0.002 s sample as the previous row (0.006 s)"
    );
    assert_eq!(
        seq.place_strict(0.001).unwrap_err().to_string(),
        "time 0.001 s is before the previous row's 0.006 s"
    );
}

/// A feed at another rate than the design's is refused once its first intervals are in
/// (on the design's grid every sample would be a gap, and nothing could be decided);
/// timestamp jitter and dropped samples at the design's rate are not.
#[test]
fn a_feed_at_another_rate_is_refused_and_jitter_or_drops_are_not() {
    let first_error = |hz: f64, t_s: f64| {
        let mut seq = sensor_csv::Sequencer::new(t_s);
        (0..40)
            .find_map(|k| {
                seq.place_strict(k as f64 / hz)
                    .err()
                    .map(|e| (k, e.to_string()))
            })
            .unwrap_or_else(|| panic!("{hz} Hz accepted with t_s {t_s}"))
    };
    // Slower than the design (every sample a gap): the rate is named, with the fix.
    for (hz, t_s) in [
        (200.0, 0.002),
        (100.0, 0.002),
        (50.0, 0.002),
        (500.0, 0.001),
    ] {
        let (k, text) = first_error(hz, t_s);
        assert!(k <= sensor_csv::RATE_INTERVALS, "{hz} Hz: decided at {k}");
        let want = format!("set [plant] t_s = {}", 1.0 / hz);
        assert!(text.contains(&want), "{hz} Hz: {text}");
        assert!(text.contains(&format!("t_s = {t_s} s")), "{text}");
    }
    // Faster than the design: refused at once (two rows on one sample), or by its rate.
    for (hz, t_s) in [(1000.0, 0.002), (2000.0, 0.002), (500.0, 0.005)] {
        let (k, _) = first_error(hz, t_s);
        assert!(k <= sensor_csv::RATE_INTERVALS, "{hz} Hz: decided at {k}");
    }
    // 500 Hz with +-10 % timestamp jitter and a dropped sample every 25: the design's.
    let mut seq = sensor_csv::Sequencer::new(0.002);
    let mut t = 0.0;
    for k in 0..200 {
        let jitter = [0.0, 0.1, -0.1, 0.05, -0.05, 0.08, -0.03][k % 7] * 0.002;
        let step = if k % 25 == 3 { 0.004 } else { 0.002 };
        seq.place_strict(t + jitter).expect("the design's rate");
        t += step;
    }
    assert!(seq.rate_error().is_none());
}

/// The grid is tracked: stamps off their slot by up to 0.4 of a sample (1 kHz with
/// 0.4 ms of jitter) and a clock 200 ppm fast over 10 minutes still number every sample
/// right, with each dropped sample counted once.
#[test]
fn jittered_stamps_and_a_drifting_clock_keep_their_slots() {
    let t_s = 0.001;
    let mut seq = sensor_csv::Sequencer::new(t_s);
    let drift = 1.0 + 200e-6;
    for k in 0..600_000u64 {
        if k % 997 == 500 {
            continue; // a lost sample
        }
        let jitter = [0.0, 0.4, -0.4, 0.3, -0.35, 0.2, -0.1][(k % 7) as usize] * t_s;
        let t = k as f64 * t_s * drift + jitter;
        let placed = seq.place(t);
        let missing = u64::from(k % 997 == 501);
        assert_eq!(
            placed,
            sensor_csv::Placement::Next { seq: k, missing },
            "sample {k}"
        );
    }
    assert!(seq.rate_error().is_none());
}

/// A feed's sample time from its stamps: the mean of the regular intervals, snapped to
/// a whole rate in Hz; gaps and jitter do not move it.
#[test]
fn the_sample_time_of_a_feed_is_read_from_its_stamps() {
    let stamps = |hz: f64, jitter: f64| -> Vec<f64> {
        (0..256)
            .filter(|k| k % 50 != 7)
            .map(|k| k as f64 / hz + [0.0, jitter, -jitter][k % 3])
            .collect()
    };
    for hz in [50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0] {
        let t = sensor_csv::sample_time_of(&stamps(hz, 0.1 / hz)).unwrap();
        assert_eq!(t, 1.0 / hz, "{hz} Hz");
    }
    // Not a whole rate: kept to 0.1 us.
    let t = sensor_csv::sample_time_of(&stamps(250.6, 0.0)).unwrap();
    assert!((t - 1.0 / 250.6).abs() < 1e-7, "{t}");
    assert_eq!(sensor_csv::sample_time_of(&[0.0, 0.002, 0.004]), None);
}
