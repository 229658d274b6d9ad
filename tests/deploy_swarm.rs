//! deploy/stack.yaml on a single-node Docker Swarm: `docker swarm init` on this engine, the
//! node labelled for the learner, the stack deployed from the local image (`--resolve-image
//! never`: no registry), actors connecting over gRPC (a stack has no shared-memory actors),
//! then `docker service scale` while it runs, with `skild stats` following the actor count.
//! Afterwards the engine is left as it was found: stack, volume and swarm removed.
//!
//! Prints `SKIPPED: <reason>` and passes where no docker engine answers, and where the engine
//! is already part of a swarm (the test will not touch a swarm it did not make).

mod compose_support;
mod tls_support;

use compose_support::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The swarm this test made: stack, its volume, the swarm itself and the bridge network swarm
/// mode creates go away when dropped.
struct Swarm {
    stack: String,
    gwbridge_existed: bool,
}

impl Drop for Swarm {
    fn drop(&mut self) {
        let quiet = |args: &[&str]| {
            let _ = Command::new("docker")
                .args(args)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
        };
        quiet(&["stack", "rm", &self.stack]);
        // The stack's containers go in the background; the volume can go once they are gone.
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            let left = Command::new("docker")
                .args([
                    "ps",
                    "-aq",
                    "--filter",
                    &format!("label=com.docker.stack.namespace={}", self.stack),
                ])
                .output()
                .map(|o| !o.stdout.is_empty())
                .unwrap_or(false);
            if !left {
                break;
            }
            std::thread::sleep(Duration::from_millis(500));
        }
        quiet(&["volume", "rm", &format!("{}_runs", self.stack)]);
        quiet(&["swarm", "leave", "--force"]);
        if !self.gwbridge_existed {
            quiet(&["network", "rm", "docker_gwbridge"]);
        }
    }
}

/// A single-node swarm made by this test, the image built, the learner's node labelled; `None`
/// (with the reason printed) where the test cannot or will not make one.
fn start_swarm(name: &str) -> Option<(Swarm, Image, std::sync::MutexGuard<'static, ()>)> {
    if let Some(why) = docker_unavailable() {
        println!("SKIPPED: {why}");
        return None;
    }
    let serial = one_at_a_time();
    let state = docker(&["info", "-f", "{{.Swarm.LocalNodeState}}"]);
    if state != "inactive" {
        println!(
            "SKIPPED: this engine is already in a swarm (state {state}); the test leaves it alone"
        );
        return None;
    }
    let pid = std::process::id();
    let image = Image::build(&format!("skild:test-{name}-{pid}"));
    let gwbridge_existed = Command::new("docker")
        .args(["network", "inspect", "docker_gwbridge"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    let swarm = Swarm {
        stack: format!("skild{name}{pid}"),
        gwbridge_existed,
    };
    docker(&["swarm", "init", "--advertise-addr", "127.0.0.1"]);
    let node = docker(&["info", "-f", "{{.Swarm.NodeID}}"]);
    docker(&["node", "update", "--label-add", "skild.learner=true", &node]);
    Some((swarm, image, serial))
}

/// `docker stack deploy` of deploy/stack.yaml with `overlays` layered over it and `extra`
/// settings, one actor, on the tiny config; returns the learner's stats address.
fn deploy(swarm: &Swarm, image: &Image, overlays: &[&str], extra: &[(&str, String)]) -> String {
    let stats_port = free_port();
    let mut cmd = Command::new("docker");
    cmd.args(["stack", "deploy", "--resolve-image", "never", "-c"])
        .arg(Path::new(REPO).join("deploy/stack.yaml"));
    for overlay in overlays {
        cmd.arg("-c").arg(Path::new(REPO).join(overlay));
    }
    let deployed = cmd
        .arg(&swarm.stack)
        .envs([
            ("SKILD_IMAGE", image.tag.clone()),
            (
                "SKILD_CONFIG_FILE",
                Path::new(REPO)
                    .join("tests/configs/tiny.toml")
                    .display()
                    .to_string(),
            ),
            ("SKILD_STEPS", "10000000".to_string()),
            ("SKILD_GRAPHS", "ground-truth".to_string()),
            // Up to 3 actors at once plus one being replaced, 4 envs each (tiny.toml).
            ("SKILD_STREAMS", "16".to_string()),
            ("SKILD_ACTORS", "1".to_string()),
            ("SKILD_STATS_PORT", stats_port.to_string()),
            ("SKILD_METRICS_PORT", free_port().to_string()),
        ])
        .envs(extra.iter().map(|(k, v)| (*k, v.clone())))
        .output()
        .unwrap();
    assert!(
        deployed.status.success(),
        "docker stack deploy failed:\n{}",
        String::from_utf8_lossy(&deployed.stderr)
    );
    format!("127.0.0.1:{stats_port}")
}

/// The logs of the stack's services.
fn service_logs(swarm: &Swarm) -> String {
    ["learner", "actor", "model-server"]
        .iter()
        .map(|s| {
            let o = Command::new("docker")
                .args(["service", "logs", "--raw", &format!("{}_{s}", swarm.stack)])
                .output()
                .unwrap();
            format!(
                "== {s}\n{}{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn stack_on_a_single_node_swarm_trains_and_follows_docker_service_scale() {
    let Some((swarm, image, _serial)) = start_swarm("swarm") else {
        return;
    };
    let addr = deploy(&swarm, &image, &[], &[]);
    let logs = || service_logs(&swarm);
    let first = wait_stats(
        &addr,
        Duration::from_secs(240),
        "the stack trains with one actor",
        |s| connected(s) == 1 && env_steps(s) > 0,
        logs,
    );
    let mut rows = vec![(1u64, env_steps(&first))];
    for n in [3u64, 2] {
        let t0 = Instant::now();
        docker(&[
            "service",
            "scale",
            "--detach",
            &format!("{}_actor={n}", swarm.stack),
        ]);
        let s = wait_stats(
            &addr,
            Duration::from_secs(180),
            &format!("skild stats shows {n} actors"),
            |s| connected(s) == n,
            logs,
        );
        println!(
            "docker service scale actor={n}: skild stats shows {n} actors after {:.1} s, {} env steps",
            t0.elapsed().as_secs_f64(),
            env_steps(&s)
        );
        rows.push((n, env_steps(&s)));
    }
    assert!(
        rows.windows(2).all(|w| w[1].1 > w[0].1),
        "env steps did not grow: {rows:?}"
    );
    let last = stats_of(&addr).unwrap();
    let ids: Vec<u64> = last["actors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["actor_id"].as_u64().unwrap())
        .collect();
    println!(
        "actors seen by the learner: {ids:?}; env steps {}",
        env_steps(&last)
    );
    assert!(
        ids.iter().all(|&id| id < 4),
        "leased ids stay within the learner's streams: {ids:?}"
    );
    drop(swarm);
    let after = docker(&["info", "-f", "{{.Swarm.LocalNodeState}}"]);
    assert_eq!(after, "inactive", "the swarm was not left");
}

/// deploy/stack.tls.yaml over the stack: the certificates travel as swarm secrets, every task
/// turns healthy through `skild health` over TLS, the learner trains and answers stats to a
/// client with a certificate only.
#[test]
fn stack_with_mutual_tls_turns_healthy_and_trains() {
    let Some((swarm, image, _serial)) = start_swarm("swarmtls") else {
        return;
    };
    let certs = std::env::temp_dir().join(format!("skild-test-swarm-certs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&certs);
    std::fs::create_dir_all(&certs).unwrap();
    let ca = tls_support::Ca::new("skild swarm CA");
    let ca_pem = ca.write_ca(&certs);
    ca.issue_for(&certs, "skild", &["learner", "model-server"]);
    let (cert, key) = ca.issue(&certs, "operator");
    let addr = deploy(
        &swarm,
        &image,
        &["deploy/stack.tls.yaml"],
        &[("SKILD_CERTS", certs.display().to_string())],
    );
    let logs = || service_logs(&swarm);
    let flags: Vec<String> = [
        "--tls-cert",
        &cert.display().to_string(),
        "--tls-key",
        &key.display().to_string(),
        "--tls-ca",
        &ca_pem.display().to_string(),
    ]
    .map(String::from)
    .to_vec();
    wait_stats_with(
        &addr,
        &flags,
        Duration::from_secs(240),
        "the stack trains over TLS",
        |s| connected(s) == 1 && env_steps(s) > 0,
        logs,
    );
    assert!(
        stats_of(&addr).is_none(),
        "the learner answered stats in plain text"
    );
    // Every task's health check passes over TLS.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let statuses = docker(&[
            "ps",
            "--filter",
            &format!("label=com.docker.stack.namespace={}", swarm.stack),
            "--format",
            "{{.Status}}",
        ]);
        let lines: Vec<&str> = statuses.lines().collect();
        if lines.len() == 3 && lines.iter().all(|l| l.contains("(healthy)")) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "not every task turned healthy over TLS: {statuses}\n{}",
            logs()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    drop(swarm);
    let _ = std::fs::remove_dir_all(&certs);
}
