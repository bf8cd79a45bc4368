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
        Config::from_toml(toml)
            .unwrap()
            .bridge
            .validate()
            .map_err(|e| e.to_string())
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
    ] {
        let err = check(toml).unwrap_err();
        assert!(err.contains(key), "{toml}: {err}");
    }
    let err = Config::from_toml("[bridge]\nconect = []\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("conect"), "{err}");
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
