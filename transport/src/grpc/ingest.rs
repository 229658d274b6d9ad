//! Learner side of the gRPC transport: the `TransitionIngest` service (mount it on the learner's
//! tonic server) and the [`IngestReceiver`] the learner pulls batches from and acks them through.
//!
//! Per Ship stream: a hello is answered at once with the stream's acked seq; each batch is
//! version-checked, decoded (`wire.rs`), deduplicated ([`ReceiveLedger`]) and queued for the
//! learner. The queue is bounded: when the learner lags, the stream stops reading, HTTP/2 flow
//! control pushes back to the actor, and its window fills (backpressure end to end).

use crate::wire::{batch_from_proto, check_version, WireError};
use skild_core::transition::TransitionBatch;
use skild_core::transport::{
    Admission, BatchId, ReceiveLedger, TransitionReceiver, TransportError,
};
use skild_envs::EnvSpec;
use skild_proto::v1::transition_ingest_server::{TransitionIngest, TransitionIngestServer};
use skild_proto::v1::{ShipReply, ShipRequest};
use skild_proto::PROTOCOL_VERSION;
use std::collections::HashMap;
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

/// Largest encoded message accepted (bytes); a 1 MiB batch plus headroom.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// Settings of the ingest side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IngestConfig {
    /// Batches decoded and waiting for the learner (all actors together).
    pub queue_capacity: usize,
    /// Credit granted to each actor: most batches in flight beyond its acked seq.
    pub credit: u32,
    /// The env the learner runs: batches that do not fit it (dims, observation values, action
    /// ids) are refused with INVALID_ARGUMENT before they are queued. `None` = not checked here.
    pub spec: Option<&'static EnvSpec>,
    /// Distinct actor ids the ingest keeps per-actor state for (acks, counters, dedup): a
    /// stream of a new id beyond it gets RESOURCE_EXHAUSTED, so a peer that invents ids cannot
    /// grow the learner's memory without bound.
    pub max_actors: usize,
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            queue_capacity: 64,
            credit: 64,
            spec: None,
            max_actors: 65_536,
        }
    }
}

/// Counters of one actor stream, for `Stats`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamCounters {
    /// Batches delivered to the learner queue.
    pub batches: u64,
    /// Transitions in them.
    pub transitions: u64,
    /// Resends dropped as already delivered.
    pub duplicates: u64,
    /// Out-of-order batches dropped.
    pub gaps: u64,
    /// Ship streams of this actor open now.
    pub open_streams: u32,
}

#[derive(Debug, Default)]
struct Hub {
    ledger: ReceiveLedger,
    /// Per actor: (epoch, acked_through) for its open streams to forward.
    acks: HashMap<u32, watch::Sender<(u64, u64)>>,
    counters: HashMap<u32, StreamCounters>,
}

type Shared = Arc<Mutex<Hub>>;

/// The (actor, epoch) a Ship stream carries and its ack feed.
type StreamBinding = (u32, u64, watch::Receiver<(u64, u64)>);

fn lock(hub: &Shared) -> MutexGuard<'_, Hub> {
    hub.lock().unwrap_or_else(|e| e.into_inner())
}

/// The tonic service the learner mounts (`TransitionIngestServer::new(service)`).
#[derive(Debug, Clone)]
pub struct IngestService {
    hub: Shared,
    queue: mpsc::Sender<TransitionBatch>,
    config: IngestConfig,
}

/// Build the service and the receiver it feeds. `runtime` is the tokio runtime the server runs
/// on; the receiver's blocking calls must not run on it.
pub fn ingest_service(
    config: IngestConfig,
    runtime: tokio::runtime::Handle,
) -> (TransitionIngestServer<IngestService>, IngestReceiver) {
    let hub: Shared = Arc::default();
    let (queue, rx) = mpsc::channel(config.queue_capacity.max(1));
    let service = IngestService {
        hub: hub.clone(),
        queue,
        config,
    };
    let server = TransitionIngestServer::new(service)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    (server, IngestReceiver { hub, rx, runtime })
}

fn reply(acked_through: u64, credit: u32) -> ShipReply {
    ShipReply {
        protocol_version: PROTOCOL_VERSION,
        acked_through,
        credit,
    }
}

impl IngestService {
    /// One Ship stream until the actor hangs up or sends something malformed.
    async fn run_stream(
        self,
        mut inbound: Streaming<ShipRequest>,
        out: mpsc::Sender<Result<ShipReply, Status>>,
    ) {
        let mut stream: Option<StreamBinding> = None;
        let result: Result<(), Status> = async {
            loop {
                tokio::select! {
                    msg = inbound.message() => {
                        let Some(req) = msg.map_err(undecodable)? else { return Ok(()) };
                        let (actor, epoch) = self.identify(&req, &mut stream)?;
                        match req.batch {
                            None => {
                                let acked = lock(&self.hub).ledger.acked_through(actor, epoch);
                                send(&out, reply(acked, self.config.credit)).await?;
                            }
                            Some(msg) => self.take_batch(actor, epoch, msg, &out).await?,
                        }
                    }
                    alive = async {
                        match stream.as_mut() {
                            Some((_, _, rx)) => rx.changed().await.is_ok(),
                            None => std::future::pending().await,
                        }
                    } => {
                        if !alive { return Ok(()) }
                        if let Some((_, epoch, rx)) = stream.as_mut() {
                            let (e, acked) = *rx.borrow_and_update();
                            if e == *epoch {
                                send(&out, reply(acked, self.config.credit)).await?;
                            }
                        }
                    }
                }
            }
        }
        .await;
        if let Some((actor, _, _)) = stream {
            let mut hub = lock(&self.hub);
            if let Some(c) = hub.counters.get_mut(&actor) {
                c.open_streams = c.open_streams.saturating_sub(1);
                // An id that never got a batch through (refused, or hung up at once) leaves
                // nothing behind, so refused peers cannot fill the table of actor ids.
                if c.open_streams == 0 && *c == StreamCounters::default() {
                    hub.counters.remove(&actor);
                    hub.acks.remove(&actor);
                }
            }
        }
        if let Err(status) = result {
            tracing::warn!(code = ?status.code(), message = status.message(), "ship stream closed with an error");
            let _ = out.send(Err(status)).await;
        }
    }

    /// Check the version and that the stream keeps one (actor, epoch); register it on first use.
    fn identify(
        &self,
        req: &ShipRequest,
        stream: &mut Option<StreamBinding>,
    ) -> Result<(u32, u64), Status> {
        check_version("ShipRequest", req.protocol_version)?;
        if let Some(b) = &req.batch {
            if (b.actor_id, b.sender_epoch) != (req.actor_id, req.sender_epoch) {
                return Err(Status::invalid_argument(format!(
                    "ShipRequest.batch.(actor_id, sender_epoch) = ({}, {}) differs from ShipRequest.(actor_id, sender_epoch) = ({}, {})",
                    b.actor_id, b.sender_epoch, req.actor_id, req.sender_epoch
                )));
            }
        }
        match stream {
            Some((a, e, _)) if (*a, *e) != (req.actor_id, req.sender_epoch) => Err(Status::invalid_argument(format!(
                "ShipRequest.(actor_id, sender_epoch) changed within one stream: ({a}, {e}) → ({}, {})",
                req.actor_id, req.sender_epoch
            ))),
            Some(_) => Ok((req.actor_id, req.sender_epoch)),
            None => {
                let mut hub = lock(&self.hub);
                let max = self.config.max_actors;
                if !hub.acks.contains_key(&req.actor_id) && hub.acks.len() >= max {
                    return Err(Status::resource_exhausted(format!(
                        "ShipRequest.actor_id = {}: this learner already takes batches from {max} actor ids, the most it keeps state for (IngestConfig.max_actors)",
                        req.actor_id
                    )));
                }
                let rx = hub.acks.entry(req.actor_id).or_insert_with(|| watch::channel((0, 0)).0).subscribe();
                hub.counters.entry(req.actor_id).or_default().open_streams += 1;
                *stream = Some((req.actor_id, req.sender_epoch, rx));
                Ok((req.actor_id, req.sender_epoch))
            }
        }
    }

    async fn take_batch(
        &self,
        actor: u32,
        epoch: u64,
        msg: skild_proto::v1::TransitionBatch,
        out: &mpsc::Sender<Result<ShipReply, Status>>,
    ) -> Result<(), Status> {
        let batch = batch_from_proto(msg).map_err(Status::from)?;
        if let Some(spec) = self.config.spec {
            batch.check_spec(spec).map_err(|e| {
                Status::invalid_argument(format!(
                    "TransitionBatch (actor {actor}, seq {}): {e}",
                    batch.header().seq
                ))
            })?;
        }
        let admission = {
            let mut hub = lock(&self.hub);
            let admission = hub.ledger.admit(batch.header());
            let c = hub.counters.entry(actor).or_default();
            match admission {
                Admission::Deliver => {
                    c.batches += 1;
                    c.transitions += batch.len() as u64;
                }
                Admission::Duplicate => c.duplicates += 1,
                Admission::Gap { .. } => c.gaps += 1,
            }
            admission
        };
        match admission {
            // Waiting here is the backpressure: this stream reads nothing more until there is room.
            Admission::Deliver => self
                .queue
                .send(batch)
                .await
                .map_err(|_| Status::unavailable("learner stopped receiving"))?,
            Admission::Duplicate => {
                let acked = lock(&self.hub).ledger.acked_through(actor, epoch);
                send(out, reply(acked, self.config.credit)).await?;
            }
            Admission::Gap { expected } => {
                tracing::warn!(
                    actor,
                    seq = batch.header().seq,
                    expected,
                    "dropped an out-of-order batch"
                );
            }
        }
        Ok(())
    }
}

/// A message over the size limit is the actor's fault: INVALID_ARGUMENT naming the message.
/// (Bytes that are not protobuf already are, in the codec: `skild_proto::codec`.)
fn undecodable(status: Status) -> Status {
    match status.code() {
        tonic::Code::OutOfRange | tonic::Code::ResourceExhausted => {
            Status::invalid_argument(format!("ShipRequest: {}", status.message()))
        }
        _ => status,
    }
}

async fn send(out: &mpsc::Sender<Result<ShipReply, Status>>, r: ShipReply) -> Result<(), Status> {
    out.send(Ok(r))
        .await
        .map_err(|_| Status::cancelled("actor hung up"))
}

impl From<WireError> for TransportError {
    fn from(e: WireError) -> Self {
        TransportError::Protocol {
            field: "TransitionBatch",
            why: e.to_string(),
        }
    }
}

#[tonic::async_trait]
impl TransitionIngest for IngestService {
    type ShipStream = Pin<Box<dyn Stream<Item = Result<ShipReply, Status>> + Send + 'static>>;

    async fn ship(
        &self,
        request: Request<Streaming<ShipRequest>>,
    ) -> Result<Response<Self::ShipStream>, Status> {
        let (out, rx) = mpsc::channel(16);
        tokio::spawn(self.clone().run_stream(request.into_inner(), out));
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

/// What the learner pulls batches from (see [`TransitionReceiver`]).
#[derive(Debug)]
pub struct IngestReceiver {
    hub: Shared,
    rx: mpsc::Receiver<TransitionBatch>,
    runtime: tokio::runtime::Handle,
}

impl IngestReceiver {
    /// See [`ReceiveLedger::restore`]: `id`'s stream was stored through `id.seq` before.
    pub fn restore_delivered(&self, id: BatchId) {
        lock(&self.hub).ledger.restore(id);
    }

    /// Counters per actor id.
    pub fn counters(&self) -> HashMap<u32, StreamCounters> {
        lock(&self.hub).counters.clone()
    }
}

impl TransitionReceiver for IngestReceiver {
    fn recv(&mut self) -> Result<TransitionBatch, TransportError> {
        self.rx
            .blocking_recv()
            .ok_or_else(|| TransportError::Closed("ingest service dropped".into()))
    }

    fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<TransitionBatch>, TransportError> {
        let rx = &mut self.rx;
        match self
            .runtime
            .block_on(async { tokio::time::timeout(timeout, rx.recv()).await })
        {
            Ok(Some(b)) => Ok(Some(b)),
            Ok(None) => Err(TransportError::Closed("ingest service dropped".into())),
            Err(_) => Ok(None),
        }
    }

    fn try_recv(&mut self) -> Result<Option<TransitionBatch>, TransportError> {
        match self.rx.try_recv() {
            Ok(b) => Ok(Some(b)),
            Err(mpsc::error::TryRecvError::Empty) => Ok(None),
            Err(mpsc::error::TryRecvError::Disconnected) => {
                Err(TransportError::Closed("ingest service dropped".into()))
            }
        }
    }

    fn ack(&mut self, id: BatchId) -> Result<(), TransportError> {
        let mut hub = lock(&self.hub);
        if let Some(through) = hub.ledger.ack(id) {
            if let Some(tx) = hub.acks.get(&id.actor_id) {
                tx.send_replace((id.sender_epoch, through));
            }
        }
        Ok(())
    }
}
