//! The tonic `skild.v1.ModelServer` service over a [`WeightStore`].
//!
//! `WatchWeights` runs one task per subscriber that waits on the store's watch channel and sends
//! through a one-slot queue: while a subscriber is still taking version v, newer versions only
//! replace each other in the channel, so it skips to the newest and the publisher never waits.

use crate::store::WeightStore;
use crate::weights::{message_limit, Weights};
use skild_proto::v1::model_server_server::{ModelServer, ModelServerServer};
use skild_proto::v1::{
    GetWeightsRequest, PublishWeightsReply, WatchWeightsRequest, Weights as PbWeights,
};
use skild_proto::{check_version, PROTOCOL_VERSION};
use skild_transport::grpc::{Shutdown, StatsHub};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

/// `skild.v1.ModelServer`: validates and stores publications, streams the newest to watchers,
/// and keeps the model server's stats (weight version, subscribers, uptime) current.
#[derive(Debug, Clone)]
pub struct ModelService {
    store: Arc<WeightStore>,
    max_bytes: usize,
    stats: StatsHub,
    subscribers: Arc<AtomicU32>,
    shutdown: Shutdown,
}

impl ModelService {
    /// Serve `store`, accepting payloads up to `max_bytes`, reporting into `stats`; watch streams
    /// end when `shutdown` fires.
    pub fn new(
        store: Arc<WeightStore>,
        max_bytes: usize,
        stats: StatsHub,
        shutdown: Shutdown,
    ) -> Self {
        let service = ModelService {
            store,
            max_bytes,
            stats,
            subscribers: Arc::new(AtomicU32::new(0)),
            shutdown,
        };
        service.refresh_stats();
        service
    }

    /// The tonic server, with message limits raised to fit `max_bytes` of weights.
    pub fn into_server(self) -> ModelServerServer<ModelService> {
        let limit = message_limit(self.max_bytes);
        ModelServerServer::new(self)
            .max_decoding_message_size(limit)
            .max_encoding_message_size(limit)
    }

    /// Subscribers with an open `WatchWeights` stream.
    pub fn subscribers(&self) -> u32 {
        self.subscribers.load(Ordering::SeqCst)
    }

    /// Put the current weight version, subscriber count and uptime into the stats snapshot.
    pub fn refresh_stats(&self) {
        let newest = self.store.newest();
        let subscribers = self.subscribers();
        let uptime = self.stats.uptime_s();
        self.stats.update(|s| {
            s.weight_version = newest.as_ref().map_or(0, |w| w.version);
            s.env_steps = newest.as_ref().map_or(0, |w| w.env_steps);
            s.actors_connected = subscribers;
            s.uptime_s = uptime;
        });
    }
}

/// Counts one open watch stream; the count drops when the stream's task ends.
struct SubscriberGuard {
    service: ModelService,
    name: String,
}

impl SubscriberGuard {
    fn new(service: ModelService, name: String) -> Self {
        let n = service.subscribers.fetch_add(1, Ordering::SeqCst) + 1;
        tracing::info!(subscriber = %name, subscribers = n, "weights subscriber connected");
        service.refresh_stats();
        SubscriberGuard { service, name }
    }
}

impl Drop for SubscriberGuard {
    fn drop(&mut self) {
        let n = self.service.subscribers.fetch_sub(1, Ordering::SeqCst) - 1;
        tracing::info!(subscriber = %self.name, subscribers = n, "weights subscriber left");
        self.service.refresh_stats();
    }
}

#[tonic::async_trait]
impl ModelServer for ModelService {
    async fn publish_weights(
        &self,
        request: Request<PbWeights>,
    ) -> Result<Response<PublishWeightsReply>, Status> {
        let weights = Weights::from_proto(request.into_inner(), self.max_bytes)?;
        let version = weights.version;
        let outcome = self.store.publish(weights)?;
        tracing::debug!(version, ?outcome, "weights published");
        self.refresh_stats();
        Ok(Response::new(PublishWeightsReply {
            protocol_version: PROTOCOL_VERSION,
            newest_version: self.store.newest().map_or(0, |w| w.version),
        }))
    }

    type WatchWeightsStream = ReceiverStream<Result<PbWeights, Status>>;

    async fn watch_weights(
        &self,
        request: Request<WatchWeightsRequest>,
    ) -> Result<Response<Self::WatchWeightsStream>, Status> {
        let request = request.into_inner();
        check_version("WatchWeightsRequest", request.protocol_version)?;
        let name = if request.subscriber.is_empty() {
            "anonymous".to_string()
        } else {
            request.subscriber
        };
        let mut newest = self.store.subscribe();
        let mut have = request.have_version;
        let (tx, rx) = mpsc::channel(1);
        let guard = SubscriberGuard::new(self.clone(), name);
        let shutdown = self.shutdown.clone();
        tokio::spawn(async move {
            let _guard = guard;
            loop {
                let next = newest
                    .borrow_and_update()
                    .as_ref()
                    .filter(|w| w.version > have)
                    .cloned();
                if let Some(weights) = next {
                    let sent = tokio::select! {
                        sent = tx.send(Ok(weights.to_proto())) => sent,
                        _ = shutdown.wait() => return,
                    };
                    if sent.is_err() {
                        return;
                    }
                    have = weights.version;
                    continue;
                }
                tokio::select! {
                    changed = newest.changed() => if changed.is_err() { return },
                    _ = tx.closed() => return,
                    _ = shutdown.wait() => return,
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn get_weights(
        &self,
        request: Request<GetWeightsRequest>,
    ) -> Result<Response<PbWeights>, Status> {
        let request = request.into_inner();
        check_version("GetWeightsRequest", request.protocol_version)?;
        let weights = self.store.get(request.version)?;
        Ok(Response::new(weights.to_proto()))
    }
}
