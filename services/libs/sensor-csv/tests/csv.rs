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
