//! The one blocking send of every transport: ship a batch, waiting while the window is full
//! (backpressure); a full window that sees no ack for `ack_timeout` reconnects and resends, and
//! a broken link is reconnected with backoff until an outage budget runs out. The senders'
//! [`TransitionSender::send`] and the actor process's send loop are this function with
//! different patience.

use super::{AckProgress, TransitionSender, TransportError, TrySendError};
use crate::transition::TransitionBatch;
use std::time::{Duration, Instant};

/// Longest wait for acks before a full window is looked at again.
const ACK_WAIT: Duration = Duration::from_millis(20);
/// First pause between reconnect tries; it doubles up to [`MAX_RECONNECT_PAUSE`].
const FIRST_RECONNECT_PAUSE: Duration = Duration::from_millis(100);
const MAX_RECONNECT_PAUSE: Duration = Duration::from_secs(2);

/// How long a blocking send keeps trying.
#[derive(Clone, Copy)]
pub struct SendPatience<'a> {
    /// A broken link is reconnected for this long before its error is returned.
    pub outage: Duration,
    /// Asked while waiting: true abandons the batch (the send returns `Ok(None)`).
    pub stop: &'a dyn Fn() -> bool,
}

/// Ship `batch` through `sender`: its seq, or `None` when `patience.stop` said so first.
pub fn send_blocking<S: TransitionSender + ?Sized>(
    sender: &mut S,
    mut batch: TransitionBatch,
    patience: &SendPatience<'_>,
) -> Result<Option<u64>, TransportError> {
    let ack_timeout = sender.ack_timeout();
    let mut progress = AckProgress::new(sender.acked_through());
    loop {
        let broken = match sender.try_send(batch) {
            Ok(seq) => return Ok(Some(seq)),
            Err(TrySendError::Transport(e)) => return Err(e),
            Err(TrySendError::Link { batch: back, error }) => {
                batch = *back;
                Some(error)
            }
            Err(TrySendError::Full { batch: back, .. }) => {
                batch = *back;
                if (patience.stop)() {
                    return Ok(None);
                }
                match sender.wait_for_acks(ACK_WAIT) {
                    Err(e) => Some(e),
                    // Full and silent: assume the link is stuck, resend on a fresh one.
                    Ok(()) if progress.stalled(sender.acked_through(), ack_timeout) => {
                        progress.restart();
                        sender.reconnect().err()
                    }
                    Ok(()) => None,
                }
            }
        };
        if let Some(error) = broken {
            if !reconnect_until_back(sender, patience, error)? {
                return Ok(None);
            }
            progress.restart();
        }
    }
}

/// Reconnect with backoff until the receiver answers (true, the unacknowledged batches resent),
/// `patience.stop` is set (false) or the outage budget passes (the last error). Only a broken
/// link or a timeout is retried: a refused batch or a closed transport is returned at once.
fn reconnect_until_back<S: TransitionSender + ?Sized>(
    sender: &mut S,
    patience: &SendPatience<'_>,
    first_error: TransportError,
) -> Result<bool, TransportError> {
    if !matches!(
        first_error,
        TransportError::Link { .. } | TransportError::Timeout(..)
    ) {
        return Err(first_error);
    }
    tracing::warn!(error = %first_error, "link to the learner failed; reconnecting");
    let started = Instant::now();
    let mut pause = FIRST_RECONNECT_PAUSE;
    let mut last = first_error;
    while started.elapsed() < patience.outage {
        if (patience.stop)() {
            return Ok(false);
        }
        match sender.reconnect() {
            Ok(resent) => {
                tracing::info!(
                    resent,
                    "reconnected to the learner; resent what it had not acknowledged"
                );
                return Ok(true);
            }
            Err(e) => last = e,
        }
        std::thread::sleep(pause);
        pause = (pause * 2).min(MAX_RECONNECT_PAUSE);
    }
    Err(last)
}
