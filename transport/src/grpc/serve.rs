//! How every skild server runs: its own gRPC services plus the standard ones every server
//! carries — `grpc.health.v1.Health` (SERVING per service), server reflection v1 (so grpcurl can
//! list and call it), the `skild.v1.Stats` service over a [`StatsHub`] — and a Prometheus text
//! `/metrics` endpoint on a separate address with the same figures. Shutdown is graceful: on
//! the [`Shutdown`] signal health turns NOT_SERVING, listeners close, streams end, and open
//! connections get a grace period to drain.

use super::flow::{CONNECTION_WINDOW, STREAM_WINDOW};
use super::metrics::serve_metrics;
pub use super::shutdown::{shutdown_signal, Shutdown};
use super::stats::{stats_service, StatsHub};
pub use super::tls::endpoint_url;
use super::tls::Tls;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tonic::body::Body;
use tonic::codegen::{http, Service};
use tonic::server::NamedService;
use tonic::service::Routes;
use tonic::transport::server::TcpIncoming;
use tonic_health::server::HealthReporter;
use tonic_health::ServingStatus;

/// Why a server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A listener could not be bound.
    #[error("cannot bind the {what} address {addr}: {source}")]
    Bind {
        /// `gRPC` or `metrics`.
        what: &'static str,
        /// The address asked for.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The reflection service rejected the descriptor sets (a build defect).
    #[error("server reflection: {0}")]
    Reflection(String),
    /// The gRPC server failed while serving.
    #[error("gRPC server on {addr}: {source}")]
    Serve {
        /// The bound address.
        addr: SocketAddr,
        /// What tonic reported.
        source: tonic::transport::Error,
    },
    /// The server task panicked or was cancelled.
    #[error("gRPC server task on {addr}: {why}")]
    Task {
        /// The bound address.
        addr: SocketAddr,
        /// The join error.
        why: String,
    },
}

/// The role's own gRPC services, with their names for the health service.
#[derive(Debug, Default)]
pub struct ServiceSet {
    routes: Routes,
    names: Vec<&'static str>,
}

impl ServiceSet {
    /// No services yet.
    pub fn new() -> Self {
        ServiceSet::default()
    }

    /// Add a generated tonic server (e.g. `ModelServerServer::new(..)`).
    pub fn with<S>(mut self, svc: S) -> Self
    where
        S: Service<http::Request<Body>, Response = http::Response<Body>, Error = Infallible>
            + NamedService
            + Clone
            + Send
            + Sync
            + 'static,
        S::Future: Send + 'static,
    {
        self.names.push(S::NAME);
        self.routes = self.routes.add_service(svc);
        self
    }

    /// Fully qualified names of the services added so far.
    pub fn names(&self) -> &[&'static str] {
        &self.names
    }
}

/// Where and how to serve.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeConfig {
    /// gRPC address (port 0 = any free port).
    pub grpc_addr: SocketAddr,
    /// Prometheus `/metrics` address (port 0 = any free port); `None` = no metrics endpoint.
    pub metrics_addr: Option<SocketAddr>,
    /// How long open connections may take to drain after shutdown before they are cut.
    pub grace: Duration,
    /// Mutual TLS on the gRPC address (`None` = plain text); `/metrics` stays plain HTTP.
    pub tls: Option<Tls>,
}

impl ServeConfig {
    /// Serve gRPC on `grpc_addr`, metrics on `metrics_addr`, with a 2 s grace period.
    pub fn new(grpc_addr: SocketAddr, metrics_addr: Option<SocketAddr>) -> Self {
        ServeConfig {
            grpc_addr,
            metrics_addr,
            grace: Duration::from_secs(2),
            tls: None,
        }
    }

    /// The same with mutual TLS on the gRPC address when `tls` is given.
    pub fn with_tls(mut self, tls: Option<Tls>) -> Self {
        self.tls = tls;
        self
    }
}

/// A server running on the current tokio runtime.
#[derive(Debug)]
pub struct RunningServer {
    grpc_addr: SocketAddr,
    metrics_addr: Option<SocketAddr>,
    health: HealthReporter,
    shutdown: Shutdown,
    grace: Duration,
    grpc: JoinHandle<Result<(), tonic::transport::Error>>,
    metrics: Option<JoinHandle<()>>,
}

impl RunningServer {
    /// The bound gRPC address (with the port chosen for port 0).
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc_addr
    }

    /// The bound `/metrics` address, if any.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.metrics_addr
    }

    /// The health reporter, to mark a service NOT_SERVING while it cannot work.
    pub fn health(&self) -> &HealthReporter {
        &self.health
    }

    /// The server's shutdown signal.
    pub fn shutdown_signal(&self) -> &Shutdown {
        &self.shutdown
    }

    /// Wait until the shutdown signal fires (or the server fails), then drain with the grace
    /// period and stop.
    pub async fn stopped(mut self) -> Result<(), ServeError> {
        let addr = self.grpc_addr;
        let joined = tokio::select! {
            joined = &mut self.grpc => Some(joined),
            _ = self.shutdown.wait() => None,
        };
        let joined = match joined {
            Some(j) => j,
            None => match tokio::time::timeout(self.grace, &mut self.grpc).await {
                Ok(j) => j,
                Err(_) => {
                    tracing::warn!(%addr, grace = ?self.grace, "connections still open after the grace period; cutting them");
                    self.grpc.abort();
                    Ok(Ok(()))
                }
            },
        };
        self.shutdown.trigger();
        if let Some(metrics) = self.metrics.take() {
            let _ = metrics.await;
        }
        match joined {
            Ok(Ok(())) => Ok(()),
            Ok(Err(source)) => Err(ServeError::Serve { addr, source }),
            Err(e) => Err(ServeError::Task {
                addr,
                why: e.to_string(),
            }),
        }
    }

    /// Trigger shutdown and wait until stopped.
    pub async fn shutdown(self) -> Result<(), ServeError> {
        self.shutdown.trigger();
        self.stopped().await
    }
}

/// Bind and serve `services` plus health, reflection and Stats over `stats` (and `/metrics` when
/// configured) on the current tokio runtime, until `shutdown` fires.
pub async fn serve(
    config: &ServeConfig,
    services: ServiceSet,
    stats: StatsHub,
    shutdown: Shutdown,
) -> Result<RunningServer, ServeError> {
    let grpc_listener = TcpListener::bind(config.grpc_addr)
        .await
        .map_err(|source| ServeError::Bind {
            what: "gRPC",
            addr: config.grpc_addr,
            source,
        })?;
    let grpc_addr = grpc_listener
        .local_addr()
        .map_err(|source| ServeError::Bind {
            what: "gRPC",
            addr: config.grpc_addr,
            source,
        })?;
    let metrics_listener = match config.metrics_addr {
        Some(addr) => Some(
            TcpListener::bind(addr)
                .await
                .map_err(|source| ServeError::Bind {
                    what: "metrics",
                    addr,
                    source,
                })?,
        ),
        None => None,
    };
    let metrics_addr = match &metrics_listener {
        Some(l) => Some(l.local_addr().map_err(|source| {
            ServeError::Bind {
                what: "metrics",
                addr: config
                    .metrics_addr
                    .expect("metrics listener implies an address"),
                source,
            }
        })?),
        None => None,
    };

    let (health, health_service) = tonic_health::server::health_reporter();
    let stats_server = stats_service(stats.clone(), shutdown.clone());
    let mut served: Vec<&'static str> = services.names.clone();
    served.push(stats_server_name());
    for name in &served {
        health
            .set_service_status(*name, ServingStatus::Serving)
            .await;
    }
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(skild_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| ServeError::Reflection(e.to_string()))?;
    let routes = services
        .routes
        .add_service(health_service)
        .add_service(reflection)
        .add_service(stats_server);

    let drain = {
        let shutdown = shutdown.clone();
        let health = health.clone();
        async move {
            shutdown.wait().await;
            health
                .set_service_status("", ServingStatus::NotServing)
                .await;
            for name in served {
                health
                    .set_service_status(name, ServingStatus::NotServing)
                    .await;
            }
        }
    };
    let router = tonic::transport::Server::builder()
        .initial_stream_window_size(STREAM_WINDOW)
        .initial_connection_window_size(CONNECTION_WINDOW)
        .add_routes(routes);
    let grpc = match &config.tls {
        None => {
            let incoming = TcpIncoming::from(grpc_listener).with_nodelay(Some(true));
            tokio::spawn(router.serve_with_incoming_shutdown(incoming, drain))
        }
        Some(tls) => {
            let incoming = super::tls::incoming(grpc_listener, tls);
            tokio::spawn(router.serve_with_incoming_shutdown(incoming, drain))
        }
    };
    let metrics = metrics_listener
        .map(|listener| tokio::spawn(serve_metrics(listener, stats, shutdown.clone())));
    tracing::info!(%grpc_addr, metrics = ?metrics_addr, tls = config.tls.is_some(), "serving");
    Ok(RunningServer {
        grpc_addr,
        metrics_addr,
        health,
        shutdown,
        grace: config.grace,
        grpc,
        metrics,
    })
}

fn stats_server_name() -> &'static str {
    <skild_proto::v1::stats_server::StatsServer<super::stats::StatsService> as NamedService>::NAME
}
