//! The in-process transport: a bounded queue between threads of one process, used by
//! `skild train --local` and by tests. Same contract as the network transports (module doc of
//! [`crate::transport`]): a reconnect drops what was queued on the old link and resends the
//! unacknowledged batches.

use super::{
    Admission, BatchId, ReceiveLedger, SendWindow, SenderConfig, TransitionReceiver,
    TransitionSender, TransportError, TrySendError,
};
use crate::transition::{BatchView, TransitionBatch};
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

#[derive(Debug)]
struct State {
    /// Batches on the link, oldest first (shared with the sender's window, so no copy here).
    queue: VecDeque<Arc<TransitionBatch>>,
    capacity: usize,
    /// Acked-through seq per (actor, epoch), written by the receiver, read by senders.
    acked: HashMap<(u32, u64), u64>,
    senders: usize,
    receiver_alive: bool,
}

#[derive(Debug)]
struct Shared {
    state: Mutex<State>,
    batch_ready: Condvar,
    ack_ready: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panicking peer thread must not take the transport down with it.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Makes senders for one [`InProcessReceiver`]. Cheap to clone.
#[derive(Debug, Clone)]
pub struct InProcessConnector {
    shared: Arc<Shared>,
}

/// A bounded in-process link: at most `queue_capacity` batches queued between all senders and
/// the receiver (each sender is further bounded by its own window).
pub fn in_process(queue_capacity: usize) -> (InProcessConnector, InProcessReceiver) {
    let state = State {
        queue: VecDeque::new(),
        capacity: queue_capacity.max(1),
        acked: HashMap::new(),
        senders: 0,
        receiver_alive: true,
    };
    let shared = Arc::new(Shared {
        state: Mutex::new(state),
        batch_ready: Condvar::new(),
        ack_ready: Condvar::new(),
    });
    (
        InProcessConnector {
            shared: shared.clone(),
        },
        InProcessReceiver {
            shared,
            ledger: ReceiveLedger::new(),
        },
    )
}

impl InProcessConnector {
    /// A sender for actor `actor_id`.
    pub fn sender(&self, actor_id: u32, config: SenderConfig) -> InProcessSender {
        self.shared.lock().senders += 1;
        InProcessSender {
            shared: self.shared.clone(),
            actor_id,
            config,
            window: SendWindow::new(config.window),
            resent: 0,
        }
    }
}

/// Actor side of the in-process transport.
#[derive(Debug)]
pub struct InProcessSender {
    shared: Arc<Shared>,
    actor_id: u32,
    config: SenderConfig,
    window: SendWindow<Arc<TransitionBatch>>,
    resent: u64,
}

impl InProcessSender {
    /// Batches resent by reconnects so far.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    fn take_acks(&mut self, state: &State) {
        if let Some(&through) = state.acked.get(&(self.actor_id, self.config.epoch)) {
            self.window.ack(through);
        }
    }
}

impl TransitionSender for InProcessSender {
    fn try_send(&mut self, mut batch: TransitionBatch) -> Result<u64, TrySendError> {
        let shared = self.shared.clone();
        let mut state = shared.lock();
        if !state.receiver_alive {
            return Err(TransportError::Closed("in-process receiver dropped".into()).into());
        }
        self.take_acks(&state);
        if !self.window.has_room() || state.queue.len() >= state.capacity {
            return Err(TrySendError::Full {
                batch: Box::new(batch),
                in_flight: self.window.len(),
            });
        }
        let header = batch.header_mut();
        header.actor_id = self.actor_id;
        header.sender_epoch = self.config.epoch;
        header.seq = self.window.next_seq();
        let batch = Arc::new(batch);
        let seq = self
            .window
            .push(batch.clone())
            .map_err(|_| TransportError::Closed("window".into()))?;
        state.queue.push_back(batch);
        shared.batch_ready.notify_one();
        Ok(seq)
    }

    /// Full window or full queue: either way the next ack (or `wait`) ends the wait.
    fn wait_for_acks(&mut self, wait: Duration) -> Result<(), TransportError> {
        let shared = self.shared.clone();
        let state = shared.lock();
        let (state, _) = shared
            .ack_ready
            .wait_timeout(state, wait)
            .unwrap_or_else(|e| e.into_inner());
        self.take_acks(&state);
        Ok(())
    }

    fn acked_through(&self) -> u64 {
        self.window.acked_through()
    }

    fn ack_timeout(&self) -> Duration {
        self.config.ack_timeout
    }

    fn poll_acks(&mut self) -> Result<u64, TransportError> {
        let shared = self.shared.clone();
        let state = shared.lock();
        self.take_acks(&state);
        Ok(self.window.acked_through())
    }

    fn in_flight(&self) -> usize {
        self.window.len()
    }

    fn reconnect(&mut self) -> Result<usize, TransportError> {
        let shared = self.shared.clone();
        let mut state = shared.lock();
        if !state.receiver_alive {
            return Err(TransportError::Closed("in-process receiver dropped".into()));
        }
        // The old link's queued batches are lost with it; the receiver learns nothing of them.
        let (actor, epoch) = (self.actor_id, self.config.epoch);
        state
            .queue
            .retain(|b| !(b.header().actor_id == actor && b.header().sender_epoch == epoch));
        self.take_acks(&state);
        let mut n = 0;
        for (_, batch) in self.window.unacked() {
            state.queue.push_back(batch.clone());
            n += 1;
        }
        self.resent += n as u64;
        shared.batch_ready.notify_one();
        Ok(n)
    }

    fn flush(&mut self, timeout: Duration) -> Result<(), TransportError> {
        let deadline = Instant::now() + timeout;
        let shared = self.shared.clone();
        let mut state = shared.lock();
        loop {
            self.take_acks(&state);
            if self.window.is_empty() {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(TransportError::Timeout(timeout, "acks of every sent batch"));
            }
            state = shared
                .ack_ready
                .wait_timeout(state, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

impl Drop for InProcessSender {
    fn drop(&mut self) {
        self.shared.lock().senders -= 1;
        self.shared.batch_ready.notify_all();
    }
}

/// Learner side of the in-process transport.
#[derive(Debug)]
pub struct InProcessReceiver {
    shared: Arc<Shared>,
    ledger: ReceiveLedger,
}

impl InProcessReceiver {
    /// The dedup/ack ledger (duplicate and gap counts for stats).
    pub fn ledger(&self) -> &ReceiveLedger {
        &self.ledger
    }

    /// Pop until a new batch or an empty queue (still shared with its sender's window).
    fn pop_new(&mut self, state: &mut State) -> Option<Arc<TransitionBatch>> {
        while let Some(batch) = state.queue.pop_front() {
            if self.ledger.admit(batch.header()) == Admission::Deliver {
                return Some(batch);
            }
        }
        None
    }

    fn wait(
        &mut self,
        deadline: Option<Instant>,
    ) -> Result<Option<Arc<TransitionBatch>>, TransportError> {
        let shared = self.shared.clone();
        let mut state = shared.lock();
        loop {
            if let Some(batch) = self.pop_new(&mut state) {
                return Ok(Some(batch));
            }
            if state.senders == 0 {
                return Err(TransportError::Closed(
                    "every in-process sender dropped".into(),
                ));
            }
            let wait = match deadline {
                Some(d) => match d.checked_duration_since(Instant::now()) {
                    Some(w) if !w.is_zero() => w,
                    _ => return Ok(None),
                },
                None => Duration::from_secs(1),
            };
            state = shared
                .batch_ready
                .wait_timeout(state, wait)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

impl TransitionReceiver for InProcessReceiver {
    fn recv(&mut self) -> Result<TransitionBatch, TransportError> {
        loop {
            if let Some(b) = self.wait(None)? {
                return Ok(Arc::unwrap_or_clone(b));
            }
        }
    }

    fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<TransitionBatch>, TransportError> {
        Ok(self
            .wait(Some(Instant::now() + timeout))?
            .map(Arc::unwrap_or_clone))
    }

    fn try_recv(&mut self) -> Result<Option<TransitionBatch>, TransportError> {
        let shared = self.shared.clone();
        let mut state = shared.lock();
        Ok(self.pop_new(&mut state).map(Arc::unwrap_or_clone))
    }

    /// Lends the batch its sender's window still holds: no copy (and no lock while storing).
    fn try_recv_with<R>(
        &mut self,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, TransportError> {
        let shared = self.shared.clone();
        let batch = self.pop_new(&mut shared.lock());
        Ok(batch.map(|b| store(b.as_view())))
    }

    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, TransportError> {
        let batch = self.wait(Some(Instant::now() + timeout))?;
        Ok(batch.map(|b| store(b.as_view())))
    }

    fn ack(&mut self, id: BatchId) -> Result<(), TransportError> {
        if let Some(through) = self.ledger.ack(id) {
            self.shared
                .lock()
                .acked
                .insert((id.actor_id, id.sender_epoch), through);
            self.shared.ack_ready.notify_all();
        }
        Ok(())
    }
}

impl Drop for InProcessReceiver {
    fn drop(&mut self) {
        let mut state = self.shared.lock();
        state.receiver_alive = false;
        state.queue.clear();
        self.shared.ack_ready.notify_all();
    }
}

#[cfg(test)]
#[path = "in_process_tests.rs"]
mod tests;
