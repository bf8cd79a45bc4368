//! A pipeline's run directory: its pids, effective config and process logs.
//! `$TMS_FDD_RUN_DIR/<name>` (default `/tmp/tms-fdd/<name>`). The event journal is not
//! here (a reboot empties /tmp): it is in the state directory (`tms_alarms::state_dir`).

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub fn base() -> PathBuf {
    std::env::var_os("TMS_FDD_RUN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/tmp/tms-fdd"))
}

pub fn dir(name: &str) -> PathBuf {
    base().join(name)
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcessEntry {
    pub name: String,
    pub pid: u32,
    /// Times the launcher restarted it.
    #[serde(default)]
    pub restarts: u32,
}

/// What `launcher status`, `stop` and `tail` read about a running pipeline.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PipelineFile {
    pub name: String,
    pub launcher_pid: u32,
    pub processes: Vec<ProcessEntry>,
    /// The event journal's active file.
    pub alarm_log: PathBuf,
    /// This start's run id.
    #[serde(default)]
    pub run: Option<tms_alarms::RunId>,
    pub config: PathBuf,
    pub source: String,
    pub started_unix_s: u64,
}

pub fn pipeline_file(name: &str) -> PathBuf {
    dir(name).join("pipeline.json")
}

pub fn read(name: &str) -> Result<Option<PipelineFile>> {
    let p = pipeline_file(name);
    match std::fs::read_to_string(&p) {
        Ok(text) => Ok(Some(
            serde_json::from_str(&text).with_context(|| format!("corrupt {}", p.display()))?,
        )),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("cannot read {}", p.display())),
    }
}

/// Written atomically (temp file + rename), so a reader never sees half a file.
pub fn write(f: &PipelineFile) -> Result<()> {
    let p = pipeline_file(&f.name);
    let tmp = p.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(f)?)
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, &p).with_context(|| format!("cannot write {}", p.display()))?;
    Ok(())
}

pub fn remove(name: &str) {
    let _ = std::fs::remove_file(pipeline_file(name));
}

/// Is a process with this pid alive (and not a zombie)?
pub fn alive(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    let stat = Path::new("/proc").join(pid.to_string()).join("stat");
    match std::fs::read_to_string(stat) {
        Ok(s) => !s
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// Sends `signal` to each of `pids` still alive, then waits up to `limit` for all of them
/// to be gone. Returns whether they are.
pub fn signal_and_wait(
    pids: &[u32],
    signal: nix::sys::signal::Signal,
    limit: std::time::Duration,
) -> bool {
    for &pid in pids {
        if alive(pid) {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), signal);
        }
    }
    let t0 = std::time::Instant::now();
    while pids.iter().any(|&p| alive(p)) {
        if t0.elapsed() >= limit {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    true
}
