//! The configuration file: defaults, errors that name the key and line, round trip.

use tms_config::{Config, ConfigError};

#[test]
fn empty_file_is_the_spec_defaults() {
    assert_eq!(Config::from_toml("").unwrap(), Config::default());
}

#[test]
fn unknown_key_is_named_with_its_line() {
    let err = Config::from_toml("[detection]\nkappa = 6.0\nkapa = 1.0\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("kapa"), "{err}");
    assert!(err.contains("line 3"), "{err}");
}

#[test]
fn unknown_section_is_named() {
    let err = Config::from_toml("[detecton]\nkappa = 6.0\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("detecton"), "{err}");
}

#[test]
fn wrong_type_is_named() {
    let err = Config::from_toml("[plant]\nua_w_per_k = \"big\"\n")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("ua_w_per_k") || err.contains("line 2"),
        "{err}"
    );
}

#[test]
fn round_trips_through_toml() {
    let c = Config::default();
    assert_eq!(Config::from_toml(&c.to_toml()).unwrap(), c);
}

#[test]
fn bad_scenario_is_an_error_not_a_panic() {
    let c = Config::from_toml("[scenario]\ninject_at_s = -1.0\n").unwrap();
    assert!(matches!(c.setup(), Err(ConfigError::Scenario(_))));
}

/// A config file in its own directory, with `body` as its text.
fn config_in(dir: &std::path::Path, body: &str) -> std::path::PathBuf {
    let p = dir.join("rig.toml");
    std::fs::write(&p, body).unwrap();
    p
}

#[test]
fn paths_in_a_config_resolve_next_to_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = config_in(
        dir.path(),
        "[pipeline]\ninput = \"data/rec.csv\"\nalarm_log = \"alarms.jsonl\"\ncalibration = \"cal.toml\"\n[ingest]\nfeed = \"file:feed.csv\"\n",
    );
    let c = Config::load(Some(&p)).unwrap().config;
    let base = std::fs::canonicalize(dir.path()).unwrap();
    assert_eq!(c.pipeline.input.unwrap(), base.join("data/rec.csv"));
    assert_eq!(c.pipeline.alarm_log.unwrap(), base.join("alarms.jsonl"));
    assert_eq!(c.pipeline.calibration.unwrap(), base.join("cal.toml"));
    assert_eq!(
        c.ingest.feed.unwrap(),
        format!("file:{}", base.join("feed.csv").display())
    );
}

#[test]
fn a_config_cannot_point_outside_what_it_names() {
    let dir = tempfile::tempdir().unwrap();
    for (key, body) in [
        (
            "pipeline.input",
            "[pipeline]\ninput = \"../../etc/passwd\"\n",
        ),
        (
            "pipeline.alarm_log",
            "[pipeline]\nalarm_log = \"/etc/cron.d/x\"\n",
        ),
        (
            "pipeline.calibration",
            "[pipeline]\ncalibration = \"/root/cal.toml\"\n",
        ),
        ("ingest.feed", "[ingest]\nfeed = \"file:/etc/shadow\"\n"),
    ] {
        let p = config_in(dir.path(), body);
        let err = Config::load(Some(&p)).unwrap_err().to_string();
        assert!(err.contains(key) && err.contains("allowed_dirs"), "{err}");
        assert!(err.contains("rig.toml"), "names the file: {err}");
    }
}

#[test]
fn a_symlink_out_of_the_config_dir_is_outside() {
    let dir = tempfile::tempdir().unwrap();
    let outside = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink(outside.path(), dir.path().join("link")).unwrap();
    let p = config_in(
        dir.path(),
        "[pipeline]\nalarm_log = \"link/alarms.jsonl\"\n",
    );
    let err = Config::load(Some(&p)).unwrap_err().to_string();
    assert!(err.contains("pipeline.alarm_log"), "{err}");
}

#[test]
fn allowed_dirs_open_a_directory_and_the_effective_config_keeps_it() {
    let dir = tempfile::tempdir().unwrap();
    let logs = tempfile::tempdir().unwrap();
    let logs_s = logs.path().display().to_string();
    let p = config_in(
        dir.path(),
        &format!("[pipeline]\nallowed_dirs = [{logs_s:?}]\nalarm_log = \"{logs_s}/a.jsonl\"\n"),
    );
    let c = Config::load(Some(&p)).unwrap().config;
    // The launcher writes the effective config elsewhere (its run dir) for its processes:
    // it must pass the same check from there.
    let run = tempfile::tempdir().unwrap();
    let q = run.path().join("config.toml");
    std::fs::write(&q, c.to_toml()).unwrap();
    let again = Config::load(Some(&q)).unwrap().config;
    assert_eq!(again.pipeline.alarm_log, c.pipeline.alarm_log);
}

#[test]
fn bridge_endpoints_prefix_and_history_are_checked_naming_the_key() {
    let check = |toml: &str| {
        let c = Config::from_toml(toml).unwrap();
        c.bridge.validate(&c.fleet).map_err(|e| e.to_string())
    };
    assert!(check(
        "[bridge]\nconnect = [\"tcp/router.example:7447\"]\nlisten = [\"tcp/[::]:7447\"]\n"
    )
    .is_ok());
    for (toml, key) in [
        (
            "[bridge]\nconnect = [\"tcp/a:1\", \"udp/b:2\"]\n",
            "bridge.connect[1]",
        ),
        ("[bridge]\nlisten = [\"tcp/0.0.0.0\"]\n", "bridge.listen[0]"),
        ("[bridge]\nlisten = [\"tcp/h:99999\"]\n", "bridge.listen[0]"),
        (
            "[bridge]\nconnect = [\"127.0.0.1:7447\"]\n",
            "bridge.connect[0]",
        ),
        ("[bridge]\nkey_prefix = \"tms/*\"\n", "bridge.key_prefix"),
        ("[bridge]\nhistory = 0\n", "bridge.history"),
        // TLS without its certificates.
        (
            "[bridge]\nconnect = [\"tls/router.example:7447\"]\n",
            "bridge.connect[0]",
        ),
        ("[bridge]\nconnect = [\"quic/a:1\"]\n", "bridge.connect[0]"),
    ] {
        let err = check(toml).unwrap_err();
        assert!(err.contains(key), "{toml}: {err}");
    }
    let err = Config::from_toml("[bridge]\nconect = []\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("conect"), "{err}");
}

/// `[fleet.tls]`: its paths resolve against the config file's directory and are confined
/// like the others; a missing key is named; the files are checked for what they hold.
#[test]
fn fleet_tls_paths_are_relative_to_the_file_confined_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("certs")).unwrap();
    let cfg = dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        "[bridge]\nconnect = [\"tls/router.example:7447\"]\n[fleet.tls]\nca = \"certs/ca.pem\"\ncert = \"certs/rig-1.pem\"\nkey = \"certs/rig-1.key\"\n",
    )
    .unwrap();
    let c = Config::read(Some(&cfg)).unwrap();
    let tls = c.fleet.tls.clone().unwrap();
    let base = std::fs::canonicalize(dir.path()).unwrap();
    assert_eq!(tls.ca, base.join("certs/ca.pem"));
    assert_eq!(tls.key, base.join("certs/rig-1.key"));
    // Missing files: the key and the file are named.
    let err = tls.check_files().unwrap_err().to_string();
    assert!(
        err.contains("fleet.tls.ca") && err.contains("ca.pem"),
        "{err}"
    );
    std::fs::write(
        &tls.ca,
        "-----BEGIN CERTIFICATE-----\nAA==\n-----END CERTIFICATE-----\n",
    )
    .unwrap();
    std::fs::write(
        &tls.cert,
        "-----BEGIN CERTIFICATE-----\nAA==\n-----END CERTIFICATE-----\n",
    )
    .unwrap();
    std::fs::write(
        &tls.key,
        "-----BEGIN CERTIFICATE-----\nAA==\n-----END CERTIFICATE-----\n",
    )
    .unwrap();
    let err = tls.check_files().unwrap_err().to_string();
    assert!(
        err.contains("fleet.tls.key") && err.contains("private key"),
        "{err}"
    );
    std::fs::write(
        &tls.key,
        "-----BEGIN PRIVATE KEY-----\nAA==\n-----END PRIVATE KEY-----\n",
    )
    .unwrap();
    tls.check_files().unwrap();

    // Outside the allowed directories.
    std::fs::write(
        &cfg,
        "[fleet.tls]\nca = \"/etc/ssl/ca.pem\"\ncert = \"c.pem\"\nkey = \"k.pem\"\n",
    )
    .unwrap();
    let err = Config::read(Some(&cfg)).unwrap_err().to_string();
    assert!(err.contains("fleet.tls.ca"), "{err}");
    // A missing key of the table.
    let err = Config::from_toml("[fleet.tls]\nca = \"a\"\ncert = \"b\"\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("key"), "{err}");
}

#[test]
fn router_lists_are_checked_naming_the_key() {
    let tls = "[fleet.tls]\nca = \"a\"\ncert = \"b\"\nkey = \"c\"\n";
    let check = |toml: &str| {
        let c = Config::from_toml(toml).unwrap();
        c.router.check_admits(&c.fleet).map_err(|e| e.to_string())
    };
    check(&format!(
        "{tls}[router]\nlisten = [\"tls/0.0.0.0:7447\"]\nrigs = [\"rig-1\"]\ndesks = [\"alice\"]\n"
    ))
    .unwrap();
    // Plain TCP without TLS and without lists: the router of old.
    check("[router]\nlisten = [\"tcp/127.0.0.1:7447\"]\n").unwrap();
    for (toml, key) in [
        (
            format!("{tls}[router]\nrigs = [\"rig/1\"]\n"),
            "router.rigs[0]",
        ),
        (
            format!("{tls}[router]\nrigs = [\"a\"]\ndesks = [\"b\", \"\"]\n"),
            "router.desks[1]",
        ),
        (
            format!("{tls}[router]\ndesks = [\"b\", \"b\"]\n"),
            "router.desks[1]",
        ),
        ("[router]\nrigs = [\"rig-1\"]\n".into(), "[fleet.tls]"),
        (
            "[router]\nlisten = [\"tls/0.0.0.0:7447\"]\n".into(),
            "router.listen[0]",
        ),
        (tls.to_string(), "router.rigs and router.desks are empty"),
    ] {
        let err = check(&toml).unwrap_err();
        assert!(err.contains(key), "{toml}: {err}");
    }
    // A rig's config: TLS and no lists is fine for everything but a router.
    let c = Config::from_toml(tls).unwrap();
    c.check().unwrap();
}

#[test]
fn endpoints_know_loopback_and_plain_tcp() {
    let ep = |e: &str| tms_config::parse_endpoint("k", e).unwrap();
    assert!(ep("tcp/127.0.0.1:7447").is_loopback());
    assert!(ep("tcp/[::1]:7447").is_loopback());
    assert!(ep("tcp/localhost:1").is_loopback());
    assert!(!ep("tcp/127.0.0.1:7447").plain_off_loopback());
    assert!(ep("tcp/10.0.0.5:7447").plain_off_loopback());
    assert!(ep("tcp/[::]:7447").plain_off_loopback());
    assert!(!ep("tls/10.0.0.5:7447").plain_off_loopback());
    assert_eq!(
        ep("tls/router.example:7447").transport,
        tms_config::Transport::Tls
    );
    assert_eq!(ep("tls/router.example:7447").port, 7447);
}

/// deploy/paper.toml is the paper's setting, Euler plant and design, key by key.
#[test]
fn the_paper_config_file_is_the_papers_setting() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../deploy/paper.toml");
    let c = Config::read(Some(std::path::Path::new(path))).unwrap();
    let paper = Config::paper();
    assert_eq!(c.observer, paper.observer);
    assert_eq!(c.scenario, paper.scenario);
    assert_ne!(paper.scenario, Config::default().scenario);
}

/// An RK4 design that would need millions of sub-steps a sample is refused before
/// anything integrates (a fuzzed config hung the design for minutes).
#[test]
fn an_rk4_step_far_below_the_sample_time_is_refused_at_once() {
    for text in ["[observer]\nrk4_step_s = 1e-12\n", "[plant]\nt_s = 1.0\n"] {
        let c = Config::from_toml(text).unwrap();
        let err = c.setup().unwrap_err().to_string();
        assert!(err.contains("rk4_step_s"), "{text}: {err}");
    }
}

#[test]
fn cpus_are_cpu_numbers_and_a_bad_one_is_named() {
    let c = Config::from_toml("[pipeline]\ncpus = [0, 3]\n").unwrap();
    assert_eq!(c.pipeline.cpus, vec![0, 3]);
    assert!(c.setup().is_ok());
    let err = Config::from_toml("[pipeline]\ncpus = [1, 4096]\n")
        .unwrap()
        .setup()
        .unwrap_err()
        .to_string();
    assert!(err.contains("CPU 4096 is not a CPU number"), "{err}");
    let err = Config::from_toml("[pipeline]\ncpus = [-1]\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("cpus") || err.contains("line 2"), "{err}");
}

/// A transient model's rates start at rest: the detector waits out their settle
/// (`TransientModel::settle_s`) after a restart and at the start, on any feed rate.
#[test]
fn a_transient_model_holds_the_vote_until_its_rates_have_settled() {
    for t_s in [0.01, 0.001] {
        let mut c = Config::default();
        c.plant.t_s = t_s;
        c.observer.lambda = Some([0.0; 4]);
        let plain = c.setup().unwrap();
        let model = tms_observer::transient::TransientModel {
            scales_s: vec![[0.05, 0.5], [0.5, 2.5]],
            coefficients: std::array::from_fn(|_| vec![0.0; 17]),
        };
        assert_eq!(model.settle_s(), 5.0);
        c.observer.transient = Some(model);
        let with = c.setup().unwrap();
        let settle = (5.0f64 / t_s).ceil() as usize;
        assert!(plain.detection.restart_settle() < settle);
        assert_eq!(with.detection.restart_settle(), settle, "t_s {t_s}");
        let rearm = settle + with.detection.window_samples;
        assert_eq!(with.detection.restart_rearm_samples(), rearm);
        // A gap the bank bridges the rates across (up to the slowest band, 2.5 s) waits
        // out the observers' settle alone; a longer one the rates' too.
        let bridged = (2.5f64 / t_s + 1e-9).floor() as u64;
        let plain_settle = plain.detection.restart_settle();
        assert_eq!(with.detection.restart_settle_after(bridged), plain_settle);
        assert_eq!(with.detection.restart_settle_after(bridged + 1), settle);
    }
}
