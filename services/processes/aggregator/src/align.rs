//! Alignment of the four residual streams by sequence number (pure: no bus, no clock).
//!
//! Each worker publishes one residual per sample, tagged with the sample's sequence
//! number. A sample is decided once every live observer has delivered its residual for it,
//! or moved past it: a feed gap (every stream skips it), a worker that died and came back
//! (its stream lacks samples the others have), a worker gone silent (dropped from the vote
//! after the health deadline, so it cannot stall the pipeline). A restarted aggregator
//! resumes at the first sample that all four histories hold.

use std::collections::VecDeque;
use tms_bus_schema::{flags, qos, ResidualMsg};
use tms_detection::ObserverSet;

/// A sample every live observer has delivered (or moved past).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aligned {
    pub seq: u64,
    /// Residual of each observer (0 where absent).
    pub r: [f64; 4],
    /// The observers whose residual for `seq` arrived.
    pub present: ObserverSet,
    /// Feed time of the sample [s], and when the source published it [ns monotonic].
    pub t_s: f64,
    pub t_pub_ns: u64,
    /// Each observer's latest fault-size estimate and band (NaN where absent).
    pub magnitude: [f64; 4],
    pub band: [f64; 4],
    /// Samples no stream carried just before this one (a gap in the feed).
    pub gap: u64,
    /// Observers that lacked samples the others had and are back at `seq`: their windows
    /// restart here.
    pub restart: ObserverSet,
}

/// What [`Aligner::receive`] took in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Received {
    /// Some residual was queued (it is not silent).
    pub queued: bool,
    /// A dropped observer is back: it votes again from this sample (its window restarts).
    pub rejoined_at: Option<u64>,
}

/// What [`Aligner::pop`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Next {
    Sample(Aligned),
    /// Every live stream is at its end-of-stream marker.
    End,
    /// Some live observer has not delivered yet (or no observer is live).
    Wait,
}

/// What [`Aligner::resume`] decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resume {
    /// Not resuming (a fresh start), or already resumed.
    Done,
    /// Waiting for all four histories (or the deadline).
    Waiting,
    /// Take over at `seq`; `lost` samples between the saved position and it.
    At { seq: u64, lost: u64 },
}

/// The four residual queues and the alignment state.
#[derive(Debug, Clone)]
pub struct Aligner {
    queues: [VecDeque<ResidualMsg>; 4],
    next_seq: u64,
    live: [bool; 4],
    skipped: [bool; 4],
    rx_ns: [u64; 4],
    any_data: bool,
    resume_pending: bool,
    start_ns: u64,
    lost: u64,
    gaps: u64,
}

impl Aligner {
    /// Alignment from `next_seq` (0, or the saved position of a predecessor); `resume`:
    /// take over at the first sample all four histories hold.
    pub fn new(next_seq: u64, resume: bool, now_ns: u64) -> Self {
        Self {
            queues: std::array::from_fn(|_| VecDeque::with_capacity(qos::STREAM_BUFFER)),
            next_seq,
            live: [true; 4],
            skipped: [false; 4],
            rx_ns: [now_ns; 4],
            any_data: false,
            resume_pending: resume,
            start_ns: now_ns,
            lost: 0,
            gaps: 0,
        }
    }

    /// Queues what observer `j` delivered (READY markers and residuals of samples already
    /// decided are dropped).
    pub fn receive(
        &mut self,
        j: usize,
        msgs: impl IntoIterator<Item = ResidualMsg>,
        now_ns: u64,
    ) -> Received {
        let mut got = false;
        for r in msgs {
            if r.flags & flags::READY != 0 || (!self.resume_pending && r.seq < self.next_seq) {
                continue;
            }
            self.queues[j].push_back(r);
            got = true;
        }
        if !got {
            return Received::default();
        }
        self.any_data = true;
        self.rx_ns[j] = now_ns;
        let mut out = Received {
            queued: true,
            rejoined_at: None,
        };
        if !self.live[j] && !self.resume_pending {
            self.live[j] = true;
            let front = self.queues[j].front().map_or(self.next_seq, |h| h.seq);
            out.rejoined_at = Some(front.max(self.next_seq));
        }
        out
    }

    /// A resuming aggregator takes over once all four histories hold a residual, or once
    /// the deadline passed with some data.
    pub fn resume(&mut self, now_ns: u64, deadline_ns: u64) -> Resume {
        if !self.resume_pending {
            return Resume::Done;
        }
        let all = self.queues.iter().all(|q| !q.is_empty());
        if !(all || (self.any_data && now_ns.saturating_sub(self.start_ns) > deadline_ns)) {
            return Resume::Waiting;
        }
        let common = self
            .queues
            .iter()
            .filter_map(|q| q.front().map(|h| h.seq))
            .max()
            .unwrap_or(self.next_seq)
            .max(self.next_seq);
        for q in self.queues.iter_mut() {
            while q.front().is_some_and(|h| h.seq < common) {
                q.pop_front();
            }
        }
        // What lay between the saved position and the oldest residual still held.
        let lost = common - self.next_seq;
        self.lost += lost;
        self.next_seq = common;
        self.resume_pending = false;
        Resume::At { seq: common, lost }
    }

    /// The next sample every live observer has delivered.
    pub fn pop(&mut self) -> Next {
        if self.resume_pending {
            return Next::Wait;
        }
        let voters = self.live_set();
        if voters.is_empty() || voters.iter().any(|j| self.queues[j].is_empty()) {
            return Next::Wait;
        }
        let head = |j: usize| self.queues[j][0];
        if voters
            .iter()
            .all(|j| head(j).flags & flags::END_OF_STREAM != 0)
        {
            return Next::End;
        }
        let lowest = voters
            .iter()
            .map(|j| head(j).seq)
            .min()
            .unwrap_or(self.next_seq);
        let mut out = Aligned {
            seq: lowest,
            r: [0.0; 4],
            present: ObserverSet::EMPTY,
            t_s: 0.0,
            t_pub_ns: 0,
            magnitude: [f64::NAN; 4],
            band: [f64::NAN; 4],
            gap: lowest.saturating_sub(self.next_seq),
            restart: ObserverSet::EMPTY,
        };
        for j in voters.iter() {
            let h = self.queues[j][0];
            if h.seq == lowest {
                self.queues[j].pop_front();
                out.present = out.present.with(j);
                out.r[j] = h.r;
                out.t_s = h.t_s;
                out.t_pub_ns = h.t_pub_ns;
                out.magnitude[j] = h.magnitude;
                out.band[j] = h.magnitude_band;
                if std::mem::take(&mut self.skipped[j]) {
                    out.restart = out.restart.with(j);
                }
            } else {
                // Its stream lacks this sample (its worker died and came back): decided
                // without it; its window restarts when it has caught up.
                self.skipped[j] = true;
            }
        }
        if out.gap > 0 {
            self.lost += out.gap;
            self.gaps += 1;
        }
        self.next_seq = lowest + 1;
        Next::Sample(out)
    }

    /// Drops from the vote every live observer whose residuals stopped for longer than the
    /// deadline while another's wait (degraded isolation rather than a stalled pipeline).
    /// Returns each dropped observer with how long it had been silent [ns].
    pub fn drop_silent(&mut self, now_ns: u64, deadline_ns: u64) -> Vec<(usize, u64)> {
        let mut dropped = Vec::new();
        for j in 0..4 {
            let others_waiting =
                (0..4).any(|i| i != j && self.live[i] && !self.queues[i].is_empty());
            let silent = now_ns.saturating_sub(self.rx_ns[j]);
            if self.live[j] && self.queues[j].is_empty() && others_waiting && silent > deadline_ns {
                self.live[j] = false;
                self.skipped[j] = false;
                dropped.push((j, silent));
            }
        }
        dropped
    }

    /// Every sample below this is decided.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Samples no stream carried (feed gaps, and what a resume skipped).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Gaps in the feed (each one or more samples).
    pub fn gaps(&self) -> u64 {
        self.gaps
    }

    /// The longest queue: residuals waiting for the others.
    pub fn lag(&self) -> u64 {
        self.queues
            .iter()
            .map(|q| q.len() as u64)
            .max()
            .unwrap_or(0)
    }

    /// The observers in the vote.
    pub fn live_set(&self) -> ObserverSet {
        (0..4)
            .filter(|&j| self.live[j])
            .fold(ObserverSet::EMPTY, ObserverSet::with)
    }

    /// How long the feed has been quiet [ns], once data came and every queue is empty:
    /// the source's streams stopped altogether.
    pub fn quiet_ns(&self, now_ns: u64) -> Option<u64> {
        let newest = self.rx_ns.iter().copied().max().unwrap_or(self.start_ns);
        (self.any_data && self.queues.iter().all(VecDeque::is_empty))
            .then(|| now_ns.saturating_sub(newest))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const DEADLINE: u64 = 500 * MS;

    fn res(seq: u64, r: f64) -> ResidualMsg {
        ResidualMsg {
            seq,
            t_s: seq as f64 * 0.002,
            r,
            magnitude: f64::NAN,
            magnitude_band: f64::NAN,
            ..ResidualMsg::default()
        }
    }

    fn end(seq: u64) -> ResidualMsg {
        ResidualMsg {
            flags: flags::END_OF_STREAM,
            ..res(seq, 0.0)
        }
    }

    fn deliver(a: &mut Aligner, seqs: &[&[u64]; 4], now: u64) {
        for (j, s) in seqs.iter().enumerate() {
            a.receive(j, s.iter().map(|&q| res(q, j as f64 + q as f64)), now);
        }
    }

    fn drain(a: &mut Aligner) -> Vec<Aligned> {
        let mut out = Vec::new();
        while let Next::Sample(s) = a.pop() {
            out.push(s);
        }
        out
    }

    #[test]
    fn a_sample_is_decided_once_all_four_delivered_it() {
        let mut a = Aligner::new(0, false, 0);
        a.receive(0, [res(0, 1.0), res(1, 1.5)], 0);
        a.receive(1, [res(0, 2.0)], 0);
        a.receive(2, [res(0, 3.0)], 0);
        assert_eq!(a.pop(), Next::Wait, "observer 4 has not delivered");
        a.receive(3, [res(0, 4.0)], 0);
        let Next::Sample(s) = a.pop() else {
            panic!("sample 0 is complete")
        };
        assert_eq!(
            (s.seq, s.r, s.present, s.gap),
            (0, [1.0, 2.0, 3.0, 4.0], ObserverSet::ALL, 0)
        );
        assert_eq!(a.pop(), Next::Wait);
        assert_eq!((a.next_seq(), a.lag()), (1, 1));
    }

    #[test]
    fn a_feed_gap_is_counted_and_decided_across() {
        let mut a = Aligner::new(0, false, 0);
        deliver(&mut a, &[&[0, 1, 5], &[0, 1, 5], &[0, 1, 5], &[0, 1, 5]], 0);
        let seqs: Vec<_> = drain(&mut a).iter().map(|s| (s.seq, s.gap)).collect();
        assert_eq!(seqs, [(0, 0), (1, 0), (5, 3)]);
        assert_eq!((a.lost(), a.gaps(), a.next_seq()), (3, 1, 6));
    }

    #[test]
    fn residuals_of_decided_samples_and_ready_markers_are_dropped() {
        let mut a = Aligner::new(10, false, 0);
        let ready = ResidualMsg {
            flags: flags::READY,
            ..res(0, 0.0)
        };
        assert_eq!(a.receive(0, [ready, res(3, 0.0)], 0), Received::default());
        assert_eq!(a.lag(), 0, "nothing below next_seq is queued");
    }

    #[test]
    fn a_silent_worker_is_dropped_after_the_deadline_and_rejoins_with_a_restart() {
        let mut a = Aligner::new(0, false, 0);
        deliver(&mut a, &[&[0], &[0], &[0], &[0]], 0);
        assert_eq!(drain(&mut a).len(), 1);
        // Observer 3 goes silent; the others deliver 1 and 2.
        deliver(&mut a, &[&[1, 2], &[1, 2], &[], &[1, 2]], 100 * MS);
        assert!(
            a.drop_silent(400 * MS, DEADLINE).is_empty(),
            "within the deadline"
        );
        assert_eq!(a.pop(), Next::Wait);
        let dropped = a.drop_silent(600 * MS, DEADLINE);
        assert_eq!(dropped, vec![(2, 600 * MS)]);
        assert!(!a.live_set().contains(2));
        let decided = drain(&mut a);
        assert_eq!(decided.iter().map(|s| s.seq).collect::<Vec<_>>(), [1, 2]);
        assert!(decided.iter().all(|s| !s.present.contains(2)));
        // It comes back at sample 3: it votes from there, its window restarted.
        assert_eq!(a.receive(2, [res(3, 0.0)], 700 * MS).rejoined_at, Some(3));
        deliver(&mut a, &[&[3], &[3], &[], &[3]], 700 * MS);
        let s = drain(&mut a);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].present, ObserverSet::ALL);
        assert_eq!(a.gaps(), 0, "a silent worker is not a feed gap");
    }

    #[test]
    fn a_worker_that_lacks_samples_the_others_have_restarts_when_caught_up() {
        let mut a = Aligner::new(0, false, 0);
        // Worker 2 died and came back: its stream goes 0, 3 while the others go 0..3.
        deliver(
            &mut a,
            &[&[0, 1, 2, 3], &[0, 3], &[0, 1, 2, 3], &[0, 1, 2, 3]],
            0,
        );
        let s = drain(&mut a);
        assert_eq!(s.iter().map(|s| s.seq).collect::<Vec<_>>(), [0, 1, 2, 3]);
        assert!(!s[1].present.contains(1) && !s[2].present.contains(1));
        assert_eq!(s[3].restart, ObserverSet::EMPTY.with(1));
        assert_eq!(s[3].present, ObserverSet::ALL);
        assert_eq!(a.lost(), 0);
    }

    #[test]
    fn the_end_is_reached_when_every_live_stream_ends() {
        let mut a = Aligner::new(0, false, 0);
        for j in 0..4 {
            a.receive(j, [res(0, 0.0), end(1)], 0);
        }
        assert!(matches!(a.pop(), Next::Sample(_)));
        assert_eq!(a.pop(), Next::End);
    }

    #[test]
    fn a_resume_takes_over_at_the_first_sample_all_histories_hold() {
        let mut a = Aligner::new(100, true, 0);
        // Histories reach back to different samples, some below the saved position.
        deliver(
            &mut a,
            &[
                &[98, 99, 100, 101, 102],
                &[101, 102],
                &[99, 100, 101, 102],
                &[],
            ],
            0,
        );
        assert_eq!(
            a.resume(10 * MS, DEADLINE),
            Resume::Waiting,
            "observer 4 has nothing"
        );
        assert_eq!(a.pop(), Next::Wait, "no decision before the resume");
        deliver(&mut a, &[&[], &[], &[], &[100, 101, 102]], 20 * MS);
        assert_eq!(
            a.resume(20 * MS, DEADLINE),
            Resume::At { seq: 101, lost: 1 }
        );
        assert_eq!(a.resume(20 * MS, DEADLINE), Resume::Done);
        let s = drain(&mut a);
        assert_eq!(s.iter().map(|s| s.seq).collect::<Vec<_>>(), [101, 102]);
        assert_eq!(a.lost(), 1);
    }

    #[test]
    fn a_resume_with_a_silent_observer_goes_on_after_the_deadline() {
        let mut a = Aligner::new(5, true, 0);
        deliver(&mut a, &[&[5, 6], &[5, 6], &[5, 6], &[]], 0);
        assert_eq!(a.resume(DEADLINE, DEADLINE), Resume::Waiting);
        assert_eq!(
            a.resume(DEADLINE + 1, DEADLINE),
            Resume::At { seq: 5, lost: 0 }
        );
    }

    #[test]
    fn the_feed_is_quiet_only_once_data_came_and_every_queue_drained() {
        let mut a = Aligner::new(0, false, 0);
        assert_eq!(a.quiet_ns(10 * MS), None, "no data yet");
        deliver(&mut a, &[&[0], &[0], &[0], &[]], 10 * MS);
        assert_eq!(a.quiet_ns(50 * MS), None, "residuals are waiting");
        a.receive(3, [res(0, 0.0)], 20 * MS);
        drain(&mut a);
        assert_eq!(a.quiet_ns(70 * MS), Some(50 * MS));
    }
}
