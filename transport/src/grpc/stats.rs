//! The `skild.v1.Stats` service every server carries, over a [`StatsHub`]: the owner (learner,
//! model server) publishes its latest [`StatsSnapshot`]; `GetStats` returns it, `WatchStats`
//! streams it at the asked interval. [`StatsClient`] is what `skild stats` queries with.

use super::shutdown::Shutdown;
use super::tls::Tls;
use skild_proto::v1::stats_client::StatsClient as PbStatsClient;
use skild_proto::v1::stats_server::{Stats, StatsServer};
use skild_proto::v1::{StatsRequest, StatsSnapshot, WatchStatsRequest};
use skild_proto::{check_version, PROTOCOL_VERSION};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;
use tonic::{Request, Response, Status, Streaming};

/// `WatchStats` interval when the request says 0 (milliseconds).
pub const DEFAULT_INTERVAL_MS: u32 = 1000;
/// Shortest `WatchStats` interval served (milliseconds); shorter asks are raised to it.
pub const MIN_INTERVAL_MS: u32 = 50;
/// Longest `WatchStats` interval served (milliseconds); longer asks are lowered to it.
pub const MAX_INTERVAL_MS: u32 = 60_000;

/// The interval a `WatchStats` request gets: 0 → default, else clamped to the served range.
pub fn watch_interval(interval_ms: u32) -> Duration {
    let ms = match interval_ms {
        0 => DEFAULT_INTERVAL_MS,
        ms => ms.clamp(MIN_INTERVAL_MS, MAX_INTERVAL_MS),
    };
    Duration::from_millis(u64::from(ms))
}

/// Latest stats snapshot of a role; cheap to clone, every clone sees the same snapshot.
#[derive(Debug, Clone)]
pub struct StatsHub {
    tx: Arc<watch::Sender<StatsSnapshot>>,
    started: Instant,
}

impl Default for StatsHub {
    fn default() -> Self {
        StatsHub::new()
    }
}

impl StatsHub {
    /// An all-zero snapshot; the uptime clock starts now.
    pub fn new() -> Self {
        let empty = StatsSnapshot {
            protocol_version: PROTOCOL_VERSION,
            ..StatsSnapshot::default()
        };
        StatsHub {
            tx: Arc::new(watch::channel(empty).0),
            started: Instant::now(),
        }
    }

    /// Replace the snapshot (its protocol_version is set to ours).
    pub fn publish(&self, mut snapshot: StatsSnapshot) {
        snapshot.protocol_version = PROTOCOL_VERSION;
        self.tx.send_replace(snapshot);
    }

    /// Change some fields of the snapshot in place.
    pub fn update(&self, change: impl FnOnce(&mut StatsSnapshot)) {
        self.tx.send_modify(change);
    }

    /// A copy of the latest snapshot.
    pub fn latest(&self) -> StatsSnapshot {
        self.tx.borrow().clone()
    }

    /// Seconds since the hub was created (what owners put in `uptime_s`).
    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

/// The tonic `Stats` service over `hub`; its streams end when `shutdown` fires.
pub fn stats_service(hub: StatsHub, shutdown: Shutdown) -> StatsServer<StatsService> {
    StatsServer::new(StatsService { hub, shutdown })
}

/// `skild.v1.Stats` over a [`StatsHub`].
#[derive(Debug, Clone)]
pub struct StatsService {
    hub: StatsHub,
    shutdown: Shutdown,
}

#[tonic::async_trait]
impl Stats for StatsService {
    async fn get_stats(
        &self,
        request: Request<StatsRequest>,
    ) -> Result<Response<StatsSnapshot>, Status> {
        check_version("StatsRequest", request.get_ref().protocol_version)?;
        Ok(Response::new(self.hub.latest()))
    }

    type WatchStatsStream = ReceiverStream<Result<StatsSnapshot, Status>>;

    async fn watch_stats(
        &self,
        request: Request<WatchStatsRequest>,
    ) -> Result<Response<Self::WatchStatsStream>, Status> {
        let request = request.into_inner();
        check_version("WatchStatsRequest", request.protocol_version)?;
        let every = watch_interval(request.interval_ms);
        let (tx, rx) = mpsc::channel(1);
        let hub = self.hub.clone();
        let shutdown = self.shutdown.clone();
        tokio::spawn(async move {
            let mut ticks = tokio::time::interval(every);
            // A slow reader gets the latest snapshot, not a backlog of old ones.
            ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tokio::select! {
                    _ = ticks.tick() => {}
                    _ = tx.closed() => return,
                    _ = shutdown.wait() => return,
                }
                let sent = tokio::select! {
                    sent = tx.send(Ok(hub.latest())) => sent,
                    _ = shutdown.wait() => return,
                };
                if sent.is_err() {
                    return;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

/// Why a client call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The address is not a valid endpoint.
    #[error("bad server address {addr:?}: {why}")]
    BadAddress {
        /// What was given.
        addr: String,
        /// Why it does not parse.
        why: String,
    },
    /// No connection within the timeout.
    #[error("cannot reach {addr}: {why}")]
    Unreachable {
        /// The endpoint.
        addr: String,
        /// Transport error or timeout.
        why: String,
    },
    /// The server answered with an error status.
    #[error("{addr} answered {code:?}: {message}", code = .status.code(), message = .status.message())]
    Status {
        /// The endpoint.
        addr: String,
        /// The status.
        status: Status,
    },
}

impl ClientError {
    /// The gRPC status, if the server answered one.
    pub fn status(&self) -> Option<&Status> {
        match self {
            ClientError::Status { status, .. } => Some(status),
            _ => None,
        }
    }
}

/// Open a channel to `addr` (`HOST:PORT` or URL) within `timeout`.
pub async fn connect_channel(addr: &str, timeout: Duration) -> Result<Channel, ClientError> {
    connect_channel_tls(addr, timeout, None).await
}

/// The same over mutual TLS when `tls` is given.
pub async fn connect_channel_tls(
    addr: &str,
    timeout: Duration,
    tls: Option<&Tls>,
) -> Result<Channel, ClientError> {
    let endpoint = super::tls::endpoint(addr, tls).map_err(|why| ClientError::BadAddress {
        addr: addr.to_string(),
        why,
    })?;
    let url = endpoint.uri().to_string().trim_end_matches('/').to_string();
    let endpoint = endpoint
        .connect_timeout(timeout)
        .tcp_nodelay(true)
        .initial_stream_window_size(super::flow::STREAM_WINDOW)
        .initial_connection_window_size(super::flow::CONNECTION_WINDOW);
    match tokio::time::timeout(timeout, endpoint.connect()).await {
        Ok(Ok(channel)) => Ok(channel),
        Ok(Err(e)) => Err(ClientError::Unreachable {
            addr: url,
            why: error_chain(&e),
        }),
        Err(_) => Err(ClientError::Unreachable {
            addr: url,
            why: format!("no connection within {timeout:?}"),
        }),
    }
}

/// An error with its sources, `a: b: c` (tonic's top-level message alone says "transport error").
pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

/// Client of a server's `Stats` service.
#[derive(Debug, Clone)]
pub struct StatsClient {
    inner: PbStatsClient<Channel>,
    addr: String,
}

impl StatsClient {
    /// Connect to `addr` (`HOST:PORT` or URL) within `timeout`.
    pub async fn connect(addr: &str, timeout: Duration) -> Result<Self, ClientError> {
        StatsClient::connect_tls(addr, timeout, None).await
    }

    /// The same over mutual TLS when `tls` is given.
    pub async fn connect_tls(
        addr: &str,
        timeout: Duration,
        tls: Option<&Tls>,
    ) -> Result<Self, ClientError> {
        let channel = connect_channel_tls(addr, timeout, tls).await?;
        Ok(StatsClient {
            inner: PbStatsClient::new(channel),
            addr: addr.to_string(),
        })
    }

    /// One snapshot.
    pub async fn get(&mut self) -> Result<StatsSnapshot, ClientError> {
        let request = StatsRequest {
            protocol_version: PROTOCOL_VERSION,
        };
        self.inner
            .get_stats(request)
            .await
            .map(Response::into_inner)
            .map_err(|status| self.status(status))
    }

    /// A snapshot every `interval_ms` (0 = server default) until dropped.
    pub async fn watch(
        &mut self,
        interval_ms: u32,
    ) -> Result<Streaming<StatsSnapshot>, ClientError> {
        let request = WatchStatsRequest {
            protocol_version: PROTOCOL_VERSION,
            interval_ms,
        };
        self.inner
            .watch_stats(request)
            .await
            .map(Response::into_inner)
            .map_err(|status| self.status(status))
    }

    /// Turn a status into an error naming this server.
    pub fn status(&self, status: Status) -> ClientError {
        ClientError::Status {
            addr: self.addr.clone(),
            status,
        }
    }
}
