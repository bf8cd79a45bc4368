//! Which worker completes a sample's set of four residuals. The aggregator decides a sample
//! only when all four are in; woken by each worker, it woke up to four times per sample and
//! three of those found nothing to decide (and took a core from the workers still
//! computing). Each worker now stores the last sequence number it published in a table of
//! four counters in shared memory and wakes the aggregator only when every other worker
//! has published that sample too: the last one to finish. A worker far behind (dead,
//! restarting, stopped) does not count, so the others go on waking the aggregator; and
//! every worker still notifies at least every `qos::NOTIFY_EVERY` residuals (the relay
//! deadlock of the notes).
//!
//! Two workers finishing together may both see the set complete (a harmless second wake);
//! they cannot both miss it: each stores, then a full fence, then loads (Dekker's order).

use std::sync::atomic::{fence, AtomicU64, Ordering};

/// Behind by more than this many samples, a worker no longer holds the others' wake-ups.
pub const ABSENT_AFTER: u64 = crate::qos::NOTIFY_EVERY;

/// Whether the worker that just published `seq` completes the set, given what the others
/// published (`others`: last seq + 1 each, 0 for never). Pure: the rule of [`Progress`].
pub fn completes(seq: u64, others: &[u64]) -> bool {
    let need = seq + 1;
    others.iter().all(|&o| o >= need || o + ABSENT_AFTER < need)
}

/// The four workers' counters, mapped from `/dev/shm/<pipeline prefix>progress` (so the
/// pipeline's clean-up removes it with its iceoryx2 files).
pub struct Progress {
    table: std::ptr::NonNull<AtomicU64>,
}

const WORKERS: usize = 4;
const BYTES: usize = WORKERS * std::mem::size_of::<AtomicU64>();
const MAP_LEN: std::num::NonZeroUsize = match std::num::NonZeroUsize::new(BYTES) {
    Some(n) => n,
    None => panic!("the table has four counters"),
};

impl Progress {
    /// Opens the table of pipeline `pipeline`, creating it (zeroed) if no worker did yet.
    pub fn open(pipeline: &str) -> Result<Self, crate::BusError> {
        use nix::fcntl::OFlag;
        use nix::sys::mman::{mmap, shm_open, MapFlags, ProtFlags};
        use nix::sys::stat::Mode;
        let name = format!("/{}progress", crate::file_prefix(pipeline));
        let e = |what: &str, err: nix::Error| {
            crate::BusError::Config(format!("worker progress table {name}: {what}: {err}"))
        };
        let fd = shm_open(
            name.as_str(),
            OFlag::O_RDWR | OFlag::O_CREAT,
            Mode::S_IRUSR | Mode::S_IWUSR,
        )
        .map_err(|err| e("open", err))?;
        let len = nix::sys::stat::fstat(&fd)
            .map_err(|err| e("stat", err))?
            .st_size;
        if (len as usize) < BYTES {
            // Whoever comes first sizes it; a file grown by ftruncate reads as zeros.
            nix::unistd::ftruncate(&fd, BYTES as i64).map_err(|err| e("size", err))?;
        }
        // SAFETY: a shared mapping of BYTES bytes of a file at least that long; it is only
        // accessed as atomics, which any byte pattern is valid for, and unmapped on drop.
        let ptr = unsafe {
            mmap(
                None,
                MAP_LEN,
                ProtFlags::PROT_READ | ProtFlags::PROT_WRITE,
                MapFlags::MAP_SHARED,
                &fd,
                0,
            )
        }
        .map_err(|err| e("map", err))?;
        Ok(Self { table: ptr.cast() })
    }

    fn slot(&self, i: usize) -> &AtomicU64 {
        // SAFETY: i < WORKERS, within the mapping, which lives as long as self.
        unsafe { &*self.table.as_ptr().add(i) }
    }

    /// Worker `observer` (1..=4) published residual `seq`: whether it completes the set,
    /// i.e. should wake the aggregator.
    pub fn published(&self, observer: u32, seq: u64) -> bool {
        let me = (observer as usize).clamp(1, WORKERS) - 1;
        self.slot(me).store(seq + 1, Ordering::SeqCst);
        fence(Ordering::SeqCst);
        let mut others = [0u64; WORKERS - 1];
        for (o, i) in others.iter_mut().zip((0..WORKERS).filter(|i| *i != me)) {
            *o = self.slot(i).load(Ordering::SeqCst);
        }
        completes(seq, &others)
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `open`, unmapped once.
        let _ = unsafe { nix::sys::mman::munmap(self.table.cast(), BYTES) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_worker_of_a_sample_completes_it_and_a_far_behind_one_does_not_count() {
        // Others have published 10 (stored as 11): publishing 10 completes it.
        assert!(completes(10, &[11, 11, 11]));
        // One other has not published 10 yet: not the last.
        assert!(!completes(10, &[11, 10, 11]));
        // Ahead of me: they count as done.
        assert!(completes(10, &[50, 11, 12]));
        // Behind by more than ABSENT_AFTER (dead, restarting): it does not hold me up.
        assert!(completes(100, &[101, 101, 101 - ABSENT_AFTER - 1]));
        assert!(!completes(100, &[101, 101, 101 - ABSENT_AFTER]));
        // Nobody published anything yet (a fresh table): only far-behind zeros.
        assert!(!completes(3, &[0, 0, 0]));
        assert!(completes(ABSENT_AFTER + 1, &[0, 0, 0]));
    }

    #[test]
    fn two_tables_of_one_pipeline_share_the_counters() {
        let name = format!("progress{}", std::process::id());
        let (a, b) = (
            Progress::open(&name).unwrap(),
            Progress::open(&name).unwrap(),
        );
        for j in 1..=3 {
            assert!(!a.published(j, 0), "worker {j} is not the last of seq 0");
        }
        assert!(b.published(4, 0), "the fourth completes seq 0");
        drop((a, b));
        assert!(
            crate::remove_files(&name) >= 1,
            "the table is a pipeline file"
        );
    }
}
