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
    let c = Config::from_toml("[scenario]\nk_inj = 20000\n").unwrap();
    assert!(matches!(c.setup(), Err(ConfigError::Scenario(_))));
}
