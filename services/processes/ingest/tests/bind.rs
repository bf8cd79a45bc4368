//! The ingest binds to loopback unless the config allows a feed from the network.

use tms_ingest::bind_address;

#[test]
fn no_host_is_loopback() {
    let a = bind_address(":9000", false).unwrap();
    assert!(a.ip().is_loopback());
    assert_eq!(a.port(), 9000);
}

#[test]
fn loopback_hosts_need_no_permission() {
    for addr in ["127.0.0.1:9000", "[::1]:9000", "localhost:9000"] {
        assert!(
            bind_address(addr, false).unwrap().ip().is_loopback(),
            "{addr}"
        );
    }
}

#[test]
fn any_other_address_needs_allow_remote() {
    let err = bind_address("0.0.0.0:9000", false).unwrap_err().to_string();
    assert!(err.contains("allow_remote"), "{err}");
    assert!(!bind_address("0.0.0.0:9000", true)
        .unwrap()
        .ip()
        .is_loopback());
}

#[test]
fn a_bad_address_is_named() {
    let err = format!("{:#}", bind_address("nonsense", false).unwrap_err());
    assert!(err.contains("nonsense"), "{err}");
}
