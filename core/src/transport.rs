//! The transport trait: one interface for in-process, iceoryx2 and gRPC shipping of
//! [`TransitionBatch`]es from actors to the learner (`shared/spec/skild.md` §4, design.md
//! "The path of a transition").
//!
//! Delivery contract, the same for every implementation:
//! - **Sequenced.** A sender stamps each batch with `seq` = 1, 2, … within its
//!   `(actor_id, sender_epoch)` stream. A restarted actor picks a new epoch.
//! - **Bounded.** At most `window` batches are unacknowledged; `try_send` then returns
//!   [`TrySendError::Full`] and `send` blocks. Memory never grows past the window.
//! - **Acked.** The learner calls [`TransitionReceiver::ack`] after storing a batch; an ack is
//!   cumulative (it acknowledges every earlier seq of that stream) and releases the sender's buffer.
//! - **Resent.** After a reconnect the sender resends exactly its unacknowledged batches, in order.
//! - **Idempotent.** The receiver delivers each `(actor, epoch, seq)` at most once: duplicates
//!   (resends of batches already delivered) and out-of-order gaps are dropped.
//!
//! # Layout
//! - [`window`]: the sender's bounded buffer of unacknowledged batches.
//! - [`ledger`]: the receiver's per-stream dedup and ack state.
//! - [`in_process`]: the bounded in-process channel (`skild train --local`, tests).
//! - [`blocking_send`]: the one blocking send loop (backpressure, reconnect, resend).

pub mod blocking_send;
pub mod in_process;
pub mod ledger;
pub mod window;

pub use blocking_send::{send_blocking, SendPatience};
pub use in_process::{in_process, InProcessConnector, InProcessReceiver, InProcessSender};
pub use ledger::{Admission, ReceiveLedger};
pub use window::{AckProgress, SendWindow};

use crate::transition::{BatchError, BatchHeader, BatchView, TransitionBatch};
use std::time::Duration;

/// Identifies one batch: its stream and its place in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BatchId {
    /// Actor that sent it.
    pub actor_id: u32,
    /// Incarnation of that actor's sender.
    pub sender_epoch: u64,
    /// Sequence number in the stream (from 1).
    pub seq: u64,
}

impl BatchId {
    /// The id of a received batch.
    pub fn of(header: &BatchHeader) -> Self {
        BatchId {
            actor_id: header.actor_id,
            sender_epoch: header.sender_epoch,
            seq: header.seq,
        }
    }
}

/// Errors of every transport. Variants name the peer or the field that was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransportError {
    /// The other side is gone for good (receiver dropped, all senders dropped, server shut down).
    #[error("transport closed: {0}")]
    Closed(String),
    /// The link failed; a reconnect may fix it.
    #[error("transport link to {peer} failed: {why}")]
    Link { peer: String, why: String },
    /// A message that breaks the protocol (bad version, bad field).
    #[error("protocol error in field `{field}`: {why}")]
    Protocol { field: &'static str, why: String },
    /// A batch that does not decode.
    #[error("malformed batch: {0}")]
    Batch(#[from] BatchError),
    /// A wait that ran out (flush, connect).
    #[error("timed out after {0:?} waiting for {1}")]
    Timeout(Duration, &'static str),
    /// A batch too big for the transport's fixed payload capacity.
    #[error("batch of {bytes} bytes exceeds the payload capacity of {capacity} bytes")]
    TooLarge { bytes: usize, capacity: usize },
}

/// Why `try_send` did not take a batch. `Full` hands the batch back.
#[derive(Debug, thiserror::Error)]
pub enum TrySendError {
    /// The in-flight window (or the link's queue) is full: retry after acks arrive.
    #[error("send window full ({in_flight} unacknowledged batches)")]
    Full {
        /// The batch, returned unchanged.
        batch: Box<TransitionBatch>,
        /// Unacknowledged batches at the time.
        in_flight: usize,
    },
    /// The link to the receiver failed; the batch is handed back to send again after a
    /// [`TransitionSender::reconnect`] (the receiver may be restarting).
    #[error("link failed: {error}")]
    Link {
        /// The batch, returned unchanged.
        batch: Box<TransitionBatch>,
        /// What failed.
        error: TransportError,
    },
    /// The transport failed for good (closed, or a batch it can never carry).
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Settings of a sender.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SenderConfig {
    /// Most unacknowledged batches held (and in flight) at once.
    pub window: usize,
    /// A full window that sees no ack for this long triggers a reconnect + resend.
    pub ack_timeout: Duration,
    /// Sender incarnation stamped on every batch; [`SenderConfig::fresh_epoch`] by default.
    pub epoch: u64,
}

impl SenderConfig {
    /// An epoch unlikely to repeat across restarts of the same actor (time ⊕ pid).
    pub fn fresh_epoch() -> u64 {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        (nanos ^ ((std::process::id() as u64) << 40)) | 1
    }
}

impl Default for SenderConfig {
    fn default() -> Self {
        SenderConfig {
            window: 8,
            ack_timeout: Duration::from_secs(5),
            epoch: Self::fresh_epoch(),
        }
    }
}

/// Actor side of a transport.
pub trait TransitionSender: Send {
    /// Stamp the next seq on `batch`, keep it until acked, and ship it. Blocks while the window
    /// is full (processing acks; reconnecting after `ack_timeout` without progress); a broken
    /// link is reconnected for up to `ack_timeout` ([`send_blocking`]).
    fn send(&mut self, batch: TransitionBatch) -> Result<u64, TransportError> {
        let patience = SendPatience {
            outage: self.ack_timeout(),
            stop: &|| false,
        };
        let seq = send_blocking(self, batch, &patience)?;
        Ok(seq.expect("a send that is never stopped ships its batch or fails"))
    }
    /// Wait up to `wait` for acks (or room in the window) and take them in.
    fn wait_for_acks(&mut self, wait: Duration) -> Result<(), TransportError>;
    /// The highest acknowledged seq taken in so far.
    fn acked_through(&self) -> u64;
    /// How long a full window may see no ack before the link is taken to be stuck.
    fn ack_timeout(&self) -> Duration;
    /// As `send`, but returns [`TrySendError::Full`] instead of blocking.
    fn try_send(&mut self, batch: TransitionBatch) -> Result<u64, TrySendError>;
    /// Take in the acks that arrived; returns the highest acknowledged seq.
    fn poll_acks(&mut self) -> Result<u64, TransportError>;
    /// Batches sent and not yet acknowledged.
    fn in_flight(&self) -> usize;
    /// Re-establish the link and resend every unacknowledged batch in order; returns how many.
    fn reconnect(&mut self) -> Result<usize, TransportError>;
    /// Block until every sent batch is acknowledged.
    fn flush(&mut self, timeout: Duration) -> Result<(), TransportError>;
}

/// Learner side of a transport (one receiver, many senders).
pub trait TransitionReceiver: Send {
    /// The next new batch; blocks. `Closed` once no sender can send any more.
    fn recv(&mut self) -> Result<TransitionBatch, TransportError>;
    /// The next new batch, waiting at most `timeout`.
    fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<TransitionBatch>, TransportError>;
    /// The next new batch if one is waiting.
    fn try_recv(&mut self) -> Result<Option<TransitionBatch>, TransportError>;
    /// As [`Self::try_recv`], but hands the batch to `store` where it lies: a transport that can
    /// (iceoryx2) lends its own buffer, so the learner stores straight from shared memory. The
    /// caller still acks it. The default copies it out with `try_recv`.
    fn try_recv_with<R>(
        &mut self,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, TransportError>
    where
        Self: Sized,
    {
        Ok(self.try_recv()?.map(|b| store(b.as_view())))
    }
    /// As [`Self::recv_timeout`], handing the batch to `store` like [`Self::try_recv_with`].
    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, TransportError>
    where
        Self: Sized,
    {
        Ok(self.recv_timeout(timeout)?.map(|b| store(b.as_view())))
    }
    /// Acknowledge `id` and every earlier batch of its stream (call after storing them).
    fn ack(&mut self, id: BatchId) -> Result<(), TransportError>;
}
