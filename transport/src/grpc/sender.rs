//! Actor side of the gRPC transport: one `Ship` stream per connection, a bounded window of
//! encoded unacknowledged batches, reconnect + resend of exactly those batches.

use super::flow::{CONNECTION_WINDOW, STREAM_WINDOW};
use super::ingest::MAX_MESSAGE_BYTES;
use super::tls::{self, Tls};
use crate::wire::{batch_to_proto, check_version};
use skild_core::transition::TransitionBatch;
use skild_core::transport::{
    SendWindow, SenderConfig, TransitionSender, TransportError, TrySendError,
};
use skild_proto::v1::transition_ingest_client::TransitionIngestClient;
use skild_proto::v1::{ShipRequest, TransitionBatch as PbBatch};
use skild_proto::PROTOCOL_VERSION;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

/// What the reply reader last saw on the current stream.
#[derive(Debug, Clone, PartialEq, Eq)]
struct LinkState {
    acked_through: u64,
    credit: u32,
    replies: u64,
    broken: Option<String>,
    /// The learner refused a batch as invalid (INVALID_ARGUMENT): resending it cannot help.
    refused: bool,
}

#[derive(Debug)]
struct Link {
    requests: mpsc::Sender<ShipRequest>,
    state: watch::Receiver<LinkState>,
}

/// Sender of one actor to a learner's `TransitionIngest` service.
#[derive(Debug)]
pub struct GrpcSender {
    runtime: tokio::runtime::Runtime,
    endpoint: String,
    actor_id: u32,
    config: SenderConfig,
    /// How long a (re)connect may take, hello reply included.
    connect_timeout: Duration,
    window: SendWindow<PbBatch>,
    credit: u32,
    link: Option<Link>,
    resent: u64,
    tls: Option<Tls>,
}

impl GrpcSender {
    /// Connect to `endpoint` (e.g. `http://127.0.0.1:50051`) as actor `actor_id`.
    pub fn connect(
        endpoint: &str,
        actor_id: u32,
        config: SenderConfig,
    ) -> Result<Self, TransportError> {
        GrpcSender::connect_tls(endpoint, actor_id, config, None)
    }

    /// The same over mutual TLS when `tls` is given (`https://` is then dialled).
    pub fn connect_tls(
        endpoint: &str,
        actor_id: u32,
        config: SenderConfig,
        tls: Option<Tls>,
    ) -> Result<Self, TransportError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name(format!("actor-{actor_id}-grpc"))
            .enable_all()
            .build()
            .map_err(|e| TransportError::Link {
                peer: endpoint.into(),
                why: format!("tokio runtime: {e}"),
            })?;
        let mut sender = GrpcSender {
            runtime,
            endpoint: endpoint.to_string(),
            actor_id,
            config,
            connect_timeout: Duration::from_secs(5),
            window: SendWindow::new(config.window),
            credit: u32::MAX,
            link: None,
            resent: 0,
            tls,
        };
        sender.reconnect()?;
        Ok(sender)
    }

    /// Batches resent by reconnects so far.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    fn link_err(&self, why: impl Into<String>) -> TransportError {
        TransportError::Link {
            peer: self.endpoint.clone(),
            why: why.into(),
        }
    }

    fn request(&self, batch: Option<PbBatch>) -> ShipRequest {
        ShipRequest {
            protocol_version: PROTOCOL_VERSION,
            actor_id: self.actor_id,
            sender_epoch: self.config.epoch,
            batch,
        }
    }

    /// Open a stream, say hello, and wait for the reply with the learner's acked seq.
    fn open_link(&mut self) -> Result<Link, TransportError> {
        let endpoint = tls::endpoint(&self.endpoint, self.tls.as_ref())
            .map_err(|e| self.link_err(format!("bad endpoint: {e}")))?
            .connect_timeout(self.connect_timeout)
            .tcp_nodelay(true)
            .initial_stream_window_size(STREAM_WINDOW)
            .initial_connection_window_size(CONNECTION_WINDOW);
        let (requests, rx) = mpsc::channel(self.window.capacity() + 2);
        let hello = self.request(None);
        let timeout = self.connect_timeout;
        let peer = self.endpoint.clone();
        let state = self.runtime.block_on(async move {
            let channel = endpoint
                .connect()
                .await
                .map_err(|e| format!("connect: {e}"))?;
            let mut client = TransitionIngestClient::new(channel)
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES);
            requests
                .send(hello)
                .await
                .map_err(|_| "request channel closed".to_string())?;
            let outbound = tokio_stream::wrappers::ReceiverStream::new(rx);
            let mut replies = tokio::time::timeout(timeout, client.ship(outbound))
                .await
                .map_err(|_| "no response to Ship".to_string())?
                .map_err(|s| format!("Ship refused: {s}"))?
                .into_inner();
            let first = LinkState {
                acked_through: 0,
                credit: u32::MAX,
                replies: 0,
                broken: None,
                refused: false,
            };
            let (tx, mut state) = watch::channel(first);
            tokio::spawn(async move {
                loop {
                    let next = replies.message().await;
                    let stop = tx.send_modify_and_check(next, &peer);
                    if stop {
                        break;
                    }
                }
            });
            tokio::time::timeout(
                timeout,
                state.wait_for(|s| s.replies > 0 || s.broken.is_some()),
            )
            .await
            .map_err(|_| "no hello reply".to_string())?
            .map_err(|_| "reply reader stopped".to_string())?;
            Ok::<_, String>((requests, state))
        });
        let (requests, state) = state.map_err(|why| self.link_err(why))?;
        if let Some(why) = &state.borrow().broken {
            return Err(self.link_err(why.clone()));
        }
        Ok(Link { requests, state })
    }

    /// Take in acks and credit; report a broken link.
    fn refresh(&mut self) -> Result<(), TransportError> {
        let Some(link) = &self.link else {
            return Err(self.link_err("not connected"));
        };
        let s = link.state.borrow().clone();
        self.window.ack(s.acked_through);
        self.credit = s.credit;
        match s.broken {
            Some(why) if s.refused => {
                self.link = None;
                Err(TransportError::Protocol {
                    field: "batch",
                    why: format!("{} refused it: {why}", self.endpoint),
                })
            }
            Some(why) => {
                self.link = None;
                Err(self.link_err(why))
            }
            None => Ok(()),
        }
    }

    fn room(&self) -> bool {
        self.window.has_room() && (self.window.len() as u64) < self.credit.max(1) as u64
    }
}

/// Apply one reply-stream event to the link state; true = the stream is over.
trait ApplyReply {
    fn send_modify_and_check(
        &self,
        next: Result<Option<skild_proto::v1::ShipReply>, tonic::Status>,
        peer: &str,
    ) -> bool;
}

impl ApplyReply for watch::Sender<LinkState> {
    fn send_modify_and_check(
        &self,
        next: Result<Option<skild_proto::v1::ShipReply>, tonic::Status>,
        peer: &str,
    ) -> bool {
        let mut stop = true;
        self.send_modify(|s| match next {
            Ok(Some(r)) => match check_version("ShipReply", r.protocol_version) {
                Ok(()) => {
                    s.acked_through = s.acked_through.max(r.acked_through);
                    s.credit = r.credit;
                    s.replies += 1;
                    stop = false;
                }
                Err(e) => s.broken = Some(e.to_string()),
            },
            Ok(None) => s.broken = Some(format!("{peer} closed the Ship stream")),
            Err(status) => {
                s.refused = status.code() == tonic::Code::InvalidArgument;
                s.broken = Some(format!("Ship stream: {status}"));
            }
        });
        stop
    }
}

/// A batch `offer` did not take, and why (`None` = window full).
type Refused = Box<(TransitionBatch, Option<TransportError>)>;

impl GrpcSender {
    /// try_send that hands the batch back on every failure (so `send` can retry it).
    fn offer(&mut self, mut batch: TransitionBatch) -> Result<u64, Refused> {
        if self.link.is_none() {
            if let Err(e) = self.reconnect() {
                return Err(Box::new((batch, Some(e))));
            }
        }
        if let Err(e) = self.refresh() {
            return Err(Box::new((batch, Some(e))));
        }
        if !self.room() {
            return Err(Box::new((batch, None)));
        }
        let header = batch.header_mut();
        header.actor_id = self.actor_id;
        header.sender_epoch = self.config.epoch;
        header.seq = self.window.next_seq();
        let msg = batch_to_proto(batch);
        let request = self.request(Some(msg.clone()));
        let Ok(seq) = self.window.push(msg) else {
            unreachable!("room() checked the window")
        };
        // Capacity is window + 2, so this never waits; a closed channel means a broken link
        // (the batch stays in the window and is resent on reconnect).
        if self
            .link
            .as_ref()
            .is_none_or(|l| l.requests.try_send(request).is_err())
        {
            self.link = None;
        }
        Ok(seq)
    }
}

impl TransitionSender for GrpcSender {
    fn try_send(&mut self, batch: TransitionBatch) -> Result<u64, TrySendError> {
        let in_flight = self.window.len();
        self.offer(batch).map_err(|refused| match *refused {
            (batch, Some(error)) => TrySendError::Link {
                batch: Box::new(batch),
                error,
            },
            (batch, None) => TrySendError::Full {
                batch: Box::new(batch),
                in_flight,
            },
        })
    }

    /// The reply reader wakes the wait; a broken link shows at the next `try_send`.
    fn wait_for_acks(&mut self, wait: Duration) -> Result<(), TransportError> {
        if let Some(link) = &mut self.link {
            let state = &mut link.state;
            let _ = self
                .runtime
                .block_on(async { tokio::time::timeout(wait, state.changed()).await });
        }
        Ok(())
    }

    fn acked_through(&self) -> u64 {
        self.window.acked_through()
    }

    fn ack_timeout(&self) -> Duration {
        self.config.ack_timeout
    }

    fn poll_acks(&mut self) -> Result<u64, TransportError> {
        self.refresh()?;
        Ok(self.window.acked_through())
    }

    fn in_flight(&self) -> usize {
        self.window.len()
    }

    fn reconnect(&mut self) -> Result<usize, TransportError> {
        self.link = None;
        let link = self.open_link()?;
        let s = link.state.borrow().clone();
        self.window.ack(s.acked_through);
        self.credit = s.credit;
        let mut n = 0;
        for (_, msg) in self.window.unacked() {
            let request = ShipRequest {
                protocol_version: PROTOCOL_VERSION,
                actor_id: self.actor_id,
                sender_epoch: self.config.epoch,
                batch: Some(msg.clone()),
            };
            if link.requests.try_send(request).is_err() {
                return Err(self.link_err("stream closed while resending"));
            }
            n += 1;
        }
        self.resent += n as u64;
        self.link = Some(link);
        Ok(n)
    }

    fn flush(&mut self, timeout: Duration) -> Result<(), TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            self.refresh()?;
            if self.window.is_empty() {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(TransportError::Timeout(timeout, "acks of every sent batch"));
            }
            self.wait_for_acks(deadline - now)?;
        }
    }
}
