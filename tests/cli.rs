//! End-to-end tests of the `launcher` binary: each runs the real executable as a child
//! process and checks its exit code and output.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tms_config::Config;
use tms_evaluation::run_scenario;
use tms_plant::Fault;

fn launcher(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("launcher runs")
}

fn ok(args: &[&str]) -> String {
    let out = launcher(args);
    assert!(
        out.status.success(),
        "launcher {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 stdout")
}

/// Runs a command expected to fail; returns its stderr.
fn fails(args: &[&str]) -> String {
    let out = launcher(args);
    assert!(
        !out.status.success(),
        "launcher {args:?} should have failed"
    );
    assert_eq!(
        out.status.code(),
        Some(1),
        "an error, not a crash or a signal"
    );
    let err = String::from_utf8(out.stderr).expect("utf-8 stderr");
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 temp path")
}

fn simulate(dir: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let file = dir.join(name);
    let mut args = vec!["simulate", "--out", p(&file)];
    args.extend_from_slice(extra);
    ok(&args);
    file
}

fn json_lines(s: &str) -> Vec<Value> {
    s.lines()
        .map(|l| serde_json::from_str(l).expect("each line is JSON"))
        .collect()
}

#[test]
fn design_json_has_the_documented_keys_and_values() {
    // The paper's setting (the Euler design) has the reference vectors of MODEL.md.
    let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/paper.toml");
    let v: Value = serde_json::from_str(&ok(&["design", "--json", "--config", paper])).unwrap();
    for key in ["x0", "u0", "d0", "A", "B", "E_d", "E_f", "observers"] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    assert_eq!(v["A"].as_array().unwrap().len(), 6);
    assert_eq!(v["E_f"][0].as_array().unwrap().len(), 4);
    let x0: Vec<f64> = serde_json::from_value(v["x0"].clone()).unwrap();
    assert!((x0[0] - 353.1096793468081).abs() < 1e-6);
    let obs = v["observers"].as_array().unwrap();
    assert_eq!(obs.len(), 4);
    for (j, o) in obs.iter().enumerate() {
        assert_eq!(o["fault"], j + 1);
        assert_eq!(o["decoupling_ok"], true);
        assert_eq!(o["W"].as_array().unwrap().len(), 6);
        assert_eq!(o["cross_sensitivity"].as_array().unwrap().len(), 4);
        assert_eq!(o["F_eigenvalues"].as_array().unwrap().len(), 6);
        assert!(o["target_sensitivity"].as_f64().unwrap() > 0.0);
        assert!(o["name"].is_string());
    }
    assert!((obs[3]["W"][1].as_f64().unwrap() + 0.9992505421569231).abs() < 1e-9);
    let text = ok(&["design"]);
    assert!(text.contains("Observer 4 (coolant-leak"), "{text}");
}

#[test]
fn simulate_writes_the_canonical_csv() {
    let dir = tempfile::tempdir().unwrap();
    let f = simulate(
        dir.path(),
        "h.csv",
        &["--fault", "0", "--seed", "3", "--duration", "0.2"],
    );
    let text = std::fs::read_to_string(f).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan")
    );
    assert_eq!(lines.count(), 100);
}

/// The same data gives the same alarm offline in memory (the evaluation) and through
/// the CSV and `diagnose`: the leak raised at the very sample the evaluation found.
#[test]
fn diagnose_isolates_the_leak_at_the_sample_the_evaluation_finds() {
    let dir = tempfile::tempdir().unwrap();
    let f = simulate(dir.path(), "leak.csv", &["--fault", "4", "--seed", "7"]);
    let events = json_lines(&ok(&["diagnose", p(&f), "--json"]));
    assert!(!events.is_empty(), "no alarm for a 0.5 leak");
    let first = &events[0];
    assert_eq!(first["event"], "raise");
    assert_eq!(first["fault"], 4);
    assert_eq!(first["observers"], serde_json::json!([4]));
    for key in ["k", "t", "m", "threshold"] {
        assert!(first.get(key).is_some(), "missing {key}");
    }
    assert!(events
        .iter()
        .all(|e| e["fault"] == 4 || e["event"] == "clear"));
    let setup = Config::default().setup().unwrap();
    let run = run_scenario(&setup, Some((Fault::CoolantLeak, 0.5)), 7, false);
    assert_eq!(
        first["k"].as_u64(),
        run.observers[3].k_detect.map(|k| k as u64)
    );
    let t = first["t"].as_f64().unwrap();
    assert!((t - first["k"].as_f64().unwrap() * 2e-3).abs() < 1e-9);
}

#[test]
fn diagnose_of_each_fault_names_only_that_fault() {
    let dir = tempfile::tempdir().unwrap();
    for j in 1..=3 {
        let js = j.to_string();
        let f = simulate(
            dir.path(),
            &format!("f{j}.csv"),
            &["--fault", &js, "--seed", "2"],
        );
        let events = json_lines(&ok(&["diagnose", p(&f), "--json"]));
        assert_eq!(events[0]["fault"], j, "{events:?}");
        assert!(events
            .iter()
            .all(|e| e["observers"].as_array().unwrap().iter().all(|o| o == j)));
    }
}

#[test]
fn diagnose_of_a_healthy_feed_raises_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let f = simulate(dir.path(), "healthy.csv", &["--fault", "0", "--seed", "5"]);
    let out = launcher(&["diagnose", p(&f)]);
    assert!(out.status.success());
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("final state: healthy"));
}

#[test]
fn unknown_config_key_names_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[detection]\nkappa = 12.0\nkapa = 1.0\n").unwrap();
    let err = fails(&["design", "--config", p(&cfg)]);
    assert!(
        err.contains("bad.toml") && err.contains("kapa") && err.contains("line 3"),
        "{err}"
    );
}

#[test]
fn a_missing_config_or_calibration_file_is_named_and_its_error_said_once() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rig.toml");
    std::fs::write(&cfg, "[pipeline]\ncalibration = \"cal.toml\"\n").unwrap();
    let feed = simulate(dir.path(), "f.csv", &["--duration", "5"]);
    let err = fails(&["diagnose", "--config", p(&cfg), p(&feed)]);
    assert!(
        err.contains("cannot read calibration file") && err.contains("cal.toml"),
        "{err}"
    );
    assert_eq!(err.matches("(os error 2)").count(), 1, "{err}");
    let missing = dir.path().join("none.toml");
    let err = fails(&["design", "--config", p(&missing)]);
    assert!(
        err.contains("cannot read config file") && err.contains("none.toml"),
        "{err}"
    );
    assert_eq!(err.matches("(os error 2)").count(), 1, "{err}");
}

#[test]
fn a_config_the_design_rejects_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("nodrag.toml");
    std::fs::write(&cfg, "[plant]\nk_l = 0.0\n").unwrap();
    let err = fails(&["evaluate", "--runs", "1", "--config", p(&cfg)]);
    assert!(
        err.contains("not detectable") && err.contains("nodrag.toml"),
        "{err}"
    );
}

fn csv_with(dir: &Path, name: &str, f: impl Fn(&str) -> String) -> PathBuf {
    let src = simulate(
        dir,
        &format!("src-{name}"),
        &["--fault", "4", "--seed", "7"],
    );
    let text = std::fs::read_to_string(src).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, f(&text)).unwrap();
    path
}

#[test]
fn csv_with_a_missing_column_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let f = csv_with(dir.path(), "nocol.csv", |t| {
        t.lines()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string() + "\n")
            .collect()
    });
    let err = fails(&["diagnose", p(&f)]);
    assert!(
        err.contains("nocol.csv") && err.contains("missing column `u_fan`"),
        "{err}"
    );
}

/// A bad cell late in the file: the alarm raised before it is printed, then the error
/// names the file, the line and the column.
fn replace_cell(t: &str, line_no: usize, col: usize, with: &str) -> String {
    t.lines()
        .enumerate()
        .map(|(i, l)| {
            if i + 1 == line_no {
                let mut cells: Vec<&str> = l.split(',').collect();
                cells[col] = with;
                cells.join(",") + "\n"
            } else {
                l.to_string() + "\n"
            }
        })
        .collect()
}

#[test]
fn csv_with_a_non_numeric_cell_keeps_earlier_alarms_and_names_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let f = csv_with(dir.path(), "text.csv", |t| replace_cell(t, 9001, 3, "hot"));
    let out = launcher(&["diagnose", p(&f), "--json"]);
    assert_eq!(out.status.code(), Some(1));
    let events = json_lines(&String::from_utf8(out.stdout).unwrap());
    assert_eq!(events[0]["fault"], 4, "alarm before the bad line is kept");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("text.csv")
            && err.contains("line 9001, column `T_c_out`: `hot` is not a number"),
        "{err}"
    );
}

#[test]
fn csv_with_a_non_finite_value_is_rejected_with_its_position() {
    let dir = tempfile::tempdir().unwrap();
    for (i, bad) in ["NaN", "inf"].iter().enumerate() {
        let name = format!("nan{i}.csv");
        let f = csv_with(dir.path(), &name, |t| replace_cell(t, 50, 5, bad));
        let err = fails(&["diagnose", p(&f)]);
        assert!(
            err.contains(&name)
                && err.contains("line 50, column `I_pump`")
                && err.contains("not finite"),
            "{err}"
        );
    }
}

#[test]
fn a_feed_shorter_than_the_baseline_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let f = simulate(dir.path(), "short.csv", &["--duration", "0.2"]);
    let err = fails(&["diagnose", p(&f)]);
    assert!(err.contains("only 100 samples"), "{err}");
}

#[test]
fn evaluate_json_has_the_documented_shape_and_pattern() {
    let v: Value =
        serde_json::from_str(&ok(&["evaluate", "--runs", "5", "--seed", "1", "--json"])).unwrap();
    assert_eq!(v["runs"], 5);
    assert_eq!(v["seed"], 1);
    assert_eq!(v["observer_form"], "output-injection");
    let cases = v["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 5);
    for c in cases {
        let fault = c["fault"].as_u64().unwrap() as usize;
        assert!(c["magnitude"].is_number());
        let per = c["per_observer"].as_array().unwrap();
        assert_eq!(per.len(), 4);
        for o in per {
            let j = o["observer"].as_u64().unwrap() as usize;
            let want = if j == fault { 100.0 } else { 0.0 };
            assert_eq!(
                o["detected_pct"].as_f64().unwrap(),
                want,
                "F{fault} observer {j}"
            );
            for key in ["delay_mean_s", "delay_std_s", "max_over_threshold"] {
                assert!(o.get(key).is_some(), "missing {key}");
            }
        }
    }
}

#[test]
fn evaluate_sweep_and_both_forms_run() {
    let sweep = ok(&[
        "evaluate",
        "--fault",
        "4",
        "--magnitudes",
        "0.2,0.5",
        "--runs",
        "2",
    ]);
    assert!(
        sweep.contains("| 0.2 |") && sweep.contains("| 0.5 |"),
        "{sweep}"
    );
    let both: Value = serde_json::from_str(&ok(&[
        "evaluate",
        "--runs",
        "2",
        "--observer",
        "both",
        "--json",
    ]))
    .unwrap();
    let forms: Vec<&str> = both
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["observer_form"].as_str().unwrap())
        .collect();
    assert_eq!(forms, ["output-injection", "linear"]);
    let plain = ok(&["evaluate", "--runs", "2", "--plain"]);
    assert!(plain.contains("plain"));
}

#[test]
fn evaluate_result_does_not_depend_on_the_thread_count() {
    let a = ok(&["evaluate", "--runs", "3", "--json", "--threads", "1"]);
    let b = ok(&["evaluate", "--runs", "3", "--json", "--threads", "2"]);
    assert_eq!(a, b);
}

#[test]
fn bad_arguments_are_usage_errors() {
    let out = launcher(&["simulate", "--fault", "7", "--out", "/dev/null"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("is not a fault"));
    let out = launcher(&[
        "simulate",
        "--fault",
        "1",
        "--magnitude",
        "1.5",
        "--out",
        "/dev/null",
    ]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_datasheet_lag_that_is_not_one_is_a_usage_error_naming_it() {
    for (value, says) in [
        ("T_hot=0.5", "unknown channel `T_hot`"),
        ("T_h_out=0.5+-x", "the standard deviation `x`"),
    ] {
        let out = launcher(&[
            "commission",
            "--from",
            "/dev/null",
            "--out",
            "/dev/null",
            "--sensor-lag-s",
            value,
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("--sensor-lag-s") && err.contains(says),
            "{err}"
        );
    }
}

#[test]
fn deploy_default_config_is_the_embedded_default_and_names_every_key() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/default.toml");
    let text = std::fs::read_to_string(path).unwrap();
    assert_eq!(Config::from_toml(&text).unwrap(), Config::default());
    // Every key the code knows is documented (commented-out optional keys count).
    for line in ok(&["config"]).lines() {
        if let Some((key, _)) = line.split_once(" = ") {
            assert!(
                text.lines()
                    .any(|l| l.trim_start_matches("# ").starts_with(&format!("{key} "))),
                "deploy/default.toml does not document `{key}`"
            );
        }
    }
    ok(&["design", "--config", path]);
}

#[test]
fn deploy_replay_csv_and_ingest_configs_parse() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/replay-csv.toml");
    let c = Config::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(c.pipeline.source, tms_config::SourceKind::Csv);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/ingest-udp.toml");
    let c = Config::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(c.pipeline.source, tms_config::SourceKind::Ingest);
    let header: Vec<String> = c.ingest.format.header.clone().unwrap();
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    sensor_csv::LineParser::new(&c.ingest.format, &header).unwrap();
    // The units that run it (as /etc/tms-fdd/config.toml) let their user ask for its
    // real-time priority.
    for unit in [
        "tms-fdd-ingest.service",
        "tms-fdd-uio-worker@.service",
        "tms-fdd-aggregator.service",
    ] {
        let path = format!("{}/../deploy/systemd/{unit}", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap();
        let limit: u8 = text
            .lines()
            .find_map(|l| l.strip_prefix("LimitRTPRIO="))
            .unwrap_or_else(|| panic!("{unit}: no LimitRTPRIO"))
            .parse()
            .unwrap();
        assert!(
            c.pipeline.rt_priority <= limit,
            "{unit}: LimitRTPRIO={limit}"
        );
        assert!(
            !text.contains("CPUSchedulingPolicy"),
            "{unit}: FIFO from the start"
        );
    }
    for f in ["fleet-rig.toml", "fleet-two-hosts.toml", "fleet-tls.toml"] {
        let path = format!("{}/../deploy/{f}", env!("CARGO_MANIFEST_DIR"));
        let c = Config::from_toml(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert!(c.bridge.enabled, "{f}");
        c.setup().unwrap_or_else(|e| panic!("{f}: {e}"));
    }
    // The secured fleet's router and desk: paths resolve under deploy/, the router admits
    // the rig of fleet-tls.toml.
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy");
    let read = |f: &str| Config::read(Some(&PathBuf::from(format!("{dir}/{f}")))).unwrap();
    let router = read("fleet-tls-router.toml");
    router.router.check_admits(&router.fleet).unwrap();
    let rig = read("fleet-tls.toml");
    assert!(router.router.rigs.contains(&rig.pipeline.name));
    assert!(router.fleet.tls.unwrap().cert.ends_with("certs/router.pem"));
    assert!(read("fleet-tls-desk.toml").fleet.tls.is_some());
}

#[test]
fn calibrate_then_diagnose_with_the_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let healthy = simulate(
        dir.path(),
        "healthy.csv",
        &["--fault", "0", "--seed", "100", "--duration", "60"],
    );
    let cal = dir.path().join("cal.toml");
    let out = launcher(&["calibrate", "--from", p(&healthy), "--out", p(&cal)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("59 independent 500-sample windows"), "{text}");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("warning"));
    let leak = simulate(dir.path(), "leak.csv", &["--fault", "4", "--seed", "8"]);
    let ev = json_lines(&ok(&[
        "diagnose",
        p(&leak),
        "--calibration",
        p(&cal),
        "--json",
    ]));
    assert_eq!(ev[0]["fault"], 4, "{ev:?}");
    let fine = simulate(dir.path(), "fine.csv", &["--fault", "0", "--seed", "9"]);
    assert!(ok(&["diagnose", p(&fine), "--calibration", p(&cal)]).is_empty());
}

#[test]
fn a_short_calibration_recording_warns_and_a_bad_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let short = simulate(
        dir.path(),
        "short.csv",
        &["--fault", "0", "--duration", "6"],
    );
    let cal = dir.path().join("short.toml");
    let out = launcher(&["calibrate", "--from", p(&short), "--out", p(&cal)]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("warning: only 5 independent"));
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "source = \"x\"\n").unwrap();
    let err = fails(&["diagnose", p(&short), "--calibration", p(&bad)]);
    assert!(err.contains("bad.toml"), "{err}");
}

/// The systemd units in deploy/systemd pass `systemd-analyze verify`, with the launcher
/// path pointed at this build. Where the tool is absent the check cannot run: that is an
/// error in CI (`.ci/run` installs it) and a note elsewhere.
#[test]
fn deploy_systemd_units_verify() {
    let have = Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var_os("CI").is_none(),
            "systemd-analyze missing in CI"
        );
        eprintln!("systemd-analyze not installed: unit check not run");
        return;
    }
    let src = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/systemd"));
    let dir = tempfile::tempdir().unwrap();
    let mut units = Vec::new();
    for e in std::fs::read_dir(&src).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if !(name.ends_with(".service") || name.ends_with(".target")) {
            continue;
        }
        let text = std::fs::read_to_string(e.path())
            .unwrap()
            .replace("/usr/local/bin/launcher", env!("CARGO_BIN_EXE_launcher"));
        assert!(
            text.contains("User=tms-fdd") || name.ends_with(".target"),
            "{name} runs as root"
        );
        std::fs::write(dir.path().join(&name), text).unwrap();
        units.push(if name.contains('@') {
            name.replace("@.", "@1.")
        } else {
            name
        });
    }
    assert_eq!(units.len(), 6, "{units:?}");
    let out = Command::new("systemd-analyze")
        .args(["verify", "--man=no"])
        .args(units.iter().map(|u| format!("./{u}")))
        .current_dir(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && err.trim().is_empty(),
        "systemd-analyze verify: {err}"
    );
}

/// `diagnose --json` of a simulated feed; the events as JSON.
fn diagnose_sim(dir: &Path, sim_args: &[&str]) -> Vec<Value> {
    let csv = dir.join("sim.csv");
    let csv_s = csv.to_str().unwrap();
    let mut args = vec!["simulate", "--out", csv_s];
    args.extend_from_slice(sim_args);
    ok(&args);
    ok(&["diagnose", csv_s, "--json"])
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn numbers(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

#[test]
fn two_faults_at_different_times_are_both_named_with_their_sizes() {
    let dir = tempfile::tempdir().unwrap();
    for (first, second, seed) in [("2", "coolant-leak:0.5@8", "3"), ("3", "1:0.4@9", "4")] {
        let ev = diagnose_sim(
            dir.path(),
            &[
                "--fault",
                first,
                "--inject-at",
                "5",
                "--also-fault",
                second,
                "--seed",
                seed,
            ],
        );
        let j1: u64 = first.parse().unwrap();
        let spec = tms_plant::FaultInjection::parse(second, 0.002, 0).unwrap();
        let j2 = spec.fault.number() as u64;
        let raises: Vec<&Value> = ev.iter().filter(|e| e["event"] == "raise").collect();
        assert_eq!(raises.len(), 2, "{ev:?}");
        assert_eq!(numbers(&raises[0]["faults"]), vec![j1]);
        assert!(raises[0]["k"].as_u64().unwrap() >= 2500);
        let mut both = vec![j1, j2];
        both.sort();
        assert_eq!(numbers(&raises[1]["faults"]), both, "{}", raises[1]);
        assert_eq!(numbers(&raises[1]["raised"]), vec![j2]);
        assert!(raises[1]["k"].as_u64().unwrap() >= spec.k_inj as u64);
        assert!(raises[1]["diagnosis"].as_str().unwrap().contains('+'));
        assert!(!ev.iter().any(|e| e["event"] == "clear"), "{ev:?}");
        // Each fault's size, a window after its raise, within 10 % and inside its band.
        for (j, truth) in [
            (
                j1,
                Fault::from_number(j1 as usize)
                    .unwrap()
                    .reference_magnitude(),
            ),
            (j2, spec.magnitude),
        ] {
            let est = ev
                .iter()
                .find(|e| e["event"] == "estimate" && !e["magnitude"][j as usize - 1].is_null())
                .unwrap_or_else(|| panic!("no estimate of fault {j}: {ev:?}"));
            let m = est["magnitude"][j as usize - 1].as_f64().unwrap();
            let b = est["magnitude_band"][j as usize - 1].as_f64().unwrap();
            assert!(
                (m - truth).abs() <= 0.1 * truth,
                "fault {j}: {m} for {truth}"
            );
            assert!(
                (m - truth).abs() <= b,
                "fault {j}: {m} +- {b} misses {truth}"
            );
        }
    }
}

#[test]
fn an_incipient_ramp_and_an_intermittent_fault_are_isolated() {
    let dir = tempfile::tempdir().unwrap();
    // A leak growing to 0.6 over 4 s: detected once it is large enough, by observer 4.
    let ev = diagnose_sim(
        dir.path(),
        &[
            "--fault",
            "4",
            "--magnitude",
            "0.6",
            "--shape",
            "ramp:4",
            "--seed",
            "5",
        ],
    );
    let raise = ev
        .iter()
        .find(|e| e["event"] == "raise")
        .expect("ramp detected");
    assert_eq!(raise["fault"], 4);
    assert!(raise["k"].as_u64().unwrap() > 2000 + 250, "{raise}");
    assert!(ev
        .iter()
        .all(|e| e["observers"].as_array().unwrap().iter().all(|o| o == 4)));
    // Pump degradation present 2 s, absent 2 s (longer than the 1 s window): raised and
    // cleared again and again, by
    // observer 2 only.
    let ev = diagnose_sim(
        dir.path(),
        &["--fault", "2", "--shape", "intermittent:2,2", "--seed", "6"],
    );
    let raises = ev.iter().filter(|e| e["event"] == "raise").count();
    let clears = ev.iter().filter(|e| e["event"] == "clear").count();
    assert!(
        raises >= 3 && clears >= 3,
        "{raises} raises, {clears} clears: {ev:?}"
    );
    assert!(ev
        .iter()
        .all(|e| e["observers"].as_array().unwrap().iter().all(|o| o == 2)));
    // A bad shape is a usage error (as every bad flag value), naming the flag and value.
    let out = launcher(&[
        "simulate", "--fault", "2", "--shape", "wobble", "--out", "-",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--shape") && err.contains("wobble"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn the_flight_profile_moves_the_commands_and_raises_nothing_fault_free() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/flight.toml");
    let csv = dir.path().join("flight.csv");
    let csv_s = csv.to_str().unwrap();
    ok(&[
        "simulate", "--config", cfg, "--fault", "0", "--seed", "9", "--out", csv_s,
    ]);
    let rows: Vec<tms_plant::Measurement> = sensor_csv::open_recording(&csv)
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    let (lo, hi) = rows.iter().fold((f64::MAX, f64::MIN), |(lo, hi), m| {
        (lo.min(m.u[0]), hi.max(m.u[0]))
    });
    assert!(
        hi - lo > 0.05,
        "the controller hardly moved the pump: {lo}..{hi}"
    );
    let out = ok(&["diagnose", csv_s, "--config", cfg, "--json"]);
    assert!(
        out.trim().is_empty(),
        "false alarm in the flight profile: {out}"
    );
    // A leak during the climb is isolated by its own observer.
    ok(&[
        "simulate",
        "--config",
        cfg,
        "--fault",
        "4",
        "--inject-at",
        "10",
        "--seed",
        "9",
        "--out",
        csv_s,
    ]);
    let out = ok(&["diagnose", csv_s, "--config", cfg, "--json"]);
    let ev: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        ev.first().map(|e| e["fault"].clone()),
        Some(Value::from(4)),
        "{ev:?}"
    );
}

#[test]
fn evaluate_robustness_lists_every_case() {
    let out = ok(&[
        "evaluate",
        "--robustness",
        "--runs",
        "2",
        "--healthy-runs",
        "3",
        "--json",
    ]);
    let rows: Vec<Value> = serde_json::from_str(&out).unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r["case"].as_str().unwrap()).collect();
    assert_eq!(names.len(), 7, "{names:?}");
    assert!(names.contains(&"flight profile + PI control") && names.contains(&"RK4 plant"));
    let reference = &rows[0];
    assert_eq!(reference["false_alarms"], 0);
    for j in 0..4 {
        assert_eq!(reference["detected_pct"][j], 100.0, "{reference}");
    }
}

#[test]
fn evaluate_mdf_json_has_one_entry_per_detector_and_fault() {
    let v: Value = serde_json::from_str(&ok(&[
        "evaluate",
        "--mdf",
        "--runs",
        "3",
        "--healthy-runs",
        "3",
        "--points-per-decade",
        "2",
        "--calibrate-seconds",
        "20",
        "--detectors",
        "paper,cusum-white",
        "--json",
    ]))
    .unwrap();
    assert_eq!(v["runs"], 3);
    let d = v["detectors"].as_array().unwrap();
    assert_eq!(d.len(), 2);
    assert_eq!(d[1]["statistic"], "cusum");
    assert_eq!(d[1]["lambda"][0], 0.0);
    for det in d {
        assert_eq!(det["faults"].as_array().unwrap().len(), 4);
        assert_eq!(det["healthy_runs"], 3);
    }
    // The calibration must not reuse a test seed.
    let err = fails(&[
        "evaluate",
        "--mdf",
        "--healthy-runs",
        "10",
        "--calibration-seed",
        "5",
        "--calibrate-seconds",
        "20",
    ]);
    assert!(err.contains("calibration-seed"), "{err}");
}

#[test]
fn calibrate_whiten_prints_the_poles_and_a_cusum_config_diagnoses_with_them() {
    let dir = tempfile::tempdir().unwrap();
    let healthy = simulate(
        dir.path(),
        "healthy.csv",
        &["--seed", "1000000", "--duration", "80"],
    );
    let cfg = dir.path().join("cusum.toml");
    std::fs::write(
        &cfg,
        "[detection]\nstatistic = \"cusum\"\ncusum_drifts = [0.25]\n",
    )
    .unwrap();
    let cal = dir.path().join("cal.toml");
    let out = ok(&[
        "calibrate",
        "--whiten",
        "--from",
        p(&healthy),
        "--out",
        p(&cal),
        "--config",
        p(&cfg),
    ]);
    let line = out
        .lines()
        .find(|l| l.starts_with("lambda = ["))
        .unwrap_or_else(|| panic!("{out}"));
    // Without the poles in the config the calibration is refused.
    let leak = simulate(
        dir.path(),
        "leak.csv",
        &["--fault", "4", "--magnitude", "0.05"],
    );
    let err = fails(&[
        "diagnose",
        p(&leak),
        "--config",
        p(&cfg),
        "--calibration",
        p(&cal),
    ]);
    assert!(err.contains("lambda"), "{err}");
    std::fs::write(
        &cfg,
        format!("[observer]\n{line}\n[detection]\nstatistic = \"cusum\"\ncusum_drifts = [0.25]\n"),
    )
    .unwrap();
    let events = json_lines(&ok(&[
        "diagnose",
        p(&leak),
        "--config",
        p(&cfg),
        "--calibration",
        p(&cal),
        "--json",
    ]));
    assert_eq!(events[0]["event"], "raise");
    assert_eq!(events[0]["diagnosis"], "coolant-leak");
    assert!(events[0]["k"].as_u64().unwrap() > 2000);
    let healthy_run = simulate(dir.path(), "h2.csv", &["--seed", "2"]);
    let none = ok(&[
        "diagnose",
        p(&healthy_run),
        "--config",
        p(&cfg),
        "--calibration",
        p(&cal),
        "--json",
    ]);
    assert!(none.trim().is_empty(), "{none}");
}

#[test]
fn deploy_cusum_whitened_config_designs() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/cusum-whitened.toml");
    let c = Config::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(c.detection.statistic, tms_detection::Statistic::Cusum);
    let out = ok(&["design", "--config", path]);
    assert!(out.contains("0.9957730000"), "{out}");
}

#[test]
fn calibrate_identify_fits_ua_of_a_mismatched_plant_and_the_config_must_carry_it() {
    let dir = tempfile::tempdir().unwrap();
    // The bench's plant: its HEX conductance is 10 % below the design's.
    let plant_cfg = dir.path().join("bench.toml");
    std::fs::write(&plant_cfg, "[scenario.mismatch]\nua_scale = 0.9\n").unwrap();
    let cfg_arg = ["--config", p(&plant_cfg)];
    let healthy = simulate(
        dir.path(),
        "healthy.csv",
        &[&["--seed", "1000000", "--duration", "60"][..], &cfg_arg].concat(),
    );
    let detector = "[detection]\nstatistic = \"cusum\"\ncusum_drifts = [0.25]\n";
    let nominal = dir.path().join("nominal.toml");
    std::fs::write(&nominal, detector).unwrap();
    let cal = dir.path().join("cal.toml");
    let out = ok(&[
        "calibrate",
        "--identify",
        "ua_w_per_k",
        "--from",
        p(&healthy),
        "--out",
        p(&cal),
        "--config",
        p(&nominal),
    ]);
    let line = out
        .lines()
        .find(|l| l.starts_with("ua_w_per_k = "))
        .unwrap_or_else(|| panic!("{out}"));
    let ua: f64 = line["ua_w_per_k = ".len()..]
        .split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!((ua - 2250.0).abs() < 10.0, "fitted UA {ua}, truth 2250");
    let leak = simulate(
        dir.path(),
        "leak.csv",
        &[&["--fault", "4", "--magnitude", "0.2"][..], &cfg_arg].concat(),
    );
    // The calibration holds the fitted UA: a config without it is refused, by name.
    let err = fails(&[
        "diagnose",
        p(&leak),
        "--config",
        p(&nominal),
        "--calibration",
        p(&cal),
    ]);
    assert!(err.contains("ua_w_per_k"), "{err}");
    let fitted = dir.path().join("fitted.toml");
    std::fs::write(&fitted, format!("[plant]\n{line}\n{detector}")).unwrap();
    let diagnose = |file: &Path| {
        json_lines(&ok(&[
            "diagnose",
            p(file),
            "--config",
            p(&fitted),
            "--calibration",
            p(&cal),
            "--json",
        ]))
    };
    let events = diagnose(&leak);
    assert_eq!(events[0]["event"], "raise", "{events:?}");
    assert_eq!(events[0]["diagnosis"], "coolant-leak");
    assert!(events[0]["k"].as_u64().unwrap() >= 2000, "{events:?}");
    let healthy_run = simulate(
        dir.path(),
        "h2.csv",
        &[&["--seed", "2"][..], &cfg_arg].concat(),
    );
    let none = diagnose(&healthy_run);
    assert!(
        none.iter().all(|e| e["event"] != "raise"),
        "a healthy run of the mismatched plant raised {none:?}"
    );
}

#[test]
fn robustness_mdf_identifies_ua_in_every_case_and_finds_the_leak_under_a_ua_error() {
    let out = launcher(&[
        "evaluate",
        "--robustness",
        "--mdf",
        "--identify",
        "ua_w_per_k",
        "--runs",
        "3",
        "--healthy-runs",
        "3",
        "--points-per-decade",
        "2",
        "--calibrate-seconds",
        "20",
        "--detectors",
        "cusum-white",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    // One fit per case; under UA -10 % it finds the plant's UA.
    assert_eq!(
        err.matches("identified on the healthy recording").count(),
        7,
        "{err}"
    );
    assert!(err.contains("ua_w_per_k = 2.25"), "{err}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let cases = v.as_array().unwrap();
    assert_eq!(cases.len(), 7);
    let ua_low = cases.iter().find(|c| c["case"] == "UA -10 %").unwrap();
    let leak = &ua_low["mdf"]["detectors"][0]["faults"][3];
    // Without the fit the whitened CUSUM false-alarms in every run here; with it the
    // leak has an MDF well below the paper's 0.4 floor.
    assert_eq!(ua_low["mdf"]["detectors"][0]["false_alarms"], 0, "{ua_low}");
    assert!(leak["mdf"].as_f64().is_some_and(|m| m < 0.05), "{leak}");
    // A bad key is named.
    let err = fails(&[
        "evaluate",
        "--mdf",
        "--identify",
        "t_s",
        "--calibrate-seconds",
        "20",
    ]);
    assert!(err.contains("\"t_s\""), "{err}");
}

/// A recording at 200 Hz with the default (500 Hz) design: a clear error naming the key
/// to set, from `diagnose` and from the live pipeline alike, never "healthy".
#[test]
fn a_recording_at_another_rate_is_designed_at_its_rate_and_a_live_feed_at_another_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    // A continuous plant sampled at 200 Hz, diagnosed with the default config (500 Hz).
    let feed = simulate(
        dir.path(),
        "leak200.csv",
        &[
            "--rate-hz",
            "200",
            "--integrator",
            "continuous",
            "--fault",
            "4",
            "--duration",
            "12",
        ],
    );
    let out = launcher(&["diagnose", p(&feed), "--json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("the feed is sampled every 0.005 s (200.0 Hz)") && err.contains("at 200.0 Hz"),
        "{err}"
    );
    let events = json_lines(&String::from_utf8_lossy(&out.stdout));
    let raise = events
        .iter()
        .find(|e| e["event"] == "raise")
        .expect("a raise");
    assert_eq!(raise["fault"], 4, "{events:?}");
    assert!(raise["t"].as_f64().unwrap() > 4.0, "{raise}");
    assert!(
        events
            .iter()
            .all(|e| e["observers"].as_array().unwrap().iter().all(|o| o == 4)),
        "only the leak's observer: {events:?}"
    );
    // The same recording as a live feed through the ingest, whose rate is the config's:
    // refused, with the key to set.
    let name = format!("rate-ingest-{}", std::process::id());
    let file_feed = format!("file:{}", p(&feed));
    let state = tempfile::tempdir().unwrap();
    let live = Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(["start", "--name", &name, "--feed", &file_feed])
        .env("XDG_STATE_HOME", state.path())
        .env_remove("STATE_DIRECTORY")
        .output()
        .unwrap();
    assert!(!live.status.success(), "the ingest accepted a 200 Hz feed");
    let live_err = String::from_utf8_lossy(&live.stderr);
    assert!(
        live_err.contains("the feed is sampled every 0.005 s (200.0 Hz")
            && live_err.contains("set [plant] t_s = 0.005"),
        "{live_err}"
    );
    assert!(
        tms_bus_schema::pipeline_files(&name).is_empty(),
        "files left"
    );
}

/// A recording too short for the windows to fill after the calibration arms them: the
/// detector never voted, and `diagnose` says so instead of "healthy".
#[test]
fn a_recording_the_detector_could_not_vote_on_ends_not_armed() {
    let dir = tempfile::tempdir().unwrap();
    let healthy = simulate(
        dir.path(),
        "healthy.csv",
        &["--duration", "60", "--seed", "21"],
    );
    let cal = dir.path().join("cal.toml");
    ok(&["calibrate", "--from", p(&healthy), "--out", p(&cal)]);
    let short = simulate(
        dir.path(),
        "short.csv",
        &["--duration", "0.8", "--seed", "22"],
    );
    let err = fails(&["diagnose", p(&short), "--calibration", p(&cal)]);
    assert!(err.contains("not armed for 0.8 s of 0.8 s"), "{err}");
    assert!(!err.contains("healthy"), "{err}");
    // A full recording says how long it could not vote (two windows: the observers'
    // start decays, then the windows refill).
    let out = launcher(&["diagnose", p(&healthy), "--calibration", p(&cal)]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(
        text.contains("final state: healthy; not armed for 2.0 s of 60.0 s"),
        "{text}"
    );
    // Too gappy to vote: 30 samples (60 ms, more than max_bridged_gap_s) lost every 0.5 s,
    // so no 1 s window ever refills. With a leak in it, never "healthy".
    let gappy_cfg = dir.path().join("gappy.toml");
    std::fs::write(
        &gappy_cfg,
        "[scenario.sensors]\ndrop_every_s = 0.5\ndrop_burst = 30\n",
    )
    .unwrap();
    let gappy = simulate(
        dir.path(),
        "gappy.csv",
        &[
            "--config",
            p(&gappy_cfg),
            "--fault",
            "4",
            "--duration",
            "12",
        ],
    );
    let err = fails(&["diagnose", p(&gappy), "--calibration", p(&cal)]);
    assert!(
        err.contains("restarted") && err.contains("not armed for"),
        "{err}"
    );
    assert!(err.contains("nothing can be said"), "{err}");
    assert!(!err.contains("healthy"), "{err}");
}
