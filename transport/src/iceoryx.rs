//! Same-host transport over iceoryx2 shared memory (publish–subscribe).
//!
//! Services, named for what they carry (`<run>` = the run name):
//! - `skild/transitions/<run>`: payload `[u8]` = the batch columns concatenated
//!   (`TransitionBatch::write_concatenated`), user header [`ShmBatchHeader`] (`#[repr(C)]`).
//!   Each sample is self-contained and at most `payload_capacity` bytes; the publisher writes the
//!   columns straight into its shared-memory sample (one copy), the subscriber decodes from it.
//! - `skild/transitions/<run>/acks`: payload [`ShmAck`] (`#[repr(C)]`), learner → actors:
//!   cumulative acks, also the answer to a hello (a header-only sample with `kind = HELLO`).
//!
//! Every subscriber buffer holds `max_window` (+ 2 for hellos) samples and senders keep at most
//! `max_window` unacknowledged batches, so a sample is never overwritten (`safe_overflow` is off for data;
//! acks are cumulative, so the ack service may overwrite old ones).
//! Waiting is by polling: a short spin, then yields (a few ms), then sleeps of 100 µs.

use iceoryx2::prelude::*;
use skild_core::transition::{BatchDims, BatchHeader, BatchView, TransitionBatch};
use skild_core::transport::{
    Admission, BatchId, ReceiveLedger, SendWindow, SenderConfig, TransitionReceiver,
    TransitionSender, TransportError, TrySendError,
};
use skild_proto::PROTOCOL_VERSION;
use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

type Ipc = ipc_threadsafe::Service;

/// Subscriber buffer slots beyond the window, for hellos (a hello is a sample too).
const HELLO_SLOTS: usize = 2;
type DataPublisher = iceoryx2::port::publisher::Publisher<Ipc, [u8], ShmBatchHeader>;
type DataSubscriber = iceoryx2::port::subscriber::Subscriber<Ipc, [u8], ShmBatchHeader>;
type DataSample = iceoryx2::sample::Sample<Ipc, [u8], ShmBatchHeader>;
type AckPublisher = iceoryx2::port::publisher::Publisher<Ipc, ShmAck, ()>;
type AckSubscriber = iceoryx2::port::subscriber::Subscriber<Ipc, ShmAck, ()>;

/// Header of a data sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("skild::ShmBatchHeader")]
pub struct ShmBatchHeader {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// [`ShmBatchHeader::BATCH`] or [`ShmBatchHeader::HELLO`].
    pub kind: u32,
    /// Sending actor.
    pub actor_id: u32,
    /// Transitions in the payload.
    pub len: u32,
    /// Sender incarnation.
    pub sender_epoch: u64,
    /// Sequence number (0 for a hello).
    pub seq: u64,
    /// Number of variables V.
    pub num_vars: u16,
    /// Number of factors N.
    pub num_factors: u8,
    /// Number of tasks T.
    pub num_tasks: u8,
    /// Zero.
    pub reserved: u32,
}

impl ShmBatchHeader {
    /// A sample carrying a batch.
    pub const BATCH: u32 = 1;
    /// A header-only sample asking the learner for this stream's acked seq.
    pub const HELLO: u32 = 2;
}

/// An ack sample (cumulative).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("skild::ShmAck")]
pub struct ShmAck {
    /// Must equal [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// Actor the ack is for.
    pub actor_id: u32,
    /// Its sender incarnation.
    pub sender_epoch: u64,
    /// Every seq ≤ this is stored by the learner.
    pub acked_through: u64,
}

/// Settings shared by both ends (they must agree).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmConfig {
    /// Run name: the services are `skild/transitions/<run>[/acks]`.
    pub run: String,
    /// Largest batch payload in bytes.
    pub payload_capacity: usize,
    /// Subscriber buffer per sender (samples) = the largest sender window.
    pub max_window: usize,
    /// Most actors publishing at once.
    pub max_senders: usize,
}

impl ShmConfig {
    /// Defaults for run `run`: 1 MiB payloads, windows up to 8, 64 actors.
    pub fn new(run: &str) -> Self {
        ShmConfig {
            run: run.to_string(),
            payload_capacity: 1 << 20,
            max_window: 8,
            max_senders: 64,
        }
    }

    fn data_service(&self) -> String {
        format!("skild/transitions/{}", self.run)
    }

    fn ack_service(&self) -> String {
        format!("skild/transitions/{}/acks", self.run)
    }
}

fn link(service: &str, what: &str, e: impl std::fmt::Debug) -> TransportError {
    TransportError::Link {
        peer: format!("iceoryx2 service {service}"),
        why: format!("{what}: {e:?}"),
    }
}

struct Ports {
    node: Node<Ipc>,
    data:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], ShmBatchHeader>,
    acks: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, ShmAck, ()>,
}

impl std::fmt::Debug for Ports {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ports")
            .field("node", self.node.name())
            .finish()
    }
}

impl Ports {
    fn open(config: &ShmConfig) -> Result<Self, TransportError> {
        set_log_level_from_env_or(LogLevel::Error);
        let data_name = config.data_service();
        let ack_name = config.ack_service();
        let node = NodeBuilder::new()
            .create::<Ipc>()
            .map_err(|e| link(&data_name, "node", e))?;
        let name = ServiceName::new(&data_name).map_err(|e| link(&data_name, "service name", e))?;
        let data = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<ShmBatchHeader>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(config.max_window + HELLO_SLOTS)
            // The receiver holds up to a window of samples in place (see `Held`), plus the one
            // it is looking at.
            .subscriber_max_borrowed_samples(config.max_window + 1)
            .history_size(0)
            .max_publishers(config.max_senders)
            .max_subscribers(2)
            .open_or_create()
            .map_err(|e| link(&data_name, "open data service", e))?;
        let name = ServiceName::new(&ack_name).map_err(|e| link(&ack_name, "service name", e))?;
        let acks = node
            .service_builder(&name)
            .publish_subscribe::<ShmAck>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(64)
            .history_size(0)
            .max_publishers(2)
            .max_subscribers(config.max_senders + 1)
            .open_or_create()
            .map_err(|e| link(&ack_name, "open ack service", e))?;
        Ok(Ports { node, data, acks })
    }
}

/// Poll `f` until it yields, spinning first, then yielding, then sleeping 100 µs; `None` at deadline.
fn poll_until<T>(
    deadline: Option<Instant>,
    mut f: impl FnMut() -> Result<Option<T>, TransportError>,
) -> Result<Option<T>, TransportError> {
    let mut round = 0u32;
    loop {
        if let Some(v) = f()? {
            return Ok(Some(v));
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            return Ok(None);
        }
        round = round.saturating_add(1);
        match round {
            0..=100 => std::hint::spin_loop(),
            // Yielding keeps latency in microseconds while the peer is busy on the other core.
            101..=20_000 => std::thread::yield_now(),
            _ => std::thread::sleep(Duration::from_micros(100)),
        }
    }
}

/// Actor side over iceoryx2.
#[derive(Debug)]
pub struct ShmSender {
    config: ShmConfig,
    sender: SenderConfig,
    actor_id: u32,
    ports: Ports,
    publisher: Option<DataPublisher>,
    ack_rx: Option<AckSubscriber>,
    window: SendWindow<TransitionBatch>,
    resent: u64,
}

impl ShmSender {
    /// Open (or create) the services of `config.run` and publish as actor `actor_id`.
    /// The window is capped at `config.max_window`.
    pub fn connect(
        config: &ShmConfig,
        actor_id: u32,
        sender: SenderConfig,
    ) -> Result<Self, TransportError> {
        let ports = Ports::open(config)?;
        let window = SendWindow::new(sender.window.min(config.max_window));
        let mut s = ShmSender {
            config: config.clone(),
            sender,
            actor_id,
            ports,
            publisher: None,
            ack_rx: None,
            window,
            resent: 0,
        };
        s.reconnect()?;
        Ok(s)
    }

    /// Batches resent by reconnects so far.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    fn header(&self, kind: u32, seq: u64, len: usize, dims: BatchDims) -> ShmBatchHeader {
        ShmBatchHeader {
            protocol_version: PROTOCOL_VERSION,
            kind,
            actor_id: self.actor_id,
            len: len as u32,
            sender_epoch: self.sender.epoch,
            seq,
            num_vars: dims.num_vars,
            num_factors: dims.num_factors,
            num_tasks: dims.num_tasks,
            reserved: 0,
        }
    }

    /// Write one sample straight into shared memory.
    fn publish(
        &self,
        header: ShmBatchHeader,
        batch: Option<&TransitionBatch>,
    ) -> Result<(), TransportError> {
        let service = self.config.data_service();
        let publisher = self
            .publisher
            .as_ref()
            .ok_or_else(|| link(&service, "publish", "not connected"))?;
        let size = batch.map_or(0, TransitionBatch::byte_size);
        let mut sample = publisher
            .loan_slice_uninit(size)
            .map_err(|e| link(&service, "loan", e))?;
        *sample.user_header_mut() = header;
        if let Some(b) = batch {
            b.write_concatenated(sample.payload_mut())?;
        }
        // SAFETY: write_concatenated initialised all `size` bytes (it checks the length).
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| link(&service, "send", e))?;
        Ok(())
    }

    fn take_acks(&mut self) -> Result<(), TransportError> {
        let Some(rx) = &self.ack_rx else {
            return Ok(());
        };
        while let Some(ack) = rx
            .receive()
            .map_err(|e| link(&self.config.ack_service(), "receive", e))?
        {
            let a = *ack.payload();
            if a.protocol_version == PROTOCOL_VERSION
                && a.actor_id == self.actor_id
                && a.sender_epoch == self.sender.epoch
            {
                self.window.ack(a.acked_through);
            }
        }
        Ok(())
    }
}

impl TransitionSender for ShmSender {
    fn try_send(&mut self, mut batch: TransitionBatch) -> Result<u64, TrySendError> {
        if batch.byte_size() > self.config.payload_capacity {
            return Err(TransportError::TooLarge {
                bytes: batch.byte_size(),
                capacity: self.config.payload_capacity,
            }
            .into());
        }
        self.take_acks()?;
        if !self.window.has_room() {
            return Err(TrySendError::Full {
                batch: Box::new(batch),
                in_flight: self.window.len(),
            });
        }
        let seq = self.window.next_seq();
        let h = batch.header_mut();
        h.actor_id = self.actor_id;
        h.sender_epoch = self.sender.epoch;
        h.seq = seq;
        let header = self.header(ShmBatchHeader::BATCH, seq, batch.len(), batch.header().dims);
        // A failed publish leaves the batch in the window: the next reconnect resends it.
        let published = self.publish(header, Some(&batch));
        let _ = self.window.push(batch);
        published?;
        Ok(seq)
    }

    fn wait_for_acks(&mut self, wait: Duration) -> Result<(), TransportError> {
        poll_until(Some(Instant::now() + wait), || {
            self.take_acks()?;
            Ok(self.window.has_room().then_some(()))
        })?;
        Ok(())
    }

    fn acked_through(&self) -> u64 {
        self.window.acked_through()
    }

    fn ack_timeout(&self) -> Duration {
        self.sender.ack_timeout
    }

    fn poll_acks(&mut self) -> Result<u64, TransportError> {
        self.take_acks()?;
        Ok(self.window.acked_through())
    }

    fn in_flight(&self) -> usize {
        self.window.len()
    }

    /// New publisher and ack subscriber; a hello asks the learner what it already stored
    /// (waiting up to 1 s for the answer), then every still unacknowledged batch is resent.
    fn reconnect(&mut self) -> Result<usize, TransportError> {
        self.publisher = None;
        self.ack_rx = None;
        let (data, acks) = (self.config.data_service(), self.config.ack_service());
        self.ack_rx = Some(
            self.ports
                .acks
                .subscriber_builder()
                .create()
                .map_err(|e| link(&acks, "subscriber", e))?,
        );
        let publisher = self
            .ports
            .data
            .publisher_builder()
            .initial_max_slice_len(self.config.payload_capacity)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| link(&data, "publisher", e))?;
        self.publisher = Some(publisher);
        let dims = BatchDims {
            num_factors: 1,
            num_vars: 1,
            num_tasks: 0,
        };
        self.publish(self.header(ShmBatchHeader::HELLO, 0, 0, dims), None)?;
        // Without an answer (no learner yet) everything unacknowledged is resent anyway.
        let (actor_id, epoch) = (self.actor_id, self.sender.epoch);
        let (ack_rx, window) = (&self.ack_rx, &mut self.window);
        poll_until(Some(Instant::now() + Duration::from_secs(1)), || {
            let mut answered = false;
            if let Some(rx) = ack_rx {
                while let Some(ack) = rx.receive().map_err(|e| link(&acks, "receive", e))? {
                    let a = *ack.payload();
                    if a.actor_id == actor_id && a.sender_epoch == epoch {
                        window.ack(a.acked_through);
                        answered = true;
                    }
                }
            }
            Ok(answered.then_some(()))
        })?;
        let mut n = 0;
        for (seq, batch) in self.window.unacked() {
            self.publish(
                self.header(ShmBatchHeader::BATCH, seq, batch.len(), batch.header().dims),
                Some(batch),
            )?;
            n += 1;
        }
        self.resent += n as u64;
        Ok(n)
    }

    fn flush(&mut self, timeout: Duration) -> Result<(), TransportError> {
        let done = poll_until(Some(Instant::now() + timeout), || {
            self.take_acks()?;
            Ok(self.window.is_empty().then_some(()))
        })?;
        done.ok_or(TransportError::Timeout(timeout, "acks of every sent batch"))
    }
}

/// Learner side over iceoryx2.
#[derive(Debug)]
pub struct ShmReceiver {
    config: ShmConfig,
    _ports: Ports,
    data_rx: DataSubscriber,
    ack_tx: AckPublisher,
    ledger: ReceiveLedger,
    /// Batches taken from the subscriber, per actor, handed out round-robin: iceoryx2 serves
    /// its first publisher with data, which starves the others whenever the learner is slower
    /// than the actors. Bounded: a sender has at most `max_window` batches unacknowledged.
    ready: BTreeMap<u32, VecDeque<Held>>,
    /// `Held::InPlace` entries in `ready` (at most `max_window`, the borrowed-sample budget).
    in_place: usize,
    /// Samples refused as malformed (wrong protocol version, unknown kind, bad values).
    refused: u64,
    last_served: Option<u32>,
}

/// A received batch waiting its turn: still in its shared-memory sample (the usual case, read
/// in place by [`TransitionReceiver::try_recv_with`]), or copied out once the borrowed-sample
/// budget is used up (many actors ahead of a slow learner).
#[derive(Debug)]
enum Held {
    InPlace {
        header: BatchHeader,
        len: usize,
        sample: DataSample,
    },
    Copied(Box<TransitionBatch>),
}

impl Held {
    fn actor_id(&self) -> u32 {
        match self {
            Held::InPlace { header, .. } => header.actor_id,
            Held::Copied(batch) => batch.header().actor_id,
        }
    }

    fn view(&self) -> Result<BatchView<'_>, TransportError> {
        Ok(match self {
            // Validated when it was taken; only the column boundaries are found again.
            Held::InPlace {
                header,
                len,
                sample,
            } => BatchView::split_concatenated(*header, *len, sample.payload())?,
            Held::Copied(batch) => batch.as_view(),
        })
    }
}

impl ShmReceiver {
    /// Open (or create) the services of `config.run` and subscribe.
    pub fn bind(config: &ShmConfig) -> Result<Self, TransportError> {
        let ports = Ports::open(config)?;
        let (data, acks) = (config.data_service(), config.ack_service());
        let data_rx = ports
            .data
            .subscriber_builder()
            .buffer_size(config.max_window + HELLO_SLOTS)
            .create()
            .map_err(|e| link(&data, "subscriber", e))?;
        let ack_tx = ports
            .acks
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| link(&acks, "publisher", e))?;
        Ok(ShmReceiver {
            config: config.clone(),
            _ports: ports,
            data_rx,
            ack_tx,
            ledger: ReceiveLedger::new(),
            ready: BTreeMap::new(),
            in_place: 0,
            refused: 0,
            last_served: None,
        })
    }

    /// See [`ReceiveLedger::restore`]: `id`'s stream was stored through `id.seq` before.
    pub fn restore_delivered(&mut self, id: BatchId) {
        self.ledger.restore(id);
    }

    /// Samples refused as malformed so far (each one is also logged with its reason).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// The dedup/ack ledger (duplicate and gap counts for stats).
    pub fn ledger(&self) -> &ReceiveLedger {
        &self.ledger
    }

    fn publish_ack(
        &self,
        actor_id: u32,
        sender_epoch: u64,
        acked_through: u64,
    ) -> Result<(), TransportError> {
        let ack = ShmAck {
            protocol_version: PROTOCOL_VERSION,
            actor_id,
            sender_epoch,
            acked_through,
        };
        self.ack_tx
            .send_copy(ack)
            .map_err(|e| link(&self.config.ack_service(), "send ack", e))?;
        Ok(())
    }

    /// Take one sample: `Some(batch)` for a new batch, `None` for nothing new (empty, hello, dup,
    /// refused).
    fn take_one(&mut self) -> Result<Option<Option<Held>>, TransportError> {
        let service = self.config.data_service();
        let Some(sample) = self
            .data_rx
            .receive()
            .map_err(|e| link(&service, "receive", e))?
        else {
            return Ok(None);
        };
        let h = *sample.user_header();
        match self.admit_sample(sample) {
            // One actor's bad sample must not stop the learner: it is refused (never acked, so
            // that actor's window stalls) and the log names the actor and the field.
            Err(e @ (TransportError::Protocol { .. } | TransportError::Batch(_))) => {
                self.refused += 1;
                tracing::warn!(actor = h.actor_id, seq = h.seq, error = %e, "refused an iceoryx2 sample");
                Ok(Some(None))
            }
            other => other.map(Some),
        }
    }

    /// Check a sample and admit it: `Some(batch)` for a new batch, `None` for a hello or a dup.
    fn admit_sample(&mut self, sample: DataSample) -> Result<Option<Held>, TransportError> {
        let h = *sample.user_header();
        if h.protocol_version != PROTOCOL_VERSION {
            return Err(TransportError::Protocol {
                field: "ShmBatchHeader.protocol_version",
                why: format!(
                    "{} from actor {}; this build speaks {PROTOCOL_VERSION}",
                    h.protocol_version, h.actor_id
                ),
            });
        }
        match h.kind {
            ShmBatchHeader::HELLO => {
                let acked = self.ledger.acked_through(h.actor_id, h.sender_epoch);
                self.publish_ack(h.actor_id, h.sender_epoch, acked)?;
                Ok(None)
            }
            ShmBatchHeader::BATCH => {
                let dims = BatchDims {
                    num_factors: h.num_factors,
                    num_vars: h.num_vars,
                    num_tasks: h.num_tasks,
                };
                let header = BatchHeader {
                    actor_id: h.actor_id,
                    sender_epoch: h.sender_epoch,
                    seq: h.seq,
                    dims,
                };
                let len = h.len as usize;
                let copied = {
                    let view = BatchView::from_concatenated(header, len, sample.payload())?;
                    if self.ledger.admit(&header) != Admission::Deliver {
                        return Ok(None);
                    }
                    (self.in_place >= self.config.max_window).then(|| view.to_owned())
                };
                let held = match copied {
                    Some(batch) => Held::Copied(Box::new(batch)),
                    None => {
                        self.in_place += 1;
                        Held::InPlace {
                            header,
                            len,
                            sample,
                        }
                    }
                };
                Ok(Some(held))
            }
            other => Err(TransportError::Protocol {
                field: "ShmBatchHeader.kind",
                why: format!("unknown kind {other}"),
            }),
        }
    }

    /// Hand the next batch to `store` (in place while it is still in shared memory), then
    /// release its sample; `None` at `deadline`.
    fn next_with<R>(
        &mut self,
        deadline: Option<Instant>,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, TransportError> {
        let held = poll_until(deadline, || {
            while let Some(got) = self.take_one()? {
                if let Some(held) = got {
                    self.ready
                        .entry(held.actor_id())
                        .or_default()
                        .push_back(held);
                }
            }
            Ok(self.pop_next_actor())
        })?;
        let Some(held) = held else {
            return Ok(None);
        };
        if matches!(held, Held::InPlace { .. }) {
            self.in_place -= 1;
        }
        Ok(Some(store(held.view()?)))
    }

    /// The oldest ready batch of the next actor after the last one served (round-robin).
    fn pop_next_actor(&mut self) -> Option<Held> {
        let after = self.last_served.map_or(0, |a| a.wrapping_add(1));
        let actor = self
            .ready
            .range(after..)
            .chain(self.ready.range(..after))
            .find(|(_, q)| !q.is_empty())
            .map(|(&a, _)| a)?;
        self.last_served = Some(actor);
        let queue = self.ready.get_mut(&actor)?;
        let batch = queue.pop_front();
        if queue.is_empty() {
            self.ready.remove(&actor);
        }
        batch
    }
}

impl TransitionReceiver for ShmReceiver {
    fn recv(&mut self) -> Result<TransitionBatch, TransportError> {
        loop {
            if let Some(b) = self.next_with(None, |b| b.to_owned())? {
                return Ok(b);
            }
        }
    }

    fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<TransitionBatch>, TransportError> {
        self.next_with(Some(Instant::now() + timeout), |b| b.to_owned())
    }

    fn try_recv(&mut self) -> Result<Option<TransitionBatch>, TransportError> {
        self.next_with(Some(Instant::now()), |b| b.to_owned())
    }

    fn try_recv_with<R>(
        &mut self,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, TransportError> {
        self.next_with(Some(Instant::now()), store)
    }

    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, TransportError> {
        self.next_with(Some(Instant::now() + timeout), store)
    }

    fn ack(&mut self, id: BatchId) -> Result<(), TransportError> {
        match self.ledger.ack(id) {
            Some(through) => self.publish_ack(id.actor_id, id.sender_epoch, through),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
#[path = "iceoryx_tests.rs"]
mod tests;
