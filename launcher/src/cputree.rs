//! CPU time of a process and its descendants, read from /proc, for the bench's steady-state
//! figures: a process's own counters (getrusage, its heartbeat's `cpu_ns`) include its start,
//! which over a short run outweighs what it costs while it runs.

use std::collections::BTreeMap;

/// Nanoseconds on a CPU of one thread: the first field of its `schedstat`.
fn parse_schedstat(text: &str) -> Option<u64> {
    text.split_whitespace().next()?.parse().ok()
}

/// The pids of `children` files: space-separated.
fn parse_children(text: &str) -> impl Iterator<Item = u32> + '_ {
    text.split_whitespace().filter_map(|p| p.parse().ok())
}

/// CPU time so far [ns] of `pid` (all its threads) and of each of its descendants, by pid.
/// A process that exits between two reads is simply missing from the later one.
pub fn tree(pid: u32) -> BTreeMap<u32, u64> {
    let mut out = BTreeMap::new();
    let mut todo = vec![pid];
    while let Some(p) = todo.pop() {
        let Ok(tasks) = std::fs::read_dir(format!("/proc/{p}/task")) else {
            continue;
        };
        let mut ns = 0;
        for t in tasks.flatten() {
            let dir = t.path();
            if let Ok(s) = std::fs::read_to_string(dir.join("schedstat")) {
                ns += parse_schedstat(&s).unwrap_or(0);
            }
            if let Ok(c) = std::fs::read_to_string(dir.join("children")) {
                todo.extend(parse_children(&c));
            }
        }
        out.insert(p, ns);
    }
    out
}

/// Per pid of `later`, the CPU time used since `earlier` [ns] (all of it for a pid that
/// `earlier` did not have).
pub fn since(earlier: &BTreeMap<u32, u64>, later: &BTreeMap<u32, u64>) -> BTreeMap<u32, u64> {
    later
        .iter()
        .map(|(p, ns)| (*p, ns.saturating_sub(earlier.get(p).copied().unwrap_or(0))))
        .collect()
}

/// The CPU of `pid`'s descendants while they run, read in a thread: once after a warm-up,
/// then every half second while the same processes live, so the last reading is from just
/// before the first of them ends.
pub struct Sampler {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<Option<Window>>,
}

/// What a [`Sampler`] measured: CPU [ns] per descendant pid over `seconds`.
pub struct Window {
    pub used_ns: BTreeMap<u32, u64>,
    pub seconds: f64,
}

impl Window {
    /// CPU of one pid [% of a core].
    pub fn pct(&self, pid: u32) -> f64 {
        100.0 * self.used_ns.get(&pid).copied().unwrap_or(0) as f64 * 1e-9 / self.seconds
    }

    /// CPU of all the descendants together [% of a core].
    pub fn total_pct(&self) -> f64 {
        100.0 * self.used_ns.values().sum::<u64>() as f64 * 1e-9 / self.seconds
    }
}

impl Sampler {
    pub fn start(warmup: std::time::Duration) -> Self {
        use std::sync::atomic::Ordering;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let me = std::process::id();
        let descendants = move || {
            let mut t = tree(me);
            t.remove(&me);
            t
        };
        let thread = std::thread::spawn(move || {
            let sleep = |d: std::time::Duration| {
                let t0 = std::time::Instant::now();
                while t0.elapsed() < d && !flag.load(Ordering::Relaxed) {
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
                !flag.load(Ordering::Relaxed)
            };
            if !sleep(warmup) {
                return None;
            }
            let (a, ta) = (descendants(), std::time::Instant::now());
            let mut last = None;
            while sleep(std::time::Duration::from_millis(500)) {
                let b = descendants();
                if !a.keys().all(|p| b.contains_key(p)) {
                    break;
                }
                last = Some((b, ta.elapsed().as_secs_f64()));
            }
            let (b, seconds) = last?;
            Some(Window {
                used_ns: since(&a, &b)
                    .into_iter()
                    .filter(|(p, _)| a.contains_key(p))
                    .collect(),
                seconds,
            })
        });
        Self { stop, thread }
    }

    /// Stops it; None if the processes did not run past the warm-up and one reading.
    pub fn finish(self) -> Option<Window> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().ok().flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedstat_and_children_parse() {
        assert_eq!(parse_schedstat("123456 789 12\n"), Some(123456));
        assert_eq!(parse_schedstat(""), None);
        assert_eq!(parse_children("12 34 \n").collect::<Vec<_>>(), [12, 34]);
    }

    #[test]
    fn this_process_and_a_child_are_read_and_differenced() {
        let mut child = std::process::Command::new("sleep")
            .arg("5")
            .spawn()
            .unwrap();
        let me = std::process::id();
        // Read once the child sleeps: its exec, under load, can cost more than the loop.
        let stat = format!("/proc/{}/stat", child.id());
        let t0 = std::time::Instant::now();
        while !std::fs::read_to_string(&stat).is_ok_and(|s| s.contains("(sleep) S"))
            && t0.elapsed() < std::time::Duration::from_secs(5)
        {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let a = tree(me);
        // Burn some CPU, so that the difference must be positive.
        let mut x = 0u64;
        for i in 0..50_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        let b = tree(me);
        let _ = child.kill();
        let _ = child.wait();
        assert!(a.contains_key(&child.id()), "the child is in the tree");
        let d = since(&a, &b);
        assert!(d[&me] > 0, "this process used CPU between the reads");
        assert!(d[&child.id()] < d[&me]);
    }
}
