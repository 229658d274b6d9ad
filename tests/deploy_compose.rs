//! deploy/compose.yaml end to end: the image is built from this build's `skild` binary
//! (deploy/build-image.sh, no registry), then a model server, a learner and two actors run as
//! containers — one actor over iceoryx2 (sharing the learner's IPC namespace), one over gRPC on
//! the compose network. The test queries the learner's live stats from the host while it trains.
//!
//! Without a running docker engine (or compose) it prints `SKIPPED: <reason>` and passes.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const REPO: &str = env!("CARGO_MANIFEST_DIR");

/// Why this machine cannot run the compose test, if it cannot.
fn docker_unavailable() -> Option<String> {
    match Command::new("docker").arg("info").output() {
        Err(e) => Some(format!("`docker` cannot be run ({e})")),
        Ok(o) if !o.status.success() => Some(format!(
            "no docker engine answers `docker info`: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Ok(_) => None,
    }
}

/// `docker compose` (v2 plugin) or `docker-compose` (v1), whichever this machine has.
fn compose_program() -> Option<Vec<&'static str>> {
    let works = |prog: &str, args: &[&str]| {
        Command::new(prog)
            .args(args)
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    };
    if works("docker", &["compose", "version"]) {
        Some(vec!["docker", "compose"])
    } else if works("docker-compose", &["version"]) {
        Some(vec!["docker-compose"])
    } else {
        None
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One compose project: its settings, and `down -v` + image removal when dropped.
struct Deployment {
    compose: Vec<&'static str>,
    project: String,
    image: String,
    env: Vec<(String, String)>,
    runs: PathBuf,
}

impl Deployment {
    fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(self.compose[0]);
        c.args(&self.compose[1..])
            .args(["-p", &self.project, "-f"])
            .arg(Path::new(REPO).join("deploy/compose.yaml"))
            .args(args)
            .envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    fn logs(&self) -> String {
        self.command(&["logs", "--no-color"])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default()
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        let _ = self
            .command(&["down", "-v", "--remove-orphans"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = Command::new("docker")
            .args(["image", "rm", "-f", &self.image])
            .stdout(Stdio::null())
            .status();
        let _ = std::fs::remove_dir_all(&self.runs);
    }
}

fn wait_with_deadline(child: &mut Child, deadline: Instant) -> Option<std::process::ExitStatus> {
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    None
}

#[test]
fn compose_deployment_trains_with_an_iceoryx2_and_a_grpc_actor() {
    if let Some(why) = docker_unavailable() {
        println!("SKIPPED: {why}");
        return;
    }
    let Some(compose) = compose_program() else {
        println!("SKIPPED: neither `docker compose` nor `docker-compose` is installed");
        return;
    };
    let pid = std::process::id();
    let image = format!("skild:test-{pid}");
    let runs = std::env::temp_dir().join(format!("skild-test-compose-{pid}"));
    std::fs::create_dir_all(&runs).unwrap();
    let stats_port = free_port();
    let env: Vec<(String, String)> = [
        ("SKILD_IMAGE", image.clone()),
        (
            "SKILD_CONFIG_DIR",
            Path::new(REPO).join("tests/configs").display().to_string(),
        ),
        ("SKILD_CONFIG", "tiny.toml".into()),
        ("SKILD_RUNS", runs.display().to_string()),
        ("SKILD_ENV", "installing_printer".into()),
        ("SKILD_STEPS", "2400".into()),
        ("SKILD_GRAPHS", "ground-truth".into()),
        ("SKILD_STREAMS", "8".into()),
        ("SKILD_STATS_PORT", stats_port.to_string()),
        ("SKILD_METRICS_PORT", free_port().to_string()),
        ("SKILD_MODEL_PORT", free_port().to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let deployment = Deployment {
        compose,
        project: format!("skildtest{pid}"),
        image: image.clone(),
        env,
        runs: runs.clone(),
    };

    let built = Command::new(Path::new(REPO).join("deploy/build-image.sh"))
        .arg(env!("CARGO_BIN_EXE_skild"))
        .arg(&image)
        .output()
        .expect("run deploy/build-image.sh");
    assert!(
        built.status.success(),
        "build-image.sh failed:\n{}\n{}",
        String::from_utf8_lossy(&built.stdout),
        String::from_utf8_lossy(&built.stderr)
    );

    let mut up = deployment
        .command(&[
            "up",
            "--no-color",
            "--abort-on-container-exit",
            "--exit-code-from",
            "learner",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start compose up");

    // Live stats from the host while it trains, through the published port.
    let deadline = Instant::now() + Duration::from_secs(300);
    let addr = format!("127.0.0.1:{stats_port}");
    let mut live: Option<serde_json::Value> = None;
    while live.is_none() && Instant::now() < deadline {
        if let Ok(Some(_)) = up.try_wait() {
            break;
        }
        let out = Command::new(env!("CARGO_BIN_EXE_skild"))
            .args(["stats", "--addr", &addr, "--json", "--timeout-ms", "1000"])
            .output()
            .unwrap();
        if out.status.success() {
            let snap: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            if snap["env_steps"].as_u64().unwrap_or(0) > 0 {
                live = Some(snap);
            }
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    let status = wait_with_deadline(&mut up, deadline);
    if status.is_none() {
        let _ = up.kill();
    }
    let logs = deployment.logs();
    let status = status.unwrap_or_else(|| panic!("compose did not finish in 300 s:\n{logs}"));
    assert!(status.success(), "learner exited with {status}:\n{logs}");

    let live = live.unwrap_or_else(|| panic!("no live stats from {addr}:\n{logs}"));
    assert!(live["actors_connected"].as_u64().unwrap() >= 1, "{live}");

    let summary_path = runs.join("learner/learner_summary.json");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&summary_path)
            .unwrap_or_else(|e| panic!("{}: {e}\n{logs}", summary_path.display())),
    )
    .unwrap();
    let env_steps = summary["env_steps"].as_u64().unwrap();
    assert!(env_steps >= 2400, "{summary}");
    // Both actors delivered — the iceoryx2 one (0) and the gRPC one (1) — and every counted
    // env step came from them (plus tiny.toml's 600 pre-fill steps).
    let per_actor = summary["transitions_per_actor"].as_object().unwrap();
    for id in ["0", "1"] {
        assert!(
            per_actor.get(id).and_then(|v| v.as_u64()).unwrap_or(0) > 0,
            "actor {id} delivered nothing: {summary}\n{logs}"
        );
    }
    let total: u64 = per_actor.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, env_steps + 600, "{summary}");
    assert!(summary["gradient_steps"].as_u64().unwrap() > 0, "{summary}");
    assert!(
        summary["weights_version"].as_u64().unwrap() >= 2,
        "{summary}"
    );
    assert!(
        runs.join("learner/checkpoints/latest").exists(),
        "no checkpoint in {}",
        runs.display()
    );
}
