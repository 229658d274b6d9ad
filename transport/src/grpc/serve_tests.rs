//! Loopback (127.0.0.1, port 0) tests of the shared server plumbing: health, reflection, Stats,
//! `/metrics` and shutdown.

use super::metrics::render_prometheus;
use super::probe::{health, http_get, list_services};
use super::serve::{serve, RunningServer, ServeConfig, ServiceSet, Shutdown};
use super::stats::{watch_interval, StatsClient, StatsHub};
use skild_proto::v1::stats_client::StatsClient as PbStatsClient;
use skild_proto::v1::{ActorStats, StatsRequest, StatsSnapshot, WatchStatsRequest};
use skild_proto::PROTOCOL_VERSION;
use std::time::Duration;
use tonic_health::pb::health_check_response::ServingStatus;

const WAIT: Duration = Duration::from_secs(10);

fn loopback() -> std::net::SocketAddr {
    ([127, 0, 0, 1], 0).into()
}

async fn start(hub: &StatsHub) -> RunningServer {
    let config = ServeConfig::new(loopback(), Some(loopback()));
    serve(&config, ServiceSet::new(), hub.clone(), Shutdown::new())
        .await
        .expect("server starts")
}

fn snapshot() -> StatsSnapshot {
    StatsSnapshot {
        env_steps: 12345,
        actors: vec![
            ActorStats {
                actor_id: 7,
                transitions_received: 900,
                batches_received: 9,
                duplicates_dropped: 1,
                gaps_dropped: 0,
                batches_refused: 0,
                connected: true,
            },
            ActorStats {
                actor_id: 2,
                transitions_received: 300,
                batches_received: 3,
                duplicates_dropped: 0,
                gaps_dropped: 2,
                batches_refused: 1,
                connected: false,
            },
        ],
        updates: [("dynamics".to_string(), 40), ("lower/3".to_string(), 11)].into(),
        replay_size: 1200,
        graph_coverage: 5,
        losses: [("losses/dynamics".to_string(), 0.25)].into(),
        weight_version: 4,
        actors_connected: 1,
        uptime_s: 3.5,
        malformed_samples_refused: 6,
        ..StatsSnapshot::default()
    }
}

#[tokio::test]
async fn health_reports_serving_for_server_and_stats() {
    let hub = StatsHub::new();
    let server = start(&hub).await;
    let addr = server.grpc_addr().to_string();
    assert_eq!(
        health(&addr, "", WAIT, None).await.unwrap(),
        ServingStatus::Serving
    );
    assert_eq!(
        health(&addr, "skild.v1.Stats", WAIT, None).await.unwrap(),
        ServingStatus::Serving
    );
    let unknown = health(&addr, "skild.v1.Nope", WAIT, None)
        .await
        .unwrap_err();
    assert_eq!(unknown.status().unwrap().code(), tonic::Code::NotFound);
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn reflection_lists_stats_health_and_reflection() {
    let hub = StatsHub::new();
    let server = start(&hub).await;
    let names = list_services(&server.grpc_addr().to_string(), WAIT)
        .await
        .unwrap();
    for want in [
        "skild.v1.Stats",
        "grpc.health.v1.Health",
        "grpc.reflection.v1.ServerReflection",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn get_stats_returns_the_published_snapshot() {
    let hub = StatsHub::new();
    let server = start(&hub).await;
    let mut client = StatsClient::connect(&server.grpc_addr().to_string(), WAIT)
        .await
        .unwrap();
    assert_eq!(client.get().await.unwrap().env_steps, 0);
    hub.publish(snapshot());
    let got = client.get().await.unwrap();
    let mut want = snapshot();
    want.protocol_version = PROTOCOL_VERSION;
    assert_eq!(got, want);
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn watch_stats_streams_new_snapshots() {
    let hub = StatsHub::new();
    let server = start(&hub).await;
    let mut client = StatsClient::connect(&server.grpc_addr().to_string(), WAIT)
        .await
        .unwrap();
    let mut stream = client.watch(50).await.unwrap();
    let first = stream.message().await.unwrap().expect("a first snapshot");
    assert_eq!(first.env_steps, 0);
    hub.update(|s| s.env_steps = 77);
    // Snapshots keep coming; one of the next ones carries the update.
    let mut seen = Vec::new();
    for _ in 0..100 {
        let s = stream.message().await.unwrap().expect("stream stays open");
        seen.push(s.env_steps);
        if s.env_steps == 77 {
            break;
        }
    }
    assert_eq!(seen.last(), Some(&77), "{seen:?}");
    // Shutdown ends the stream instead of hanging the server.
    server.shutdown().await.unwrap();
    let mut ended = false;
    for _ in 0..100 {
        match stream.message().await {
            Ok(Some(_)) => continue,
            Ok(None) | Err(_) => {
                ended = true;
                break;
            }
        }
    }
    assert!(ended, "the watch stream ends on shutdown");
}

#[tokio::test]
async fn wrong_protocol_version_is_rejected_naming_the_field() {
    let hub = StatsHub::new();
    let server = start(&hub).await;
    let channel = super::stats::connect_channel(&server.grpc_addr().to_string(), WAIT)
        .await
        .unwrap();
    let mut raw = PbStatsClient::new(channel);
    let err = raw
        .get_stats(StatsRequest {
            protocol_version: 99,
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::FailedPrecondition);
    assert!(
        err.message().contains("StatsRequest.protocol_version = 99"),
        "{}",
        err.message()
    );
    let err = raw
        .watch_stats(WatchStatsRequest {
            protocol_version: 0,
            interval_ms: 100,
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::FailedPrecondition);
    assert!(
        err.message()
            .contains("WatchStatsRequest.protocol_version = 0"),
        "{}",
        err.message()
    );
    server.shutdown().await.unwrap();
}

#[test]
fn watch_interval_defaults_and_clamps() {
    assert_eq!(watch_interval(0), Duration::from_millis(1000));
    assert_eq!(watch_interval(1), Duration::from_millis(50));
    assert_eq!(watch_interval(250), Duration::from_millis(250));
    assert_eq!(watch_interval(u32::MAX), Duration::from_secs(60));
}

#[tokio::test]
async fn metrics_endpoint_serves_the_published_figures() {
    let hub = StatsHub::new();
    let server = start(&hub).await;
    hub.publish(snapshot());
    let addr = server.metrics_addr().unwrap().to_string();
    let (code, body) = http_get(&addr, "/metrics", WAIT).await.unwrap();
    assert_eq!(code, 200, "{body}");
    for line in [
        "skild_env_steps_total 12345",
        "skild_transitions_received_total{actor=\"7\"} 900",
        "skild_transitions_received_total{actor=\"2\"} 300",
        "skild_gaps_dropped_total{actor=\"2\"} 2",
        "skild_actor_connected{actor=\"7\"} 1",
        "skild_batches_refused_total{actor=\"2\"} 1",
        "skild_malformed_samples_refused_total 6",
        "skild_updates_total{learner=\"dynamics\"} 40",
        "skild_updates_total{learner=\"lower/3\"} 11",
        "skild_loss{loss=\"losses/dynamics\"} 0.25",
        "skild_replay_size 1200",
        "skild_graph_coverage 5",
        "skild_weight_version 4",
        "skild_actors_connected 1",
        "skild_uptime_seconds 3.5",
    ] {
        assert!(
            body.lines().any(|l| l == line),
            "{line:?} missing from\n{body}"
        );
    }
    assert_eq!(body, render_prometheus(&hub.latest()));
    let (code, _) = http_get(&addr, "/nope", WAIT).await.unwrap();
    assert_eq!(code, 404);
    server.shutdown().await.unwrap();
}

#[test]
fn prometheus_text_escapes_labels_and_spells_non_finite_values() {
    let s = StatsSnapshot {
        losses: [
            ("a\"b\\c\nd".to_string(), f64::NAN),
            ("up".to_string(), f64::INFINITY),
        ]
        .into(),
        ..StatsSnapshot::default()
    };
    let text = render_prometheus(&s);
    assert!(
        text.contains("skild_loss{loss=\"a\\\"b\\\\c\\nd\"} NaN"),
        "{text}"
    );
    assert!(text.contains("skild_loss{loss=\"up\"} +Inf"), "{text}");
    // Every sample line belongs to a declared family.
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let name = line.split(['{', ' ']).next().unwrap();
        assert!(
            text.contains(&format!("# TYPE {name} ")),
            "{name} undeclared"
        );
    }
}

#[tokio::test]
async fn unreachable_server_is_a_clear_error() {
    // Bind then drop a listener: the port is free and nothing answers there.
    let port = std::net::TcpListener::bind(loopback())
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let err = StatsClient::connect(&format!("127.0.0.1:{port}"), Duration::from_secs(2))
        .await
        .unwrap_err();
    let text = err.to_string();
    assert!(
        text.starts_with(&format!("cannot reach http://127.0.0.1:{port}")),
        "{text}"
    );
}

#[tokio::test]
async fn busy_address_is_a_bind_error_naming_it() {
    let hub = StatsHub::new();
    let first = start(&hub).await;
    let config = ServeConfig::new(first.grpc_addr(), None);
    let err = serve(&config, ServiceSet::new(), hub.clone(), Shutdown::new())
        .await
        .unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains(&format!(
            "cannot bind the gRPC address {}",
            first.grpc_addr()
        )),
        "{text}"
    );
    first.shutdown().await.unwrap();
}
