//! The sender's bounded buffer of unacknowledged batches (the in-flight window): what makes
//! "acked, resent after reconnect, memory bounded" hold for every transport.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// At most `capacity` items keyed by consecutive sequence numbers, released by cumulative acks.
/// `T` is whatever form the transport resends (a batch, an `Arc` of one, an encoded message).
#[derive(Debug)]
pub struct SendWindow<T> {
    capacity: usize,
    next_seq: u64,
    acked_through: u64,
    pending: VecDeque<(u64, T)>,
}

impl<T> SendWindow<T> {
    /// An empty window holding at most `capacity` (≥ 1) unacknowledged items; seqs start at 1.
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        SendWindow {
            capacity,
            next_seq: 1,
            acked_through: 0,
            pending: VecDeque::with_capacity(capacity),
        }
    }

    /// Room for another item?
    pub fn has_room(&self) -> bool {
        self.pending.len() < self.capacity
    }

    /// The seq the next pushed item gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Keep `item` under the next seq; `None` (item handed back) when full.
    pub fn push(&mut self, item: T) -> Result<u64, T> {
        if !self.has_room() {
            return Err(item);
        }
        let seq = self.next_seq;
        self.pending.push_back((seq, item));
        self.next_seq += 1;
        Ok(seq)
    }

    /// Release every item with seq ≤ `through`; returns how many were released.
    /// Acks for seqs never sent are clamped (a confused peer cannot release the future).
    pub fn ack(&mut self, through: u64) -> usize {
        let through = through.min(self.next_seq - 1);
        if through <= self.acked_through {
            return 0;
        }
        self.acked_through = through;
        let mut released = 0;
        while self.pending.front().is_some_and(|(s, _)| *s <= through) {
            self.pending.pop_front();
            released += 1;
        }
        released
    }

    /// Highest acknowledged seq (0 = none).
    pub fn acked_through(&self) -> u64 {
        self.acked_through
    }

    /// Unacknowledged items.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Nothing unacknowledged?
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// Most unacknowledged items.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The unacknowledged items in seq order (what a reconnect resends).
    pub fn unacked(&self) -> impl Iterator<Item = (u64, &T)> {
        self.pending.iter().map(|(s, t)| (*s, t))
    }
}

/// When a sender last saw its acks advance: how a blocking `send` tells a receiver that is only
/// slow from a stream that is stuck (then the sender reconnects and resends).
#[derive(Debug, Clone, Copy)]
pub struct AckProgress {
    acked_through: u64,
    since: Instant,
}

impl AckProgress {
    /// Start watching from the window's current `acked_through`.
    pub fn new(acked_through: u64) -> Self {
        AckProgress {
            acked_through,
            since: Instant::now(),
        }
    }

    /// Note the window's `acked_through`; true when it has not advanced for `timeout`.
    pub fn stalled(&mut self, acked_through: u64, timeout: Duration) -> bool {
        if acked_through > self.acked_through {
            self.acked_through = acked_through;
            self.since = Instant::now();
            false
        } else {
            self.since.elapsed() >= timeout
        }
    }

    /// Time since the acks last advanced (or since [`AckProgress::restart`]).
    pub fn since_progress(&self) -> Duration {
        self.since.elapsed()
    }

    /// Start the clock again (after a reconnect).
    pub fn restart(&mut self) {
        self.since = Instant::now();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_window_refuses_and_acks_release_in_order() {
        let mut w = SendWindow::new(3);
        assert_eq!(
            (w.push('a'), w.push('b'), w.push('c')),
            (Ok(1), Ok(2), Ok(3))
        );
        assert_eq!(w.push('d'), Err('d'));
        assert_eq!(w.len(), 3);
        assert_eq!(w.ack(2), 2);
        assert_eq!(w.unacked().collect::<Vec<_>>(), vec![(3, &'c')]);
        assert_eq!(w.ack(1), 0, "stale ack releases nothing");
        assert_eq!(w.push('d'), Ok(4));
        assert_eq!(w.ack(99), 2, "ack beyond the last sent seq is clamped");
        assert_eq!(w.acked_through(), 4);
        assert!(w.is_empty());
    }

    #[test]
    fn progress_stalls_only_when_acks_stop_advancing_for_the_timeout() {
        let mut p = AckProgress::new(0);
        assert!(!p.stalled(0, Duration::from_secs(60)));
        assert!(
            p.stalled(0, Duration::ZERO),
            "no ack advanced: stalled at once"
        );
        assert!(
            !p.stalled(1, Duration::ZERO),
            "an advancing ack restarts the clock"
        );
        assert!(p.stalled(1, Duration::ZERO));
        p.restart();
        assert!(!p.stalled(1, Duration::from_secs(60)));
    }
}
