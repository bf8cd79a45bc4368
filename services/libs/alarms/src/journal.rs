//! The journal's pure parts: when to rotate the active file, what rotated files are
//! called, in which order a reader reads them, and where the journal lives.

use crate::lifecycle::{positive_s, PolicyError};
use serde::{Deserialize, Serialize};
use std::ffi::OsString;
use std::path::PathBuf;

/// When the active journal file is closed and a new one begun (`[journal]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RotationPolicy {
    /// Rotate before a line would take the active file beyond this size [bytes].
    pub rotate_bytes: u64,
    /// Rotate before writing to an active file whose first line is this old [s].
    pub rotate_age_s: f64,
}

impl Default for RotationPolicy {
    fn default() -> Self {
        Self {
            rotate_bytes: 16 * 1024 * 1024,
            rotate_age_s: 86_400.0,
        }
    }
}

impl RotationPolicy {
    pub fn validate(&self) -> Result<(), PolicyError> {
        positive_s("journal.rotate_age_s", self.rotate_age_s)?;
        if self.rotate_bytes == 0 {
            return Err(PolicyError {
                key: "journal.rotate_bytes",
                value: "0".into(),
                why: "must be at least 1 [bytes]",
            });
        }
        Ok(())
    }

    /// Whether to rotate before appending `line_bytes` to an active file of
    /// `active_bytes` whose first line is `age_s` old. An empty file is never rotated:
    /// a line longer than the limit still gets a file of its own.
    pub fn due(&self, active_bytes: u64, line_bytes: u64, age_s: f64) -> bool {
        active_bytes > 0
            && (active_bytes.saturating_add(line_bytes) > self.rotate_bytes
                || age_s >= self.rotate_age_s)
    }
}

/// `journal.jsonl` -> (`journal`, `.jsonl`).
fn split(active: &str) -> (&str, &str) {
    match active.rfind('.') {
        Some(i) if i > 0 => (&active[..i], &active[i..]),
        _ => (active, ""),
    }
}

/// The name a full active file is renamed to: the event_seq of its first line, 20
/// digits, so names sort in journal order (`journal-00000000000000000042.jsonl`).
/// `n` > 0 is a second file of the same first line (a journal started over).
pub fn rotated_name(active: &str, first_seq: u64, n: u32) -> String {
    let (stem, ext) = split(active);
    match n {
        0 => format!("{stem}-{first_seq:020}{ext}"),
        n => format!("{stem}-{first_seq:020}~{n}{ext}"),
    }
}

/// The (first_seq, n) of a rotated file of `active`; None for any other name.
pub fn rotated_key(active: &str, name: &str) -> Option<(u64, u32)> {
    let (stem, ext) = split(active);
    let mid = name
        .strip_prefix(stem)?
        .strip_prefix('-')?
        .strip_suffix(ext)?;
    let (seq, n) = match mid.split_once('~') {
        Some((s, n)) => (s, n.parse().ok()?),
        None => (mid, 0),
    };
    (seq.len() == 20 && seq.bytes().all(|b| b.is_ascii_digit()))
        .then(|| seq.parse().ok().map(|s| (s, n)))
        .flatten()
}

/// The journal's files among `names` (a directory's), oldest first: the rotated ones by
/// their first event_seq, then the active one.
pub fn reading_order(active: &str, names: impl IntoIterator<Item = String>) -> Vec<String> {
    let mut rotated: Vec<((u64, u32), String)> = Vec::new();
    let mut has_active = false;
    for n in names {
        if n == active {
            has_active = true;
        } else if let Some(k) = rotated_key(active, &n) {
            rotated.push((k, n));
        }
    }
    rotated.sort();
    let mut out: Vec<String> = rotated.into_iter().map(|(_, n)| n).collect();
    if has_active {
        out.push(active.to_string());
    }
    out
}

/// The active file's name in a state directory.
pub const ACTIVE: &str = "journal.jsonl";

/// No state directory could be found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("no state directory for the journal: set XDG_STATE_HOME or HOME (or STATE_DIRECTORY under systemd), or give --alarm-log")]
pub struct NoStateDir;

/// Where pipeline `pipeline` keeps its journal: `$STATE_DIRECTORY/<pipeline>` under
/// systemd (`StateDirectory=tms-fdd`: /var/lib/tms-fdd), else
/// `$XDG_STATE_HOME/tms-fdd/<pipeline>`, else `~/.local/state/tms-fdd/<pipeline>`: a
/// place that survives a reboot, unlike the run directory in /tmp. `var` reads the
/// environment (injected, so this stays pure).
pub fn state_dir(
    var: impl Fn(&str) -> Option<OsString>,
    pipeline: &str,
) -> Result<PathBuf, NoStateDir> {
    let absolute = |v: Option<OsString>| v.map(PathBuf::from).filter(|p| p.is_absolute());
    // systemd may list several directories, separated by colons: the first is ours.
    let systemd = var("STATE_DIRECTORY").and_then(|v| {
        let first = v.to_string_lossy().split(':').next()?.to_string();
        absolute(Some(first.into()))
    });
    if let Some(d) = systemd {
        return Ok(d.join(pipeline));
    }
    if let Some(d) = absolute(var("XDG_STATE_HOME")) {
        return Ok(d.join("tms-fdd").join(pipeline));
    }
    absolute(var("HOME"))
        .map(|h| h.join(".local/state/tms-fdd").join(pipeline))
        .ok_or(NoStateDir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_is_due_by_size_or_age_never_on_an_empty_file() {
        let p = RotationPolicy {
            rotate_bytes: 100,
            rotate_age_s: 60.0,
        };
        assert!(!p.due(0, 500, 1e9), "an empty file takes any line");
        assert!(!p.due(50, 50, 0.0), "exactly full");
        assert!(p.due(50, 51, 0.0));
        assert!(p.due(1, 1, 60.0));
        assert!(!p.due(1, 1, 59.9));
        assert!(RotationPolicy::default().validate().is_ok());
        let e = RotationPolicy {
            rotate_bytes: 0,
            ..p.clone()
        };
        assert!(e
            .validate()
            .unwrap_err()
            .to_string()
            .contains("journal.rotate_bytes"));
    }

    #[test]
    fn rotated_names_sort_in_journal_order_and_parse_back() {
        assert_eq!(
            rotated_name("journal.jsonl", 42, 0),
            "journal-00000000000000000042.jsonl"
        );
        assert_eq!(
            rotated_key("journal.jsonl", &rotated_name("journal.jsonl", 7, 2)),
            Some((7, 2))
        );
        assert_eq!(
            rotated_key("alarms", &rotated_name("alarms", 9, 0)),
            Some((9, 0))
        );
        assert_eq!(rotated_key("journal.jsonl", "journal-12.jsonl"), None);
        assert_eq!(
            rotated_key("journal.jsonl", "other-00000000000000000001.jsonl"),
            None
        );
        let names = [
            "journal.jsonl",
            "journal-00000000000000000100.jsonl",
            "notes.txt",
            "journal-00000000000000000003.jsonl",
            "journal-00000000000000000003~1.jsonl",
            "journal.jsonl.tmp",
        ]
        .map(String::from);
        assert_eq!(
            reading_order("journal.jsonl", names),
            [
                "journal-00000000000000000003.jsonl",
                "journal-00000000000000000003~1.jsonl",
                "journal-00000000000000000100.jsonl",
                "journal.jsonl"
            ]
        );
    }

    #[test]
    fn the_state_dir_prefers_systemd_then_xdg_then_home() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| {
                pairs
                    .iter()
                    .find(|(n, _)| *n == k)
                    .map(|(_, v)| OsString::from(v))
            }
        };
        let all = env(&[
            ("STATE_DIRECTORY", "/var/lib/tms-fdd:/var/lib/other"),
            ("XDG_STATE_HOME", "/home/u/.state"),
            ("HOME", "/home/u"),
        ]);
        assert_eq!(
            state_dir(all, "rig").unwrap(),
            PathBuf::from("/var/lib/tms-fdd/rig")
        );
        let xdg = env(&[("XDG_STATE_HOME", "/home/u/.state"), ("HOME", "/home/u")]);
        assert_eq!(
            state_dir(xdg, "rig").unwrap(),
            PathBuf::from("/home/u/.state/tms-fdd/rig")
        );
        // A relative XDG_STATE_HOME is to be ignored (XDG base directory spec).
        let home = env(&[("XDG_STATE_HOME", "rel"), ("HOME", "/home/u")]);
        assert_eq!(
            state_dir(home, "rig").unwrap(),
            PathBuf::from("/home/u/.local/state/tms-fdd/rig")
        );
        assert_eq!(state_dir(env(&[]), "rig"), Err(NoStateDir));
    }
}
