//! Bytes that are not a message, sent from outside to every method of every skild gRPC
//! service, get INVALID_ARGUMENT naming the message and the decode error (never INTERNAL, which
//! would blame the server), and both servers — the learner's ingest with its actor registry, and
//! the model server — go on serving. 1 500 random byte strings per server, each one that prost
//! cannot decode as the method's request.

use prost::bytes::{Buf, BufMut};
use prost::Message;
use skild_model_server::{ModelServerConfig, RunningModelServer};
use skild_proto::v1::{
    GetWeightsRequest, JoinRequest, RenewRequest, ShipRequest, StatsRequest, WatchStatsRequest,
    WatchWeightsRequest, Weights,
};
use skild_proto::PROTOCOL_VERSION;
use skild_transport::grpc::probe::health;
use skild_transport::grpc::registry::RegistryService;
use skild_transport::grpc::serve::{serve, ServeConfig, ServiceSet, Shutdown};
use skild_transport::grpc::stats::{connect_channel, StatsHub};
use skild_transport::grpc::{GrpcIngest, IngestConfig};
use std::time::Duration;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::{Code, Status};
use tonic_health::pb::health_check_response::ServingStatus;

const WAIT: Duration = Duration::from_secs(10);
const PER_SERVER: usize = 1500;

/// Raw bytes as one gRPC message: what a broken or hostile peer can put on the wire.
#[derive(Debug, Clone, Copy, Default)]
struct RawCodec;

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> RawCodec {
        RawCodec
    }
    fn decoder(&mut self) -> RawCodec {
        RawCodec
    }
}

impl Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Status> {
        let v = src.chunk().to_vec();
        src.advance(v.len());
        Ok(Some(v))
    }
}

/// One method: its path, its request's name, and whether bytes decode as that request.
struct Method {
    path: &'static str,
    request: &'static str,
    decodes: fn(&[u8]) -> bool,
}

fn method<M: Message + Default>(path: &'static str, request: &'static str) -> Method {
    Method {
        path,
        request,
        decodes: |b| M::decode(b).is_ok(),
    }
}

/// Deterministic random bytes (xorshift64*), 1..=300 long.
struct Garbage(u64);

impl Garbage {
    fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    /// Random bytes that are not a valid `m` request.
    fn undecodable(&mut self, m: &Method) -> Vec<u8> {
        loop {
            let len = 1 + (self.next_u64() % 300) as usize;
            let bytes: Vec<u8> = (0..len).map(|_| self.next_u64() as u8).collect();
            if !(m.decodes)(&bytes) {
                return bytes;
            }
        }
    }
}

/// Send `bytes` as the one request message of `path`; the status the call ends with (OK if the
/// server answered without an error).
async fn call(channel: &tonic::transport::Channel, path: &'static str, bytes: Vec<u8>) -> Status {
    let mut grpc = tonic::client::Grpc::new(channel.clone());
    grpc.ready().await.unwrap();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(path);
    let request = tonic::Request::new(tokio_stream::iter(vec![bytes]));
    let mut replies = match grpc.streaming(request, path, RawCodec).await {
        Ok(r) => r.into_inner(),
        Err(status) => return status,
    };
    match replies.message().await {
        Ok(_) => Status::ok("answered"),
        Err(status) => status,
    }
}

/// `PER_SERVER` garbage requests spread over `methods` of the server at `addr`; each must be
/// INVALID_ARGUMENT naming the request message and saying it is not a valid message.
async fn flood(addr: &str, methods: &[Method], seed: u64) {
    let channel = connect_channel(addr, WAIT).await.unwrap();
    let mut garbage = Garbage(seed);
    for i in 0..PER_SERVER {
        let m = &methods[i % methods.len()];
        let bytes = garbage.undecodable(m);
        let status = call(&channel, m.path, bytes.clone()).await;
        assert_eq!(
            status.code(),
            Code::InvalidArgument,
            "{} with {bytes:02x?}: {status:?}",
            m.path
        );
        let want = format!("{}: not a valid message: ", m.request);
        assert!(
            status.message().starts_with(&want),
            "{}: the refusal names {} and the decode error: {}",
            m.path,
            m.request,
            status.message()
        );
    }
}

fn stats_methods() -> [Method; 2] {
    [
        method::<StatsRequest>("/skild.v1.Stats/GetStats", "StatsRequest"),
        method::<WatchStatsRequest>("/skild.v1.Stats/WatchStats", "WatchStatsRequest"),
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_gets_invalid_argument_on_every_method_and_both_servers_keep_serving() {
    // The learner's side: ingest and actor registry on one address, Stats and health on another.
    let registry = RegistryService::open(8, Duration::from_secs(60), None).unwrap();
    let ingest = tokio::task::spawn_blocking(move || {
        GrpcIngest::bind_with_registry(
            ([127, 0, 0, 1], 0).into(),
            IngestConfig::default(),
            Some(registry),
        )
        .unwrap()
    })
    .await
    .unwrap();
    let ingest_addr = ingest.local_addr().to_string();
    let stop = Shutdown::new();
    let learner_stats = serve(
        &ServeConfig::new(([127, 0, 0, 1], 0).into(), None),
        ServiceSet::new(),
        StatsHub::new(),
        stop.clone(),
    )
    .await
    .unwrap();
    let learner_stats_addr = learner_stats.grpc_addr().to_string();
    let model = RunningModelServer::start(
        &ModelServerConfig::new(([127, 0, 0, 1], 0).into(), None),
        stop.clone(),
    )
    .await
    .unwrap();
    let model_addr = model.grpc_addr().to_string();

    let learner_methods = [
        method::<ShipRequest>("/skild.v1.TransitionIngest/Ship", "ShipRequest"),
        method::<JoinRequest>("/skild.v1.ActorRegistry/Join", "JoinRequest"),
        method::<RenewRequest>("/skild.v1.ActorRegistry/Renew", "RenewRequest"),
    ];
    flood(&ingest_addr, &learner_methods, 0x5eed_0001).await;
    flood(&learner_stats_addr, &stats_methods(), 0x5eed_0002).await;
    let model_methods = [
        method::<Weights>("/skild.v1.ModelServer/PublishWeights", "Weights"),
        method::<WatchWeightsRequest>("/skild.v1.ModelServer/WatchWeights", "WatchWeightsRequest"),
        method::<GetWeightsRequest>("/skild.v1.ModelServer/GetWeights", "GetWeightsRequest"),
    ]
    .into_iter()
    .chain(stats_methods())
    .collect::<Vec<_>>();
    flood(&model_addr, &model_methods, 0x5eed_0003).await;

    // Still serving: health, and well-formed calls answered as before.
    for (addr, service) in [
        (&learner_stats_addr, "skild.v1.Stats"),
        (&model_addr, "skild.v1.ModelServer"),
        (&model_addr, "skild.v1.Stats"),
    ] {
        assert_eq!(
            health(addr, service, WAIT, None).await.unwrap(),
            ServingStatus::Serving,
            "{addr} {service}"
        );
    }
    let channel = connect_channel(&ingest_addr, WAIT).await.unwrap();
    let mut registry = skild_proto::v1::actor_registry_client::ActorRegistryClient::new(channel);
    let joined = registry
        .join(JoinRequest {
            protocol_version: PROTOCOL_VERSION,
            sender_epoch: 1,
            ..JoinRequest::default()
        })
        .await
        .expect("a well-formed Join after the garbage")
        .into_inner();
    assert_eq!(joined.protocol_version, PROTOCOL_VERSION);
    let channel = connect_channel(&model_addr, WAIT).await.unwrap();
    let mut weights = skild_proto::v1::model_server_client::ModelServerClient::new(channel);
    let none = weights
        .get_weights(GetWeightsRequest {
            protocol_version: PROTOCOL_VERSION,
            version: 0,
        })
        .await
        .unwrap_err();
    assert_eq!(
        none.code(),
        Code::NotFound,
        "no weights published: {none:?}"
    );

    stop.trigger();
    model.stopped().await.unwrap();
    learner_stats.stopped().await.unwrap();
    tokio::task::spawn_blocking(move || drop(ingest))
        .await
        .unwrap();
}
