//! The receiver's per-stream state: which batches were delivered (for dedup) and which were
//! acknowledged (to tell a reconnecting sender what it may drop).

use super::BatchId;
use crate::transition::BatchHeader;
use std::collections::HashMap;

/// What to do with an arriving batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// The next batch of its stream: deliver it.
    Deliver,
    /// Already delivered (a resend): drop it.
    Duplicate,
    /// A later batch than the next expected one (an earlier one was lost): drop it; the sender
    /// resends from its oldest unacknowledged batch after a reconnect.
    Gap {
        /// The seq the stream expects next.
        expected: u64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    epoch: u64,
    delivered_through: u64,
    acked_through: u64,
}

/// Dedup and ack state per actor (only the newest epoch of each actor is kept).
#[derive(Debug, Default)]
pub struct ReceiveLedger {
    streams: HashMap<u32, Stream>,
    /// What a restarted receiver stored before, per `(actor, epoch)`: the seq through which a
    /// stream of that epoch starts once it arrives. Several epochs of one actor may be here (an
    /// actor that restarted before the receiver did); only the live one will arrive.
    restored: HashMap<(u32, u64), u64>,
    duplicates: u64,
    gaps: u64,
}

impl ReceiveLedger {
    /// An empty ledger.
    pub fn new() -> Self {
        Self::default()
    }

    /// Decide on an arriving batch (and record it as delivered when it is the next one).
    ///
    /// The first batch seen of a stream (a new actor, a new epoch, or any stream after the
    /// receiver restarted) starts it wherever its seq is: the sender resends from its oldest
    /// unacknowledged batch, and everything before that was acknowledged by an earlier receiver.
    /// A stream that was [restored](Self::restore) starts no earlier than where the stored
    /// batches end, so a resend of one of them is a duplicate.
    pub fn admit(&mut self, header: &BatchHeader) -> Admission {
        let epoch = header.sender_epoch;
        let stored_before = self.restored.get(&(header.actor_id, epoch)).copied();
        let start = header.seq.saturating_sub(1).max(stored_before.unwrap_or(0));
        let fresh = Stream {
            epoch,
            delivered_through: start,
            acked_through: start,
        };
        let s = self.streams.entry(header.actor_id).or_insert(fresh);
        if s.epoch != epoch {
            *s = fresh;
        }
        let expected = s.delivered_through + 1;
        let admission = match header.seq {
            seq if seq == expected => {
                s.delivered_through = seq;
                Admission::Deliver
            }
            seq if seq < expected => Admission::Duplicate,
            _ => Admission::Gap { expected },
        };
        match admission {
            Admission::Duplicate => self.duplicates += 1,
            Admission::Gap { .. } => self.gaps += 1,
            Admission::Deliver => {}
        }
        admission
    }

    /// Record an ack of `id` (cumulative). Returns the stream's new acked-through seq, or `None`
    /// for an ack of an older epoch (that actor restarted; nothing to tell it).
    /// Acks beyond what was delivered are clamped to the delivered seq.
    pub fn ack(&mut self, id: BatchId) -> Option<u64> {
        let s = self
            .streams
            .get_mut(&id.actor_id)
            .filter(|s| s.epoch == id.sender_epoch)?;
        s.acked_through = s.acked_through.max(id.seq.min(s.delivered_through));
        Some(s.acked_through)
    }

    /// A restarted receiver's memory of what it stored before (the learner's checkpoint and
    /// ingest log): batches of `id`'s stream through `id.seq` count as delivered and
    /// acknowledged, so a resend of them is a duplicate and a reconnecting sender drops them from
    /// its window. Restore every epoch stored; the one that arrives is the live one.
    pub fn restore(&mut self, id: BatchId) {
        let through = self
            .restored
            .entry((id.actor_id, id.sender_epoch))
            .or_default();
        *through = (*through).max(id.seq);
    }

    /// Acked-through seq of a stream (0 for an unknown stream or a new epoch).
    pub fn acked_through(&self, actor_id: u32, epoch: u64) -> u64 {
        self.live_or_restored(actor_id, epoch, |s| s.acked_through)
    }

    /// Delivered-through seq of a stream (0 for an unknown stream or a new epoch).
    pub fn delivered_through(&self, actor_id: u32, epoch: u64) -> u64 {
        self.live_or_restored(actor_id, epoch, |s| s.delivered_through)
    }

    fn live_or_restored(&self, actor_id: u32, epoch: u64, seq: fn(&Stream) -> u64) -> u64 {
        match self.streams.get(&actor_id).filter(|s| s.epoch == epoch) {
            Some(s) => seq(s),
            None => self.restored.get(&(actor_id, epoch)).copied().unwrap_or(0),
        }
    }

    /// Batches dropped as duplicates so far.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }

    /// Batches dropped as out-of-order gaps so far.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transition::BatchDims;

    fn header(actor_id: u32, sender_epoch: u64, seq: u64) -> BatchHeader {
        BatchHeader {
            actor_id,
            sender_epoch,
            seq,
            dims: BatchDims {
                num_factors: 2,
                num_vars: 2,
                num_tasks: 1,
            },
        }
    }

    #[test]
    fn a_restored_stream_treats_resends_of_stored_batches_as_duplicates() {
        let mut l = ReceiveLedger::new();
        // A restarted learner's log held actor 4's batches through seq 12 (epoch 9).
        l.restore(BatchId {
            actor_id: 4,
            sender_epoch: 9,
            seq: 12,
        });
        assert_eq!(
            l.acked_through(4, 9),
            12,
            "a reconnecting sender drops 1..=12"
        );
        // The sender resends from its oldest batch whose ack it never saw.
        assert_eq!(l.admit(&header(4, 9, 11)), Admission::Duplicate);
        assert_eq!(l.admit(&header(4, 9, 12)), Admission::Duplicate);
        assert_eq!(l.admit(&header(4, 9, 13)), Admission::Deliver);
        // A restarted actor (new epoch) starts fresh.
        assert_eq!(l.admit(&header(4, 10, 1)), Admission::Deliver);
    }

    #[test]
    fn of_several_restored_epochs_of_one_actor_the_one_that_arrives_is_resumed() {
        let mut l = ReceiveLedger::new();
        // Actor 2 restarted once before the receiver did: both of its processes were stored.
        // The live one (epoch 6, through seq 30) is restored first here, the dead one after it.
        for (epoch, seq) in [(6, 30), (5, 40)] {
            l.restore(BatchId {
                actor_id: 2,
                sender_epoch: epoch,
                seq,
            });
        }
        assert_eq!((l.acked_through(2, 6), l.acked_through(2, 5)), (30, 40));
        assert_eq!(l.acked_through(2, 7), 0, "an epoch never stored");
        // The live process resends what it never saw acknowledged, then goes on.
        assert_eq!(l.admit(&header(2, 6, 29)), Admission::Duplicate);
        assert_eq!(l.admit(&header(2, 6, 30)), Admission::Duplicate);
        assert_eq!(l.admit(&header(2, 6, 31)), Admission::Deliver);
        assert_eq!(l.delivered_through(2, 6), 31);
        // Restoring twice keeps the higher seq.
        l.restore(BatchId {
            actor_id: 3,
            sender_epoch: 1,
            seq: 9,
        });
        l.restore(BatchId {
            actor_id: 3,
            sender_epoch: 1,
            seq: 4,
        });
        assert_eq!(l.admit(&header(3, 1, 9)), Admission::Duplicate);
    }

    #[test]
    fn duplicates_and_gaps_are_dropped_and_new_epochs_restart() {
        let mut l = ReceiveLedger::new();
        assert_eq!(l.admit(&header(1, 7, 1)), Admission::Deliver);
        assert_eq!(l.admit(&header(1, 7, 1)), Admission::Duplicate);
        assert_eq!(l.admit(&header(1, 7, 3)), Admission::Gap { expected: 2 });
        assert_eq!(
            l.admit(&header(2, 7, 1)),
            Admission::Deliver,
            "streams are per actor"
        );
        assert_eq!(l.admit(&header(1, 7, 2)), Admission::Deliver);
        assert_eq!((l.duplicates(), l.gaps()), (1, 1));
        assert_eq!(
            l.ack(BatchId {
                actor_id: 1,
                sender_epoch: 7,
                seq: 9
            }),
            Some(2),
            "clamped to delivered"
        );
        assert_eq!(
            l.ack(BatchId {
                actor_id: 1,
                sender_epoch: 6,
                seq: 1
            }),
            None,
            "stale epoch"
        );
        assert_eq!(
            l.admit(&header(1, 8, 1)),
            Admission::Deliver,
            "restarted actor"
        );
        assert_eq!(l.acked_through(1, 8), 0);
        assert_eq!(l.admit(&header(1, 8, 1)), Admission::Duplicate);
        // A receiver that restarted meets a stream mid-way: it starts at the first seq it sees.
        let mut fresh = ReceiveLedger::new();
        assert_eq!(fresh.admit(&header(3, 1, 6)), Admission::Deliver);
        assert_eq!(
            fresh.admit(&header(3, 1, 8)),
            Admission::Gap { expected: 7 }
        );
        assert_eq!(fresh.acked_through(3, 1), 5);
    }
}
