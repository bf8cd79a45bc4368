//! Property tests of the configuration and calibration files: random text and random
//! edits of valid files parse to a value or to an error, never to a panic, and a
//! configuration that parses either designs its bank or says why not.
//!
//! Long run: TMS_FUZZ_CASES=200000 cargo test --release -p sensor-csv -p tms-config --test fuzz

use proptest::prelude::*;
use tms_config::Config;
use tms_detection::{Calibration, DetectionConfig};

fn cases() -> u32 {
    std::env::var("TMS_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3000)
}

/// Edits of a valid file: a line replaced, a value changed, text inserted.
fn edited(base: String) -> impl Strategy<Value = String> {
    let n = base.lines().count().max(1);
    (
        0..n,
        prop_oneof![
            Just(String::new()),
            "[a-z_]{1,12} = [0-9.eE+-]{1,10}",
            "[a-z_]{1,12} = \"[a-z-]{0,12}\"",
            "\\[[a-z_.]{1,16}\\]",
            "[0-9.eE+-]{1,10}",
            "\\PC{0,20}",
        ],
    )
        .prop_map(move |(i, repl)| {
            let mut lines: Vec<String> = base.lines().map(str::to_string).collect();
            if let Some(l) = lines.get_mut(i) {
                if let Some((k, _)) = l.split_once(" = ") {
                    if repl
                        .chars()
                        .next()
                        .is_some_and(|c| c.is_ascii_digit() || c == '-')
                    {
                        *l = format!("{k} = {repl}");
                        return lines.join("\n");
                    }
                }
                *l = repl;
            }
            lines.join("\n")
        })
}

fn calibration_text() -> String {
    let cfg = DetectionConfig::default();
    let m: [Vec<f64>; 4] = std::array::from_fn(|j| {
        (0..2000)
            .map(|i| 0.01 * (j + 1) as f64 + (i % 17) as f64 * 1e-4)
            .collect()
    });
    Calibration::from_conditioned(m, &cfg, 500, "fuzz")
        .unwrap()
        .to_toml()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_text_as_config(t in "\\PC{0,200}") {
        let _ = Config::from_toml(&t);
    }

    #[test]
    fn edited_configs_parse_or_fail_cleanly(t in edited(Config::default().to_toml())) {
        if let Ok(c) = Config::from_toml(&t) {
            // Designing the bank from whatever values parsed: a bank or an error.
            let _ = c.setup();
        }
    }

    #[test]
    fn edited_calibrations_parse_or_fail_cleanly(t in edited(calibration_text())) {
        if let Ok(c) = Calibration::from_toml(&t) {
            prop_assert!(c.thresholds().iter().all(|t| t.is_finite() && *t > 0.0));
        }
    }
}
