//! A frame held until its release, so that it goes out in one go.

/// The samples of one frame, held until their common release time. A DAQ that sends
/// blocks delivers each block whole: the replay computes a frame, then publishes it back
/// to back, as the bus's floor does, instead of computing each sample between the
/// publishes of a frame the pipeline already works on.
#[derive(Debug, Clone)]
pub struct FrameHold<T> {
    release_ns: u64,
    held: Vec<T>,
}

impl<T> Default for FrameHold<T> {
    fn default() -> Self {
        Self {
            release_ns: 0,
            held: Vec::new(),
        }
    }
}

/// A complete frame: its release time [ns of CLOCK_MONOTONIC] and its samples in order.
pub type Released<T> = (u64, Vec<T>);

impl<T> FrameHold<T> {
    /// Holds `item`, released at `release_ns` (non-decreasing). When it opens a new
    /// frame, returns the frame before it, complete.
    pub fn push(&mut self, release_ns: u64, item: T) -> Option<Released<T>> {
        let done = if !self.held.is_empty() && release_ns != self.release_ns {
            self.take()
        } else {
            None
        };
        self.release_ns = release_ns;
        self.held.push(item);
        done
    }

    /// The frame held so far (at the end of the feed), if any.
    pub fn take(&mut self) -> Option<Released<T>> {
        if self.held.is_empty() {
            None
        } else {
            Some((self.release_ns, std::mem::take(&mut self.held)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_is_given_whole_when_the_next_one_opens_and_the_last_at_the_end() {
        let mut h = FrameHold::default();
        assert_eq!(h.take(), None);
        assert_eq!(h.push(10, 'a'), None);
        assert_eq!(h.push(10, 'b'), None);
        assert_eq!(h.push(20, 'c'), Some((10, vec!['a', 'b'])));
        assert_eq!(h.push(30, 'd'), Some((20, vec!['c'])));
        assert_eq!(h.push(30, 'e'), None);
        assert_eq!(h.take(), Some((30, vec!['d', 'e'])));
        assert_eq!(h.take(), None);
        // After the end, a new feed starts afresh.
        assert_eq!(h.push(40, 'f'), None);
        assert_eq!(h.take(), Some((40, vec!['f'])));
    }
}
