//! Clients of the model server: the learner's [`WeightsPublisher`] and the actor's
//! [`WeightsSubscriber`] (a background task that keeps the newest weights in a watch channel,
//! so an actor swaps them in between steps without ever blocking on the network).

use crate::store::Newest;
use crate::weights::{message_limit, Weights, DEFAULT_MAX_WEIGHTS_BYTES};
use skild_proto::v1::model_server_client::ModelServerClient;
use skild_proto::v1::{GetWeightsRequest, WatchWeightsRequest};
use skild_proto::PROTOCOL_VERSION;
use skild_transport::grpc::stats::connect_channel_tls;
use skild_transport::grpc::tls::{self, Tls};
use skild_transport::grpc::{ClientError, Shutdown};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tonic::transport::Channel;
use tonic::Code;

/// Retries with doubling backoff, for calls whose failure may be a passing network or restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    /// First wait.
    pub first: Duration,
    /// Longest wait.
    pub max: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            first: Duration::from_millis(50),
            max: Duration::from_secs(2),
        }
    }
}

impl Backoff {
    /// Wait before retry number `attempt` (0-based).
    pub fn delay(&self, attempt: u32) -> Duration {
        self.first
            .saturating_mul(1u32 << attempt.min(16))
            .min(self.max)
    }
}

/// Codes a publication is retried on: the server may be restarting or the link flapping. A
/// retry is safe because a repeated (version, CRC) is idempotent on the server.
fn retryable(code: Code) -> bool {
    // Cancelled: the connection closed under the call (the server restarted); the server
    // itself never cancels a publish, and a repeated publish of a stored version is accepted.
    matches!(
        code,
        Code::Unavailable
            | Code::Unknown
            | Code::DeadlineExceeded
            | Code::Aborted
            | Code::Cancelled
    )
}

fn model_client(channel: Channel, max_bytes: usize) -> ModelServerClient<Channel> {
    let limit = message_limit(max_bytes);
    ModelServerClient::new(channel)
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit)
}

/// The learner's side: publishes each new version, retrying passing failures.
#[derive(Debug, Clone)]
pub struct WeightsPublisher {
    client: ModelServerClient<Channel>,
    addr: String,
    /// Attempts per publication (at least 1).
    pub attempts: u32,
    /// Waits between attempts.
    pub backoff: Backoff,
    /// Deadline of one attempt.
    pub timeout: Duration,
}

impl WeightsPublisher {
    /// A publisher of `addr` (`HOST:PORT` or URL). Connects lazily: the server may start later.
    /// Call it inside a tokio runtime (the channel's connection task runs there).
    pub fn new(addr: &str) -> Result<Self, ClientError> {
        WeightsPublisher::new_tls(addr, None)
    }

    /// The same over mutual TLS when `tls` is given.
    pub fn new_tls(addr: &str, tls: Option<&Tls>) -> Result<Self, ClientError> {
        let endpoint = tls::endpoint(addr, tls)
            .map_err(|why| ClientError::BadAddress {
                addr: addr.to_string(),
                why,
            })?
            .connect_timeout(Duration::from_secs(5))
            .tcp_nodelay(true)
            .initial_stream_window_size(skild_transport::grpc::flow::STREAM_WINDOW)
            .initial_connection_window_size(skild_transport::grpc::flow::CONNECTION_WINDOW);
        Ok(WeightsPublisher {
            client: model_client(endpoint.connect_lazy(), DEFAULT_MAX_WEIGHTS_BYTES),
            addr: addr.to_string(),
            attempts: 8,
            backoff: Backoff::default(),
            timeout: Duration::from_secs(60),
        })
    }

    /// Publish `weights`; returns the server's newest version afterwards. Errors other than
    /// passing link failures (a stale version, a bad payload) are returned at once.
    pub async fn publish(&mut self, weights: &Weights) -> Result<u64, ClientError> {
        let mut attempt = 0;
        loop {
            let mut request = tonic::Request::new(weights.to_proto());
            request.set_timeout(self.timeout);
            match self.client.publish_weights(request).await {
                Ok(reply) => return Ok(reply.into_inner().newest_version),
                Err(status) if retryable(status.code()) && attempt + 1 < self.attempts.max(1) => {
                    tracing::warn!(version = weights.version, attempt, error = %status.message(), addr = %self.addr, "publish failed; retrying");
                    tokio::time::sleep(self.backoff.delay(attempt)).await;
                    attempt += 1;
                }
                Err(status) => {
                    return Err(ClientError::Status {
                        addr: self.addr.clone(),
                        status,
                    })
                }
            }
        }
    }

    /// Fetch version `version` (0 = newest).
    pub async fn get(&mut self, version: u64) -> Result<Weights, ClientError> {
        let reply = self
            .client
            .get_weights(GetWeightsRequest {
                protocol_version: PROTOCOL_VERSION,
                version,
            })
            .await
            .map_err(|status| ClientError::Status {
                addr: self.addr.clone(),
                status,
            })?;
        Weights::from_proto(reply.into_inner(), DEFAULT_MAX_WEIGHTS_BYTES).map_err(|status| {
            ClientError::Status {
                addr: self.addr.clone(),
                status,
            }
        })
    }
}

/// Settings of a [`WeightsSubscriber`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SubscriberConfig {
    /// Name the server logs and counts (`actor-3`).
    pub name: String,
    /// Deadline of one connection attempt.
    pub connect_timeout: Duration,
    /// Waits between reconnects.
    pub backoff: Backoff,
    /// Largest payload accepted (bytes).
    pub max_bytes: usize,
    /// Mutual TLS to the model server (`None` = plain text).
    pub tls: Option<Tls>,
}

impl SubscriberConfig {
    /// Defaults for subscriber `name`.
    pub fn new(name: impl Into<String>) -> Self {
        SubscriberConfig {
            name: name.into(),
            connect_timeout: Duration::from_secs(5),
            backoff: Backoff::default(),
            max_bytes: DEFAULT_MAX_WEIGHTS_BYTES,
            tls: None,
        }
    }
}

/// An actor's view of the newest weights, kept current by a background task that connects,
/// watches, validates each version and reconnects with backoff.
#[derive(Debug)]
pub struct WeightsSubscriber {
    newest: watch::Receiver<Newest>,
    stop: Shutdown,
    connects: Arc<AtomicU64>,
    task: Option<tokio::task::JoinHandle<()>>,
    runtime: Option<tokio::runtime::Runtime>,
}

impl WeightsSubscriber {
    /// Start watching `addr` on the runtime `handle`.
    pub fn spawn(addr: &str, config: SubscriberConfig, handle: &tokio::runtime::Handle) -> Self {
        let (tx, newest) = watch::channel(None);
        let stop = Shutdown::new();
        let connects = Arc::new(AtomicU64::new(0));
        let task = handle.spawn(watch_loop(
            addr.to_string(),
            config,
            tx,
            stop.clone(),
            connects.clone(),
        ));
        WeightsSubscriber {
            newest,
            stop,
            connects,
            task: Some(task),
            runtime: None,
        }
    }

    /// Start watching `addr` on a runtime of its own (for synchronous actors).
    pub fn start(addr: &str, config: SubscriberConfig) -> std::io::Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name(format!("{}-weights", config.name))
            .enable_all()
            .build()?;
        let mut subscriber = WeightsSubscriber::spawn(addr, config, runtime.handle());
        subscriber.runtime = Some(runtime);
        Ok(subscriber)
    }

    /// A receiver of the newest weights (`None` until the first arrives); `has_changed` tells an
    /// actor between steps whether to swap.
    pub fn receiver(&self) -> watch::Receiver<Newest> {
        self.newest.clone()
    }

    /// The newest weights received so far.
    pub fn newest(&self) -> Newest {
        self.newest.borrow().clone()
    }

    /// Version of the newest weights received (0 = none yet).
    pub fn version(&self) -> u64 {
        self.newest.borrow().as_ref().map_or(0, |w| w.version)
    }

    /// Watch streams opened so far (1 + reconnects).
    pub fn connects(&self) -> u64 {
        self.connects.load(Ordering::SeqCst)
    }

    /// Stop the background task.
    pub fn stop(mut self) {
        self.stop_now();
    }

    fn stop_now(&mut self) {
        self.stop.trigger();
        if let Some(task) = self.task.take() {
            task.abort();
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_background();
        }
    }
}

impl Drop for WeightsSubscriber {
    fn drop(&mut self) {
        self.stop_now();
    }
}

/// Connect, watch, reconnect — until `stop`.
async fn watch_loop(
    addr: String,
    config: SubscriberConfig,
    tx: watch::Sender<Newest>,
    stop: Shutdown,
    connects: Arc<AtomicU64>,
) {
    let mut failures = 0u32;
    loop {
        let result = tokio::select! {
            r = watch_once(&addr, &config, &tx, &connects, &mut failures) => r,
            _ = stop.wait() => return,
        };
        let why = match result {
            Ok(()) => "the server ended the stream".to_string(),
            Err(e) => e.to_string(),
        };
        let delay = config.backoff.delay(failures);
        tracing::debug!(subscriber = %config.name, %addr, error = %why, ?delay, "weights watch lost; reconnecting");
        failures = failures.saturating_add(1);
        tokio::select! {
            _ = tokio::time::sleep(delay) => {}
            _ = stop.wait() => return,
        }
    }
}

/// One watch stream: every valid, newer version goes to `tx`.
async fn watch_once(
    addr: &str,
    config: &SubscriberConfig,
    tx: &watch::Sender<Newest>,
    connects: &AtomicU64,
    failures: &mut u32,
) -> Result<(), ClientError> {
    let status = |status| ClientError::Status {
        addr: addr.to_string(),
        status,
    };
    let channel = connect_channel_tls(addr, config.connect_timeout, config.tls.as_ref()).await?;
    let have_version = tx.borrow().as_ref().map_or(0, |w| w.version);
    let mut stream = model_client(channel, config.max_bytes)
        .watch_weights(WatchWeightsRequest {
            protocol_version: PROTOCOL_VERSION,
            subscriber: config.name.clone(),
            have_version,
        })
        .await
        .map_err(status)?
        .into_inner();
    connects.fetch_add(1, Ordering::SeqCst);
    *failures = 0;
    while let Some(pb) = stream.message().await.map_err(status)? {
        // A corrupt or malformed version is dropped and the stream reopened: the server sends
        // the newest again on reconnect.
        let weights = Weights::from_proto(pb, config.max_bytes).map_err(status)?;
        let have = tx.borrow().as_ref().map_or(0, |w| w.version);
        if weights.version > have {
            tx.send_replace(Some(Arc::new(weights)));
        }
    }
    Ok(())
}
