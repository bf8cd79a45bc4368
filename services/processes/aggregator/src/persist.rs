//! What outlives one aggregator process: the state a restarted aggregator resumes from
//! (written then renamed, so a crash leaves the old state or the new, never half of one).
//! The journal of events is [`crate::journal`].

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tms_alarms::{AlarmBoard, RunId};

/// What a restarted aggregator needs from its predecessor, kept beside the alarm log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct AggregatorState {
    /// Every seq below this was decided.
    pub next_seq: u64,
    /// Events published so far (the next event's number).
    pub event_seq: u64,
    /// The baseline thresholds, once known.
    pub thresholds: Option<[f64; 4]>,
    /// The run it belongs to (a resumed aggregator without `--run` keeps it).
    #[serde(default)]
    pub run: Option<RunId>,
    /// Each fault's alarm: acknowledgements and shelves survive a restart.
    #[serde(default)]
    pub board: AlarmBoard,
}

impl AggregatorState {
    pub fn load(path: &Path) -> Result<Option<Self>> {
        match std::fs::read_to_string(path) {
            Ok(t) => serde_json::from_str(&t)
                .map(Some)
                .with_context(|| format!("aggregator state {} is not valid", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
        }
    }

    /// Write-then-rename: a crash leaves the old state or the new, never half of one.
    pub fn save(&self, path: &Path) -> Result<()> {
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, serde_json::to_vec(self)?)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
    }
}

/// The state file of a run (none without `--state`), saved on every event, when the
/// thresholds become known, and at most every 200 ms as the position moves.
#[derive(Debug)]
pub struct StateFile {
    path: Option<PathBuf>,
    saved_ns: u64,
    saved_seq: u64,
}

impl StateFile {
    /// A resumed run reads its predecessor's state; a fresh one removes any left by
    /// another run, which means nothing here.
    pub fn open(path: Option<&Path>, resume: bool) -> Result<(Self, AggregatorState)> {
        let saved = match (path, resume) {
            (Some(p), true) => AggregatorState::load(p)?.unwrap_or_default(),
            (Some(p), false) => {
                let _ = std::fs::remove_file(p);
                AggregatorState::default()
            }
            (None, _) => AggregatorState::default(),
        };
        let file = Self {
            path: path.map(Path::to_path_buf),
            saved_ns: 0,
            saved_seq: u64::MAX,
        };
        Ok((file, saved))
    }

    pub fn save(&mut self, state: &AggregatorState) -> Result<()> {
        match &self.path {
            Some(p) => state.save(p),
            None => Ok(()),
        }
    }

    /// Saves if the position moved and the last periodic save is 200 ms old.
    pub fn save_periodic(&mut self, state: &AggregatorState, now_ns: u64) -> Result<()> {
        if state.next_seq != self.saved_seq && now_ns.saturating_sub(self.saved_ns) > 200_000_000 {
            self.save(state)?;
            self.saved_seq = state.next_seq;
            self.saved_ns = now_ns;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_run_reads_the_state_a_fresh_one_removes_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("state.json");
        let st = AggregatorState {
            next_seq: 42,
            event_seq: 3,
            thresholds: Some([1.0, 2.0, 3.0, 4.0]),
            run: Some(RunId::v7(1, [2; 10])),
            board: AlarmBoard::default(),
        };
        st.save(&p).unwrap();
        assert!(!p.with_extension("tmp").exists(), "renamed into place");
        let (_, got) = StateFile::open(Some(&p), true).unwrap();
        assert_eq!(got, st);
        let (_, got) = StateFile::open(Some(&p), false).unwrap();
        assert_eq!(got, AggregatorState::default());
        assert!(!p.exists());
    }

    #[test]
    fn a_broken_state_file_is_an_error_that_names_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("state.json");
        std::fs::write(&p, "{not json").unwrap();
        let e = StateFile::open(Some(&p), true).unwrap_err();
        assert!(format!("{e:#}").contains("state.json"), "{e:#}");
    }

    #[test]
    fn periodic_saves_wait_200_ms_and_a_moved_position() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("state.json");
        let (mut f, _) = StateFile::open(Some(&p), false).unwrap();
        let mut st = AggregatorState {
            next_seq: 1,
            ..AggregatorState::default()
        };
        f.save_periodic(&st, 300_000_000).unwrap();
        assert!(p.exists());
        st.next_seq = 2;
        f.save_periodic(&st, 400_000_000).unwrap();
        assert_eq!(
            AggregatorState::load(&p).unwrap().unwrap().next_seq,
            1,
            "too soon"
        );
        f.save_periodic(&st, 600_000_000).unwrap();
        assert_eq!(AggregatorState::load(&p).unwrap().unwrap().next_seq, 2);
    }
}
