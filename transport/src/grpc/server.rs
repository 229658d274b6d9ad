//! A stand-alone ingest server on its own tokio runtime: binds, serves `TransitionIngest`, and is
//! itself the [`TransitionReceiver`]. For tests, `skild bench transport` and roles that do not run
//! a tonic server of their own (the learner mounts [`super::ingest_service`] instead).

use super::ingest::{ingest_service, IngestConfig, IngestReceiver, StreamCounters};
use super::registry::RegistryService;
use super::tls::Tls;
use skild_core::transition::TransitionBatch;
use skild_core::transport::{BatchId, TransitionReceiver, TransportError};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::sync::oneshot;

use super::flow::{CONNECTION_WINDOW, STREAM_WINDOW};

/// A running ingest server.
#[derive(Debug)]
pub struct GrpcIngest {
    receiver: Option<IngestReceiver>,
    addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    runtime: Option<tokio::runtime::Runtime>,
}

impl GrpcIngest {
    /// Bind `addr` (port 0 = any free port) and serve in plain text.
    pub fn bind(addr: SocketAddr, config: IngestConfig) -> Result<Self, TransportError> {
        GrpcIngest::bind_full(addr, config, None, None)
    }

    /// Bind `addr` and serve, with mutual TLS when `tls` is given (actors without a certificate
    /// signed by its CA are refused at the handshake, and logged).
    pub fn bind_tls(
        addr: SocketAddr,
        config: IngestConfig,
        tls: Option<&Tls>,
    ) -> Result<Self, TransportError> {
        GrpcIngest::bind_full(addr, config, tls, None)
    }

    /// As [`Self::bind`], also serving `registry` (actor ids handed out at connect time) on
    /// the same address, so an actor needs only the learner's ingest address.
    pub fn bind_with_registry(
        addr: SocketAddr,
        config: IngestConfig,
        registry: Option<RegistryService>,
    ) -> Result<Self, TransportError> {
        GrpcIngest::bind_full(addr, config, None, registry)
    }

    /// Bind `addr` and serve the ingest, the actor registry when given, with mutual TLS when
    /// `tls` is given.
    pub fn bind_full(
        addr: SocketAddr,
        config: IngestConfig,
        tls: Option<&Tls>,
        registry: Option<RegistryService>,
    ) -> Result<Self, TransportError> {
        let link = |why: String| TransportError::Link {
            peer: addr.to_string(),
            why,
        };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("ingest-grpc")
            .enable_all()
            .build()
            .map_err(|e| link(format!("tokio runtime: {e}")))?;
        let listener = runtime
            .block_on(tokio::net::TcpListener::bind(addr))
            .map_err(|e| link(format!("bind: {e}")))?;
        let addr = listener
            .local_addr()
            .map_err(|e| link(format!("local_addr: {e}")))?;
        let (service, receiver) = ingest_service(config, runtime.handle().clone());
        let (stop, stopped) = oneshot::channel::<()>();
        let router = tonic::transport::Server::builder()
            .initial_stream_window_size(STREAM_WINDOW)
            .initial_connection_window_size(CONNECTION_WINDOW)
            .tcp_nodelay(true)
            .add_service(service)
            .add_optional_service(registry.map(RegistryService::server));
        let stopped = async {
            let _ = stopped.await;
        };
        let tls = tls.cloned();
        runtime.spawn(async move {
            let served = match tls {
                None => {
                    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
                    router.serve_with_incoming_shutdown(incoming, stopped).await
                }
                Some(tls) => {
                    let incoming = super::tls::incoming(listener, &tls);
                    router.serve_with_incoming_shutdown(incoming, stopped).await
                }
            };
            if let Err(e) = served {
                tracing::error!(error = %e, "ingest server stopped");
            }
        });
        Ok(GrpcIngest {
            receiver: Some(receiver),
            addr,
            stop: Some(stop),
            runtime: Some(runtime),
        })
    }

    /// The bound address (with the port chosen for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// See [`skild_core::transport::ledger::ReceiveLedger::restore`].
    pub fn restore_delivered(&self, id: skild_core::transport::BatchId) {
        if let Some(r) = &self.receiver {
            r.restore_delivered(id);
        }
    }

    /// Counters per actor id.
    pub fn counters(&self) -> HashMap<u32, StreamCounters> {
        self.receiver
            .as_ref()
            .map(IngestReceiver::counters)
            .unwrap_or_default()
    }

    /// Stop serving and drop every open stream and queued batch (like a learner that exits).
    pub fn shutdown(mut self) {
        self.stop_now();
    }

    fn stop_now(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        self.receiver = None;
        if let Some(rt) = self.runtime.take() {
            // Open Ship streams never end on their own; do not wait for them.
            rt.shutdown_timeout(Duration::from_millis(200));
        }
    }

    fn rx(&mut self) -> Result<&mut IngestReceiver, TransportError> {
        self.receiver
            .as_mut()
            .ok_or_else(|| TransportError::Closed("ingest server shut down".into()))
    }
}

impl Drop for GrpcIngest {
    fn drop(&mut self) {
        self.stop_now();
    }
}

impl TransitionReceiver for GrpcIngest {
    fn recv(&mut self) -> Result<TransitionBatch, TransportError> {
        self.rx()?.recv()
    }

    fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<TransitionBatch>, TransportError> {
        self.rx()?.recv_timeout(timeout)
    }

    fn try_recv(&mut self) -> Result<Option<TransitionBatch>, TransportError> {
        self.rx()?.try_recv()
    }

    fn ack(&mut self, id: BatchId) -> Result<(), TransportError> {
        self.rx()?.ack(id)
    }
}
