//! Loopback (127.0.0.1, port 0) tests of the model server against the contract in skild.proto.

use crate::client::{SubscriberConfig, WeightsPublisher, WeightsSubscriber};
use crate::server::{ModelServerConfig, RunningModelServer};
use crate::weights::{synthetic_safetensors, Weights};
use prost::bytes::Bytes;
use skild_proto::v1::model_server_client::ModelServerClient;
use skild_proto::v1::{GetWeightsRequest, WatchWeightsRequest, Weights as PbWeights};
use skild_proto::PROTOCOL_VERSION;
use skild_transport::grpc::probe::{health, http_get, list_services};
use skild_transport::grpc::stats::connect_channel;
use skild_transport::grpc::{Shutdown, StatsClient};
use std::time::Duration;
use tonic::transport::Channel;
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;

const WAIT: Duration = Duration::from_secs(20);

fn loopback() -> std::net::SocketAddr {
    ([127, 0, 0, 1], 0).into()
}

async fn start_with(config: ModelServerConfig) -> RunningModelServer {
    RunningModelServer::start(&config, Shutdown::new())
        .await
        .expect("model server starts")
}

async fn start() -> RunningModelServer {
    start_with(ModelServerConfig::new(loopback(), Some(loopback()))).await
}

async fn raw(server: &RunningModelServer) -> ModelServerClient<Channel> {
    let channel = connect_channel(&server.grpc_addr().to_string(), WAIT)
        .await
        .unwrap();
    ModelServerClient::new(channel)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20)
}

fn weights(version: u64) -> Weights {
    Weights::new(
        version,
        version * 10,
        version * 100,
        synthetic_safetensors(256, version as u32),
    )
}

async fn publish(
    client: &mut ModelServerClient<Channel>,
    pb: PbWeights,
) -> Result<u64, tonic::Status> {
    client
        .publish_weights(pb)
        .await
        .map(|r| r.into_inner().newest_version)
}

fn watch_request(have_version: u64) -> WatchWeightsRequest {
    WatchWeightsRequest {
        protocol_version: PROTOCOL_VERSION,
        subscriber: "test".into(),
        have_version,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_subscriber_gets_the_newest_version_at_once() {
    let server = start().await;
    let mut client = raw(&server).await;
    for v in 1..=3 {
        publish(&mut client, weights(v).to_proto()).await.unwrap();
    }
    let mut stream = client
        .watch_weights(watch_request(0))
        .await
        .unwrap()
        .into_inner();
    let first = stream.message().await.unwrap().unwrap();
    assert_eq!(first.version, 3);
    assert_eq!(Weights::from_proto(first, 1 << 20).unwrap(), weights(3));

    // A subscriber that already has the newest gets nothing until the next version.
    let mut up_to_date = client
        .watch_weights(watch_request(3))
        .await
        .unwrap()
        .into_inner();
    publish(&mut client, weights(4).to_proto()).await.unwrap();
    assert_eq!(up_to_date.message().await.unwrap().unwrap().version, 4);
    assert_eq!(stream.message().await.unwrap().unwrap().version, 4);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn versions_reach_subscribers_in_increasing_order_ending_at_the_newest() {
    let server = start().await;
    let mut client = raw(&server).await;
    let mut stream = client
        .watch_weights(watch_request(0))
        .await
        .unwrap()
        .into_inner();
    let publisher = {
        let mut client = client.clone();
        tokio::spawn(async move {
            for v in 1..=30 {
                publish(&mut client, weights(v).to_proto()).await.unwrap();
            }
        })
    };
    let mut seen = Vec::new();
    while seen.last() != Some(&30) {
        let w = tokio::time::timeout(WAIT, stream.message())
            .await
            .expect("the newest version arrives")
            .unwrap()
            .unwrap();
        seen.push(w.version);
    }
    publisher.await.unwrap();
    assert!(seen.windows(2).all(|p| p[0] < p[1]), "{seen:?}");
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_and_conflicting_versions_are_rejected_and_repeats_are_idempotent() {
    let server = start().await;
    let mut client = raw(&server).await;
    assert_eq!(
        publish(&mut client, weights(5).to_proto()).await.unwrap(),
        5
    );

    let stale = publish(&mut client, weights(3).to_proto())
        .await
        .unwrap_err();
    assert_eq!(stale.code(), Code::FailedPrecondition);
    assert!(
        stale
            .message()
            .contains("Weights.version = 3 is not newer than the newest version 5"),
        "{}",
        stale.message()
    );

    // A resend of the same (version, bytes) — a retry after a lost reply — is accepted.
    assert_eq!(
        publish(&mut client, weights(5).to_proto()).await.unwrap(),
        5
    );

    let other_bytes = Weights::new(5, 0, 0, synthetic_safetensors(256, 99));
    let conflict = publish(&mut client, other_bytes.to_proto())
        .await
        .unwrap_err();
    assert_eq!(conflict.code(), Code::FailedPrecondition);
    assert!(
        conflict
            .message()
            .contains("Weights.version = 5 is already held"),
        "{}",
        conflict.message()
    );
    assert_eq!(server.store().versions(), vec![5]);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_publications_are_rejected_naming_the_problem() {
    let mut config = ModelServerConfig::new(loopback(), None);
    config.max_weights_bytes = 4096;
    let server = start_with(config).await;
    let mut client = raw(&server).await;

    let mut bad_crc = weights(1).to_proto();
    bad_crc.crc32c ^= 1;
    let e = publish(&mut client, bad_crc).await.unwrap_err();
    assert_eq!(e.code(), Code::DataLoss, "{e:?}");
    assert!(
        e.message().starts_with("Weights.crc32c = "),
        "{}",
        e.message()
    );

    let mut bad_version = weights(1).to_proto();
    bad_version.protocol_version = 9;
    let e = publish(&mut client, bad_version).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(
        e.message().contains("Weights.protocol_version = 9"),
        "{}",
        e.message()
    );

    let junk = Weights::new(
        1,
        0,
        0,
        Bytes::from_static(b"definitely not a safetensors file"),
    );
    let e = publish(&mut client, junk.to_proto()).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(
        e.message().contains("is not a safetensors file"),
        "{}",
        e.message()
    );

    let e = publish(&mut client, weights(0).to_proto())
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(
        e.message().contains("Weights.version = 0"),
        "{}",
        e.message()
    );

    let big = Weights::new(1, 0, 0, synthetic_safetensors(8192, 1));
    let e = publish(&mut client, big.to_proto()).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert!(
        e.message().contains("accepts at most 4096"),
        "{}",
        e.message()
    );

    let e = client
        .watch_weights(WatchWeightsRequest {
            protocol_version: 2,
            ..watch_request(0)
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(
        e.message()
            .contains("WatchWeightsRequest.protocol_version = 2"),
        "{}",
        e.message()
    );

    assert!(
        server.store().versions().is_empty(),
        "nothing bad was stored"
    );
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn versions_beyond_the_last_k_are_not_found() {
    let mut config = ModelServerConfig::new(loopback(), None);
    config.keep = 2;
    let server = start_with(config).await;
    let mut client = raw(&server).await;
    let get = |version| GetWeightsRequest {
        protocol_version: PROTOCOL_VERSION,
        version,
    };
    let empty = client.get_weights(get(0)).await.unwrap_err();
    assert_eq!(empty.code(), Code::NotFound);
    for v in 1..=3 {
        publish(&mut client, weights(v).to_proto()).await.unwrap();
    }
    let evicted = client.get_weights(get(1)).await.unwrap_err();
    assert_eq!(evicted.code(), Code::NotFound);
    assert!(
        evicted
            .message()
            .contains("version 1 is not held; held versions are 2..=3"),
        "{}",
        evicted.message()
    );
    let newest = client.get_weights(get(0)).await.unwrap().into_inner();
    assert_eq!(newest.version, 3);
    let two = client.get_weights(get(2)).await.unwrap().into_inner();
    assert_eq!(Weights::from_proto(two, 1 << 20).unwrap(), weights(2));
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_reflection_cover_model_server_and_stats() {
    let server = start().await;
    let addr = server.grpc_addr().to_string();
    for service in ["", "skild.v1.ModelServer", "skild.v1.Stats"] {
        assert_eq!(
            health(&addr, service, WAIT, None).await.unwrap(),
            ServingStatus::Serving,
            "{service:?}"
        );
    }
    let names = list_services(&addr, WAIT).await.unwrap();
    for want in [
        "skild.v1.ModelServer",
        "skild.v1.Stats",
        "grpc.health.v1.Health",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stats_and_metrics_report_weight_version_and_subscribers() {
    let server = start().await;
    let addr = server.grpc_addr().to_string();
    let mut client = raw(&server).await;
    publish(&mut client, weights(1).to_proto()).await.unwrap();
    publish(&mut client, weights(2).to_proto()).await.unwrap();
    let mut stream = client
        .watch_weights(watch_request(0))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(stream.message().await.unwrap().unwrap().version, 2);

    let snapshot = StatsClient::connect(&addr, WAIT)
        .await
        .unwrap()
        .get()
        .await
        .unwrap();
    assert_eq!(snapshot.weight_version, 2);
    assert_eq!(snapshot.env_steps, 200);
    assert_eq!(snapshot.actors_connected, 1);

    let metrics_addr = server.metrics_addr().unwrap().to_string();
    let (code, body) = http_get(&metrics_addr, "/metrics", WAIT).await.unwrap();
    assert_eq!(code, 200);
    for line in [
        "skild_weight_version 2",
        "skild_actors_connected 1",
        "skild_env_steps_total 200",
    ] {
        assert!(
            body.lines().any(|l| l == line),
            "{line:?} missing from\n{body}"
        );
    }

    // The count drops when the subscriber hangs up.
    drop(stream);
    let stats = server.stats().clone();
    let left = tokio::time::timeout(WAIT, async {
        while stats.latest().actors_connected != 0 {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    assert!(left.is_ok(), "actors_connected back to 0 after the hang-up");
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_30_mb_model_goes_through_publisher_and_subscriber() {
    let server = start().await;
    let addr = server.grpc_addr().to_string();
    let subscriber = WeightsSubscriber::spawn(
        &addr,
        SubscriberConfig::new("actor-0"),
        &tokio::runtime::Handle::current(),
    );
    let big = Weights::new(1, 7, 70, synthetic_safetensors(30_000_000, 3));
    let mut publisher = WeightsPublisher::new(&addr).unwrap();
    assert_eq!(publisher.publish(&big).await.unwrap(), 1);
    let mut rx = subscriber.receiver();
    let got = tokio::time::timeout(WAIT, rx.wait_for(|w| w.is_some()))
        .await
        .expect("the weights arrive")
        .unwrap()
        .clone()
        .unwrap();
    assert_eq!(*got, big);
    assert_eq!(publisher.get(0).await.unwrap(), big);
    subscriber.stop();
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscriber_reconnects_to_a_restarted_server_and_publisher_retries() {
    let first = start_with(ModelServerConfig::new(loopback(), None)).await;
    let addr = first.grpc_addr();
    let subscriber = WeightsSubscriber::spawn(
        &addr.to_string(),
        SubscriberConfig::new("actor-1"),
        &tokio::runtime::Handle::current(),
    );
    let mut publisher = WeightsPublisher::new(&addr.to_string()).unwrap();
    publisher.publish(&weights(1)).await.unwrap();
    let mut rx = subscriber.receiver();
    tokio::time::timeout(
        WAIT,
        rx.wait_for(|w| w.as_ref().is_some_and(|w| w.version == 1)),
    )
    .await
    .unwrap()
    .unwrap();
    first.shutdown().await.unwrap();

    // Same port, new process state: the subscriber keeps version 1 and picks up version 2.
    let second = start_with(ModelServerConfig::new(addr, None)).await;
    publisher.publish(&weights(2)).await.unwrap();
    let got = tokio::time::timeout(
        WAIT,
        rx.wait_for(|w| w.as_ref().is_some_and(|w| w.version == 2)),
    )
    .await
    .expect("version 2 arrives after the reconnect")
    .unwrap()
    .clone()
    .unwrap();
    assert_eq!(*got, weights(2));
    assert!(subscriber.connects() >= 2, "reconnected");
    second.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn publisher_does_not_retry_a_rejected_version() {
    let server = start().await;
    let mut publisher = WeightsPublisher::new(&server.grpc_addr().to_string()).unwrap();
    publisher.publish(&weights(2)).await.unwrap();
    let e = publisher.publish(&weights(1)).await.unwrap_err();
    assert_eq!(e.status().unwrap().code(), Code::FailedPrecondition);
    server.shutdown().await.unwrap();
}
