//! Causal moving average of |r| (MODEL.md 6), O(1) per sample and free of drift.

/// Mean of the last `window` values (of all values while fewer have arrived:
/// M_k = min(M, k + 1)).
///
/// A plain running sum (add the new value, subtract the oldest) accumulates rounding
/// error without bound: after a large transient it can stay off, or go negative, for
/// ever. Here the window is split at the ring buffer's seam into `fresh` (values
/// written this lap, only ever added) and `old_tail` (the rest of the previous lap,
/// only ever subtracted from). At each wrap `old_tail` is replaced by the freshly
/// accumulated sum, so subtraction error lives at most one window long.
#[derive(Debug, Clone, PartialEq)]
pub struct MovingAverage {
    buf: Vec<f64>,
    window: usize,
    pos: usize,
    fresh: f64,
    old_tail: f64,
}

impl MovingAverage {
    /// `window` >= 1 samples; the buffer is allocated here once.
    pub fn new(window: usize) -> Self {
        let window = window.max(1);
        Self {
            buf: Vec::with_capacity(window),
            window,
            pos: 0,
            fresh: 0.0,
            old_tail: 0.0,
        }
    }

    pub fn window(&self) -> usize {
        self.window
    }

    /// Number of values in the current window, M_k.
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    /// True once a whole window has been seen.
    pub fn is_full(&self) -> bool {
        self.buf.len() == self.window
    }

    pub fn reset(&mut self) {
        self.buf.clear();
        self.pos = 0;
        self.fresh = 0.0;
        self.old_tail = 0.0;
    }

    /// Mean of the current window (0 when empty), without adding a value.
    pub fn mean(&self) -> f64 {
        if self.buf.is_empty() {
            0.0
        } else {
            (self.fresh + self.old_tail) / self.buf.len() as f64
        }
    }

    /// Adds a value, returns the mean of the window including it.
    #[inline]
    pub fn push(&mut self, x: f64) -> f64 {
        if self.buf.len() < self.window {
            self.buf.push(x);
            self.fresh += x;
            let n = self.buf.len();
            if n == self.window {
                self.old_tail = self.fresh;
                self.fresh = 0.0;
                return self.old_tail / n as f64;
            }
            return self.fresh / n as f64;
        }
        self.old_tail -= self.buf[self.pos];
        self.buf[self.pos] = x;
        self.fresh += x;
        self.pos += 1;
        if self.pos == self.window {
            self.pos = 0;
            self.old_tail = self.fresh;
            self.fresh = 0.0;
        }
        (self.fresh + self.old_tail) / self.window as f64
    }
}
