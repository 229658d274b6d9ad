//! deploy/compose.yaml end to end: the image is built from this build's `skild` binary
//! (deploy/build-image.sh, no registry), then a model server, a learner and scaled actor
//! services run as containers — `actor` over gRPC on the compose network, `actor-shm` over
//! iceoryx2 in the learner's IPC namespace — every replica with its id leased from the learner.
//! The tests query the learner's live stats from the host while it trains.
//!
//! With deploy/compose.tls.yaml layered over it, every role talks mutual TLS, every health
//! check passes over TLS, the host reads the stats with a certificate and not without one.
//!
//! Without a running docker engine (or compose) they print `SKIPPED: <reason>` and pass.

mod compose_support;
mod tls_support;

use compose_support::*;
use std::time::Duration;

fn skip_reason() -> Option<String> {
    docker_unavailable().or_else(|| {
        compose_program()
            .is_none()
            .then(|| "neither `docker compose` nor `docker-compose` is installed".to_string())
    })
}

#[test]
fn compose_deployment_trains_with_grpc_and_iceoryx2_replicas_on_leased_ids() {
    if let Some(why) = skip_reason() {
        println!("SKIPPED: {why}");
        return;
    }
    let _serial = one_at_a_time();
    let image = Image::build(&format!("skild:test-compose-{}", std::process::id()));
    // A budget out of reach: the test stops the learner once it has seen what it checks.
    let dep = Deployment::new("compose", &image, 10_000_000, 3);
    dep.up(2, 1);
    // Every role's health check passes through `skild health` inside its container.
    let roles = ["model-server", "learner", "actor", "actor-shm"];
    dep.wait_healthy(&roles, 5, Duration::from_secs(120));
    let live = dep.wait_stats(Duration::from_secs(120), "three actors shipping", |s| {
        connected(s) == 3 && env_steps(s) >= 2400
    });
    let learner = dep.containers("learner").remove(0);
    let grpc_ids = leased_ids(&dep, "actor");
    let shm_ids = leased_ids(&dep, "actor-shm");
    let mut ids: Vec<u32> = grpc_ids.iter().chain(&shm_ids).copied().collect();
    ids.sort_unstable();
    assert_eq!(
        ids,
        vec![0, 1, 2],
        "each replica leased its own id: {ids:?}"
    );
    let summary = dep.finish();
    // SIGTERM: the learner checkpoints, writes its summary and exits 0.
    assert_eq!(
        inspect(&learner, "{{.State.ExitCode}}"),
        "0",
        "{}",
        dep.logs()
    );
    assert!(summary["env_steps"].as_u64().unwrap() >= 2400, "{summary}");
    // Both transports delivered.
    let per_actor = summary["transitions_per_actor"].as_object().unwrap();
    for id in grpc_ids.iter().chain(&shm_ids) {
        assert!(
            per_actor
                .get(&id.to_string())
                .and_then(|v| v.as_u64())
                .unwrap_or(0)
                > 0,
            "actor {id} delivered nothing (gRPC {grpc_ids:?}, iceoryx2 {shm_ids:?}): {summary}"
        );
    }
    let logs = format!(
        "{}\n{}",
        dep.service_logs("actor"),
        dep.service_logs("actor-shm")
    );
    let d = check_delivery(&summary, &logs, &dep.logs());
    assert!(summary["gradient_steps"].as_u64().unwrap() > 0, "{summary}");
    assert!(
        summary["weights_version"].as_u64().unwrap() >= 2,
        "{summary}"
    );
    assert!(
        dep.runs.join("learner/checkpoints/latest").exists(),
        "no checkpoint in {}",
        dep.runs.display()
    );
    println!(
        "live stats: {} env steps, {} actors; summary: {} stored = {} acknowledged or more",
        env_steps(&live),
        connected(&live),
        d.stored,
        d.acknowledged
    );
}

#[test]
fn compose_deployment_with_mutual_tls_turns_healthy_and_trains() {
    if let Some(why) = skip_reason() {
        println!("SKIPPED: {why}");
        return;
    }
    let _serial = one_at_a_time();
    let image = Image::build(&format!("skild:test-compose-tls-{}", std::process::id()));
    let certs =
        std::env::temp_dir().join(format!("skild-test-compose-certs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&certs);
    std::fs::create_dir_all(&certs).unwrap();
    let ca = tls_support::Ca::new("skild compose CA");
    ca.write_ca(&certs);
    ca.issue_for(&certs, "skild", &["learner", "model-server"]);
    let operator = ca.issue(&certs, "operator");
    // The containers read the key as whatever user they run as.
    for f in ["skild.key", "operator.key"] {
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(certs.join(f), std::fs::Permissions::from_mode(0o644)).unwrap();
    }
    let dep = Deployment::new("composetls", &image, 10_000_000, 2)
        .with_tls(&certs, (&operator.0, &operator.1));
    dep.up(1, 1);
    // Every health check runs `skild health` over TLS with the role's certificate.
    let roles = ["model-server", "learner", "actor", "actor-shm"];
    dep.wait_healthy(&roles, 4, Duration::from_secs(120));
    dep.wait_stats(
        Duration::from_secs(120),
        "two actors shipping over TLS",
        |s| connected(s) == 2 && env_steps(s) >= 1600,
    );
    assert!(
        stats_of(&dep.stats_addr()).is_none(),
        "the learner answered stats in plain text"
    );
    let summary = dep.finish();
    assert!(summary["env_steps"].as_u64().unwrap() >= 1600, "{summary}");
    assert!(summary["gradient_steps"].as_u64().unwrap() > 0, "{summary}");
    drop(dep);
    let _ = std::fs::remove_dir_all(&certs);
}
