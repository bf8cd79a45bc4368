//! The event journal on disk: one active JSON-lines file and the rotated ones beside it.
//!
//! Each line is written in one `write` and synced before the event is published; a full
//! active file is renamed to `<stem>-<first event_seq>.jsonl` (the directory synced) and
//! a new one begun. A crash at any point loses nothing already synced: a line half
//! written was never published, and is cut off when the journal is next opened; a
//! rename either happened or not. When to rotate and what files are called is
//! `tms_alarms::journal`'s (pure); this type only does the file work.

use anyhow::{bail, Context, Result};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use tms_alarms::journal::{reading_order, rotated_name};
use tms_alarms::RotationPolicy;
use tms_records::journal::{parse, Entry};

#[derive(Debug)]
pub struct JournalWriter {
    dir: PathBuf,
    active: String,
    file: File,
    bytes: u64,
    /// The active file's first line: its event_seq and UTC [ns]; None while empty.
    first: Option<(u64, i128)>,
    next_seq: u64,
    policy: RotationPolicy,
}

/// The files of the journal whose active file is `active`, oldest first (rotated ones,
/// then the active one): what `launcher alarms` reads.
pub fn journal_files(active: &Path) -> Result<Vec<PathBuf>> {
    let dir = match active.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let Some(name) = active.file_name().and_then(|n| n.to_str()) else {
        bail!("journal {}: not a file name", active.display());
    };
    let names = match std::fs::read_dir(&dir) {
        Ok(rd) => rd
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("cannot list {}", dir.display())),
    };
    Ok(reading_order(name, names)
        .into_iter()
        .map(|n| dir.join(n))
        .collect())
}

/// The newest line of the journal whose active file is `active`.
pub fn newest_entry(active: &Path) -> Result<Option<Entry>> {
    for f in journal_files(active)?.iter().rev() {
        if let Some(e) = last_entry(f)? {
            return Ok(Some(e));
        }
    }
    Ok(None)
}

/// The last complete line of `path`, if any (read from the end: rotated files may be
/// large).
pub fn last_entry(path: &Path) -> Result<Option<Entry>> {
    let mut f = File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let len = f.metadata()?.len();
    let mut back = 4096u64;
    loop {
        let from = len.saturating_sub(back);
        f.seek(SeekFrom::Start(from))?;
        let mut text = String::new();
        f.read_to_string(&mut text)
            .with_context(|| format!("{} is not UTF-8 text", path.display()))?;
        // From a line start: skip the piece of line the window began in.
        let body = match (from, text.find('\n')) {
            (0, _) => text.as_str(),
            (_, Some(i)) => &text[i + 1..],
            (_, None) => "",
        };
        let lines = body.lines().filter(|l| !l.trim().is_empty()).count();
        if lines >= 2 || from == 0 {
            let j = parse(body, &path.display().to_string())?;
            return Ok(j.entries.last().cloned());
        }
        back *= 4;
    }
}

/// Syncs a directory, so a rename or a new file in it survives a power loss.
fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("cannot sync directory {}", dir.display()))
}

impl JournalWriter {
    /// Opens the journal whose active file is `active` (created with its directory if
    /// missing). A line cut short by a crash is removed; the next event_seq follows the
    /// last line of the newest file.
    pub fn open(active: &Path, policy: RotationPolicy) -> Result<Self> {
        let dir = match active.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let Some(name) = active.file_name().and_then(|n| n.to_str()) else {
            bail!("journal {}: not a file name", active.display());
        };
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create journal directory {}", dir.display()))?;
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(active)
            .with_context(|| format!("cannot open journal {}", active.display()))?;
        let mut text = String::new();
        file.read_to_string(&mut text)
            .with_context(|| format!("journal {} is not UTF-8 text", active.display()))?;
        let complete = text.rfind('\n').map_or(0, |i| i + 1);
        if complete < text.len() {
            tracing::warn!(
                "journal {}: removing a last line cut short ({} bytes, never published)",
                active.display(),
                text.len() - complete
            );
            file.set_len(complete as u64)?;
            file.sync_all()?;
        }
        let j = parse(&text[..complete], &active.display().to_string())?;
        let first = j
            .entries
            .first()
            .map(|e| (e.event_seq, e.wall_ns().unwrap_or(0)));
        let mut last = j.entries.last().map(|e| e.event_seq);
        if last.is_none() {
            let names = std::fs::read_dir(&dir)
                .with_context(|| format!("cannot list {}", dir.display()))?
                .flatten()
                .filter_map(|e| e.file_name().into_string().ok());
            for n in reading_order(name, names).iter().rev().skip(1) {
                if let Some(e) = last_entry(&dir.join(n))? {
                    last = Some(e.event_seq);
                    break;
                }
            }
        }
        sync_dir(&dir)?;
        Ok(Self {
            dir,
            active: name.to_string(),
            file,
            bytes: complete as u64,
            first,
            next_seq: last.map_or(0, |s| s + 1),
            policy,
        })
    }

    /// The event_seq the next line gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    pub fn active_path(&self) -> PathBuf {
        self.dir.join(&self.active)
    }

    /// One line (event `seq`, journaled at `wall_ns` UTC), on disk before this returns;
    /// the active file rotated first if the policy says so.
    pub fn append(&mut self, line: &str, seq: u64, wall_ns: i128) -> Result<()> {
        let mut buf = Vec::with_capacity(line.len() + 1);
        buf.extend_from_slice(line.as_bytes());
        buf.push(b'\n');
        let age_s = self
            .first
            .map_or(0.0, |(_, t0)| (wall_ns - t0) as f64 * 1e-9);
        if self.policy.due(self.bytes, buf.len() as u64, age_s) {
            self.rotate()?;
        }
        self.file.write_all(&buf).context("writing the journal")?;
        self.file.sync_data().context("syncing the journal")?;
        self.bytes += buf.len() as u64;
        self.first.get_or_insert((seq, wall_ns));
        self.next_seq = seq + 1;
        Ok(())
    }

    /// The active file renamed after its first event_seq, a new one begun.
    fn rotate(&mut self) -> Result<()> {
        let first_seq = self.first.map_or(self.next_seq, |(s, _)| s);
        let mut n = 0;
        let target = loop {
            let t = self.dir.join(rotated_name(&self.active, first_seq, n));
            if !t.exists() {
                break t;
            }
            n += 1;
        };
        let active = self.active_path();
        std::fs::rename(&active, &target).with_context(|| {
            format!("cannot rotate {} to {}", active.display(), target.display())
        })?;
        sync_dir(&self.dir)?;
        self.file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(&active)
            .with_context(|| format!("cannot open journal {}", active.display()))?;
        sync_dir(&self.dir)?;
        self.bytes = 0;
        self.first = None;
        Ok(())
    }
}
