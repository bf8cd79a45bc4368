//! The bus of the live pipeline (iceoryx2 shared memory): message types, service names,
//! QoS, and the port helpers every process uses, so they all open the services alike.
//!
//! Isolation: every pipeline has a name; its iceoryx2 files carry the prefix
//! `tms_<name>_` and its services are named `tms/<name>/v2/...`, so two pipelines on one
//! host never see each other.

/// iceoryx2's default root path: each pipeline's runtime files are in a directory of its
/// own under it ([`runtime_dir`]), its shared memory in `/dev/shm`.
pub const ICEORYX_ROOT: &str = "/tmp/iceoryx2";

/// The directory of a pipeline's iceoryx2 runtime files (its event sockets, service and
/// node records), one per pipeline under [`ICEORYX_ROOT`]. In one directory for every
/// pipeline, each notification's socket lookup and each start's and stop's scan went
/// through every pipeline's files (36 pipelines: 26,000), and a stopping pipeline's
/// removals held up the running ones' lookups: `bench --pipelines 36 --frame-s 0.02
/// --rt-priority 10` went from p99 6.6 ms (worst 1.4 s) to 1.3 ms (worst 1.7 ms), and
/// from 4.2 % to 2.5 % of a core per pipeline.
pub fn runtime_dir(pipeline: &str) -> std::path::PathBuf {
    // FNV-1a: a short name keeps the event sockets' paths within sun_path's 108 bytes.
    let h = pipeline.bytes().fold(0x811c_9dc5u32, |h, b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    });
    std::path::Path::new(ICEORYX_ROOT).join(format!("{h:08x}"))
}

/// Every iceoryx2 file and directory of a pipeline (shared memory and runtime files, and
/// its [`runtime_dir`] while that exists). Empty once the pipeline's processes have all
/// exited and `remove_files` ran.
pub fn pipeline_files(pipeline: &str) -> Vec<std::path::PathBuf> {
    let prefix = file_prefix(pipeline);
    let own = runtime_dir(pipeline);
    // Its own directory only: not every other pipeline's files.
    let mut found = Vec::new();
    if own.is_dir() {
        found.push(own.clone());
    }
    let mut stack = vec![std::path::PathBuf::from("/dev/shm"), own];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            let ours = e.file_name().to_string_lossy().starts_with(&prefix);
            if ours {
                found.push(path);
            } else if dir != std::path::Path::new("/dev/shm")
                && e.file_type().is_ok_and(|t| t.is_dir())
            {
                stack.push(path);
            }
        }
    }
    found
}

/// Removes what [`pipeline_files`] finds. Only call it when no process of the pipeline
/// is alive. Returns how many entries were removed.
pub fn remove_files(pipeline: &str) -> usize {
    let mut n = 0;
    let dir = runtime_dir(pipeline);
    for p in pipeline_files(pipeline).into_iter().filter(|p| *p != dir) {
        let ok = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        n += usize::from(ok.is_ok());
    }
    // The runtime directory goes once it is empty (its `services/` and `nodes/` are
    // iceoryx2's): a pipeline that shares it (their names' hashes met) keeps it.
    n + remove_empty_dirs(&dir)
}

/// Removes `dir` and the directories under it, if they hold no file. Returns how many.
fn remove_empty_dirs(dir: &std::path::Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut n = 0;
    for e in entries.flatten() {
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            n += remove_empty_dirs(&e.path());
        }
    }
    n + usize::from(std::fs::remove_dir(dir).is_ok())
}

pub mod bus;
pub mod clock;
pub mod feed;
pub mod messages;
pub mod notify;
pub mod process;
pub mod progress;
pub mod sched;
pub mod tap;

pub use bus::{Bus, BusError, Event, Pubsub};
pub use iceoryx2;
pub use messages::*;
pub use process::{from_argv, to_argv, Heartbeat, Permanent, Process, Shutdown, EXIT_PERMANENT};
pub use serde;

/// Quality-of-service constants shared by every process.
pub mod qos {
    /// Subscriber buffer of the sample and residual streams [messages].
    pub const STREAM_BUFFER: usize = 2048;
    /// Samples the source may have in flight beyond the aggregator's last credit. Below
    /// the buffer size, so a lossless stream never meets a full buffer.
    pub const CREDIT_WINDOW: u64 = 1024;
    /// The aggregator returns credit at least every this many samples.
    pub const CREDIT_EVERY: u64 = 128;
    /// A publisher notifies its subscribers at least every this many messages
    /// (a quarter of the window or less, against the relay deadlock of the notes).
    pub const NOTIFY_EVERY: u64 = 64;
    /// How long opening a service waits for another process that is creating it [s].
    pub const CREATION_TIMEOUT_S: u64 = 10;
    /// Alarm events kept for late subscribers (`launcher tail`).
    pub const ALARM_HISTORY: usize = 64;
    /// Operator requests the aggregator holds between two wake-ups.
    pub const OPERATOR_BUFFER: usize = 16;
    /// Heartbeat period of every process while data moves through it [ms]: well inside
    /// the health deadline.
    pub const HEARTBEAT_MS: u64 = 100;
    /// Heartbeat period of an idle process [ms] (nothing moved since its last heartbeat):
    /// it sleeps this long, and says so in its heartbeat, so its watchers give it
    /// 2.5 periods (`ProcessStatus::stale_after_ns`). A hung idle process is STALE
    /// after 2.5 s; a dead one is seen at once by its parent (the launcher) and by
    /// systemd.
    pub const IDLE_HEARTBEAT_MS: u64 = 1000;
    /// Default health deadline: a process or stream silent this long is STALE [ms].
    pub const HEALTH_DEADLINE_MS: u64 = 250;
    /// Health events kept for late subscribers (`launcher tail`, `status`).
    pub const HEALTH_HISTORY: usize = 64;
    /// Residuals each worker keeps for a restarted aggregator: more than the source can
    /// have in flight beyond the last credit, so a takeover loses nothing.
    pub const RESIDUAL_HISTORY: usize = (CREDIT_WINDOW + 4 * CREDIT_EVERY) as usize;
    /// Longest a process sleeps before it checks for shutdown [ms].
    pub const POLL_MS: u64 = 50;
    /// Taps on the sample stream besides the four workers (recorder, monitors).
    pub const SAMPLE_TAPS: usize = 4;
    /// The view taps (`tap/samples`, `tap/observers`) carry at most one message per this
    /// long of CLOCK_MONOTONIC [ns] (50 Hz), whatever the feed's rate or pace: a live
    /// view's worth, and a cost that does not grow with the pipeline's speed.
    pub const TAP_PERIOD_NS: u64 = 20_000_000;
    /// Messages a view tap keeps for a reader between two of its wake-ups.
    pub const TAP_BUFFER: usize = 64;
}

/// Checks a pipeline name: 1 to 32 of `[A-Za-z0-9-]`. It becomes part of file names,
/// and without `_` the prefix `tms_<name>_` of one pipeline is never the start of
/// another's, so clean-up by prefix is exact.
pub fn validate_pipeline_name(name: &str) -> Result<(), PipelineNameError> {
    if name.is_empty() || name.len() > 32 {
        return Err(PipelineNameError::Length(name.to_string()));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-'))
    {
        return Err(PipelineNameError::Character {
            name: name.to_string(),
            found: c,
        });
    }
    Ok(())
}

/// A pipeline name [`validate_pipeline_name`] refuses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PipelineNameError {
    #[error("pipeline name `{0}` must have 1 to 32 characters")]
    Length(String),
    #[error("pipeline name `{name}` may only hold letters, digits and `-` (found `{found}`)")]
    Character { name: String, found: char },
}

/// The iceoryx2 file prefix of a pipeline: every shared-memory and runtime file it makes
/// starts with it.
pub fn file_prefix(pipeline: &str) -> String {
    format!("tms_{pipeline}_")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pipeline_names_are_checked_with_messages_that_say_why() {
        assert_eq!(validate_pipeline_name("rig-2"), Ok(()));
        assert_eq!(
            validate_pipeline_name("").unwrap_err().to_string(),
            "pipeline name `` must have 1 to 32 characters"
        );
        let e = BusError::from(validate_pipeline_name("a_b").unwrap_err());
        assert_eq!(
            e.to_string(),
            "bus: pipeline name `a_b` may only hold letters, digits and `-` (found `_`)"
        );
    }
}
