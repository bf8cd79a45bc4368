//! Helpers shared by the end-to-end tests.

use serde_json::Value;
use std::sync::atomic::{AtomicUsize, Ordering};

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A pipeline name no other test (or test run) uses.
pub fn unique_name(tag: &str) -> String {
    format!(
        "{tag}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::SeqCst)
    )
}

/// Alarm events printed as JSON lines (health events left out).
pub fn events(stdout: &str) -> Vec<Value> {
    lines(stdout)
        .into_iter()
        .filter(|v| v["event"] != "health")
        .collect()
}

/// Health events printed as JSON lines.
#[allow(dead_code)]
pub fn health(stdout: &str) -> Vec<Value> {
    lines(stdout)
        .into_iter()
        .filter(|v| v["event"] == "health")
        .collect()
}

fn lines(stdout: &str) -> Vec<Value> {
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("event line is JSON"))
        .collect()
}
