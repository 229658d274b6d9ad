//! Helpers of the container tests (`deploy_compose.rs`, `deploy_faults.rs`, `deploy_swarm.rs`):
//! whether a docker engine answers, the image built from this build's binary, one compose
//! project with its settings (taken down when dropped), the learner's live stats, faults
//! (kill -9 of a container's process), and the delivery check: what each actor process had
//! acknowledged (its `delivery` log lines) against what the learner stored from it (the
//! `streams` of `learner_summary.json`).
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

pub const REPO: &str = env!("CARGO_MANIFEST_DIR");
/// tiny.toml's random pre-fill: counted as transitions, not as env steps.
pub const PREFILL: u64 = 600;

/// Container tests run one at a time: each starts several containers on a 2-core machine.
pub fn one_at_a_time() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Why this machine cannot run a container test, if it cannot.
pub fn docker_unavailable() -> Option<String> {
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
pub fn compose_program() -> Option<Vec<&'static str>> {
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

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Run a command to completion, its output captured.
pub fn output(cmd: &mut Command) -> Output {
    cmd.output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"))
}

/// stdout of `docker <args>`, trimmed; panics with stderr when it fails.
pub fn docker(args: &[&str]) -> String {
    let o = output(Command::new("docker").args(args));
    assert!(
        o.status.success(),
        "docker {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).trim().to_string()
}

/// The image `tag`, built by deploy/build-image.sh from this build's binary; removed on drop.
pub struct Image {
    pub tag: String,
}

impl Image {
    pub fn build(tag: &str) -> Image {
        let built = output(
            Command::new(Path::new(REPO).join("deploy/build-image.sh"))
                .arg(env!("CARGO_BIN_EXE_skild"))
                .arg(tag),
        );
        assert!(
            built.status.success(),
            "build-image.sh failed:\n{}\n{}",
            String::from_utf8_lossy(&built.stdout),
            String::from_utf8_lossy(&built.stderr)
        );
        Image {
            tag: tag.to_string(),
        }
    }
}

impl Drop for Image {
    fn drop(&mut self) {
        let _ = Command::new("docker")
            .args(["image", "rm", "-f", &self.tag])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }
}

/// One compose project of deploy/compose.yaml: its settings, and `down -v` when dropped.
pub struct Deployment {
    pub compose: Vec<&'static str>,
    pub project: String,
    pub env: Vec<(String, String)>,
    pub runs: PathBuf,
    pub stats_port: u16,
    /// Compose files layered over deploy/compose.yaml (relative to the repository).
    pub overlays: Vec<&'static str>,
    /// Extra `skild stats` flags (TLS) for the learner's stats from the host.
    pub stats_flags: Vec<String>,
}

impl Deployment {
    /// A project on the tiny config, ground-truth graphs and `steps` env steps, with room for
    /// `max_actors` actors at once (plus one being replaced).
    pub fn new(name: &str, image: &Image, steps: u64, max_actors: u32) -> Deployment {
        let pid = std::process::id();
        let runs = std::env::temp_dir().join(format!("skild-test-{name}-{pid}"));
        let _ = std::fs::remove_dir_all(&runs);
        std::fs::create_dir_all(&runs).unwrap();
        let stats_port = free_port();
        let env: Vec<(String, String)> = [
            ("SKILD_IMAGE", image.tag.clone()),
            (
                "SKILD_CONFIG_DIR",
                Path::new(REPO).join("tests/configs").display().to_string(),
            ),
            ("SKILD_CONFIG", "tiny.toml".into()),
            ("SKILD_RUNS", runs.display().to_string()),
            ("SKILD_ENV", "installing_printer".into()),
            ("SKILD_STEPS", steps.to_string()),
            ("SKILD_GRAPHS", "ground-truth".into()),
            // tiny.toml: 4 envs per actor.
            ("SKILD_STREAMS", ((max_actors + 1) * 4).to_string()),
            ("SKILD_STATS_PORT", stats_port.to_string()),
            ("SKILD_METRICS_PORT", free_port().to_string()),
            ("SKILD_MODEL_PORT", free_port().to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        Deployment {
            compose: compose_program().expect("checked by the caller"),
            project: format!("skild{name}{pid}"),
            env,
            runs,
            stats_port,
            overlays: Vec::new(),
            stats_flags: Vec::new(),
        }
    }

    /// The deployment with mutual TLS (deploy/compose.tls.yaml): the roles' certificate files
    /// in `certs` (ca.pem, skild.pem, skild.key), and `operator` (certificate, key) for the
    /// host's `skild stats`.
    pub fn with_tls(mut self, certs: &Path, operator: (&Path, &Path)) -> Deployment {
        self.overlays.push("deploy/compose.tls.yaml");
        self.env
            .push(("SKILD_CERTS".into(), certs.display().to_string()));
        self.stats_flags = vec![
            "--tls-cert".into(),
            operator.0.display().to_string(),
            "--tls-key".into(),
            operator.1.display().to_string(),
            "--tls-ca".into(),
            certs.join("ca.pem").display().to_string(),
        ];
        self
    }

    pub fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(self.compose[0]);
        c.args(&self.compose[1..])
            .args(["-p", &self.project, "-f"])
            .arg(Path::new(REPO).join("deploy/compose.yaml"));
        for overlay in &self.overlays {
            c.arg("-f").arg(Path::new(REPO).join(overlay));
        }
        c.args(args).envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    /// `compose <args>`, asserting it succeeded.
    pub fn run(&self, args: &[&str]) {
        let o = output(&mut self.command(args));
        assert!(
            o.status.success(),
            "compose {args:?} failed:\n{}\n{}",
            String::from_utf8_lossy(&o.stderr),
            self.logs()
        );
    }

    /// Start (or rescale) in the background: `actors` gRPC actors, `shm` iceoryx2 actors.
    pub fn up(&self, actors: u32, shm: u32) {
        self.run(&[
            "up",
            "-d",
            "--no-color",
            "--scale",
            &format!("actor={actors}"),
            "--scale",
            &format!("actor-shm={shm}"),
        ]);
    }

    /// Container ids of `service`'s replicas, running or not.
    pub fn containers(&self, service: &str) -> Vec<String> {
        let o = output(&mut self.command(&["ps", "-q", service]));
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(str::to_string)
            .filter(|l| !l.is_empty())
            .collect()
    }

    pub fn logs(&self) -> String {
        self.command(&["logs", "--no-color"])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default()
    }

    pub fn stats_addr(&self) -> String {
        format!("127.0.0.1:{}", self.stats_port)
    }

    /// The learner's live stats, if it answers.
    pub fn stats(&self) -> Option<serde_json::Value> {
        stats_with(&self.stats_addr(), &self.stats_flags)
    }

    /// Poll the stats until `until` holds (returns that snapshot) or `within` passes.
    pub fn wait_stats(
        &self,
        within: Duration,
        what: &str,
        until: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let flags = &self.stats_flags;
        wait_stats_with(&self.stats_addr(), flags, within, what, until, || {
            self.logs()
        })
    }

    /// Stop the learner (SIGTERM: it checkpoints and writes its summary), then the actors
    /// (each logs its last `delivery` line); returns the learner's summary.
    pub fn finish(&self) -> serde_json::Value {
        self.run(&["stop", "-t", "60", "learner"]);
        self.run(&["stop", "-t", "20", "actor", "actor-shm"]);
        let path = self.runs.join("learner/learner_summary.json");
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), self.logs()));
        serde_json::from_str(&text).unwrap()
    }

    /// Wait until `count` containers of `services` run and every one's health check (`skild
    /// health` inside it) passes.
    pub fn wait_healthy(&self, services: &[&str], count: usize, within: Duration) {
        let deadline = Instant::now() + within;
        let healthy = |c: &String| inspect(c, "{{.State.Health.Status}}") == "healthy";
        loop {
            let all: Vec<String> = services.iter().flat_map(|s| self.containers(s)).collect();
            if all.len() == count && all.iter().all(healthy) {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "not every container turned healthy in {within:?}:\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// `docker logs` of every container of `service` that exists now.
    pub fn service_logs(&self, service: &str) -> String {
        self.containers(service)
            .iter()
            .map(|c| container_logs(c))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        let _ = self
            .command(&["down", "-v", "--remove-orphans", "-t", "5"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = std::fs::remove_dir_all(&self.runs);
    }
}

/// Stats of a learner at `addr` (`skild stats --json`), if it answers.
pub fn stats_of(addr: &str) -> Option<serde_json::Value> {
    stats_with(addr, &[])
}

/// The same with extra flags (TLS).
pub fn stats_with(addr: &str, flags: &[String]) -> Option<serde_json::Value> {
    let out = Command::new(env!("CARGO_BIN_EXE_skild"))
        .args(["stats", "--addr", addr, "--json", "--timeout-ms", "1000"])
        .args(flags)
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

pub fn wait_stats(
    addr: &str,
    within: Duration,
    what: &str,
    until: impl Fn(&serde_json::Value) -> bool,
    logs: impl Fn() -> String,
) -> serde_json::Value {
    wait_stats_with(addr, &[], within, what, until, logs)
}

/// [`wait_stats`] with extra `skild stats` flags (TLS).
pub fn wait_stats_with(
    addr: &str,
    flags: &[String],
    within: Duration,
    what: &str,
    until: impl Fn(&serde_json::Value) -> bool,
    logs: impl Fn() -> String,
) -> serde_json::Value {
    let deadline = Instant::now() + within;
    let mut last = None;
    while Instant::now() < deadline {
        if let Some(s) = stats_with(addr, flags) {
            if until(&s) {
                return s;
            }
            last = Some(s);
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    panic!(
        "{what}: not within {within:?}; last stats {last:?}\n{}",
        logs()
    );
}

/// Sum of the learner's gradient steps in a stats snapshot.
pub fn updates(s: &serde_json::Value) -> u64 {
    s["updates"]
        .as_object()
        .map(|m| m.values().filter_map(|v| v.as_u64()).sum())
        .unwrap_or(0)
}

pub fn env_steps(s: &serde_json::Value) -> u64 {
    s["env_steps"].as_u64().unwrap_or(0)
}

pub fn connected(s: &serde_json::Value) -> u64 {
    s["actors_connected"].as_u64().unwrap_or(0)
}

pub fn container_logs(id: &str) -> String {
    let o = output(Command::new("docker").args(["logs", id]));
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `docker inspect -f <format> <id>`.
pub fn inspect(id: &str, format: &str) -> String {
    docker(&["inspect", "-f", format, id])
}

pub fn restart_count(id: &str) -> u64 {
    inspect(id, "{{.RestartCount}}").parse().unwrap_or(0)
}

/// How a container was killed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Killed {
    /// SIGKILL to its process from the host: the engine sees a crash and applies the
    /// container's restart policy.
    ProcessKilled,
    /// The host process could not be signalled (not root): `docker kill`, which the engine
    /// counts as a manual stop, so the test starts it again as the restart policy would.
    DockerKilled,
}

/// kill -9 of the container's main process.
pub fn kill_9(id: &str) -> Killed {
    let pid: i64 = inspect(id, "{{.State.Pid}}").parse().unwrap_or(0);
    // Pid 0 or 1 would signal this test's process group or init: never.
    assert!(pid > 1, "container {id} has no running process (pid {pid})");
    let killed = Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if killed {
        return Killed::ProcessKilled;
    }
    docker(&["kill", "-s", "KILL", id]);
    docker(&["start", id]);
    Killed::DockerKilled
}

/// Wait until the container is running again after `restarts_before` restarts.
pub fn wait_restarted(id: &str, restarts_before: u64, killed: Killed, within: Duration) {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        let running = inspect(id, "{{.State.Running}}") == "true";
        if running && (killed == Killed::DockerKilled || restart_count(id) > restarts_before) {
            return;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!(
        "container {id} did not restart within {within:?}:\n{}",
        container_logs(id)
    );
}

/// `key=value` fields of a tracing line.
pub fn fields(line: &str) -> BTreeMap<String, String> {
    line.split_whitespace()
        .filter_map(|w| w.split_once('='))
        .map(|(k, v)| (k.to_string(), v.trim_matches('"').to_string()))
        .collect()
}

/// The newest `delivery` line of each actor process (by epoch) in `logs`: actor id and
/// acknowledged transitions.
pub fn acknowledged(logs: &str) -> BTreeMap<u64, (u32, u64)> {
    let mut out = BTreeMap::new();
    for line in logs.lines().filter(|l| l.contains(" delivery ")) {
        let f = fields(line);
        if let (Some(e), Some(a), Some(t)) = (
            f.get("epoch").and_then(|v| v.parse::<u64>().ok()),
            f.get("actor").and_then(|v| v.parse::<u32>().ok()),
            f.get("acked_transitions")
                .and_then(|v| v.parse::<u64>().ok()),
        ) {
            // Lines come in order per container; acked counts only grow.
            let entry = out.entry(e).or_insert((a, t));
            entry.1 = entry.1.max(t);
        }
    }
    out
}

/// What the delivery check found.
#[derive(Debug, Clone, Copy)]
pub struct Delivery {
    /// Transitions the actors had acknowledged (their newest `delivery` lines).
    pub acknowledged: u64,
    /// Transitions the learner stored over the run, by actor process.
    pub stored: u64,
    /// Actor processes seen.
    pub processes: usize,
}

/// Every actor process's acknowledged transitions were stored, each stored batch once (its
/// seqs 1..=n, n batches), and the stored transitions are the learner's env steps plus the
/// pre-fill: nothing lost, nothing twice.
pub fn check_delivery(summary: &serde_json::Value, actor_logs: &str, context: &str) -> Delivery {
    let streams = summary["streams"]
        .as_array()
        .unwrap_or_else(|| panic!("the summary lists no actor processes: {summary}"));
    let mut stored_by_epoch = BTreeMap::new();
    let mut stored = 0;
    for s in streams {
        let (epoch, batches, first, last, t) = (
            s["sender_epoch"].as_u64().unwrap(),
            s["batches"].as_u64().unwrap(),
            s["first_seq"].as_u64().unwrap(),
            s["last_seq"].as_u64().unwrap(),
            s["transitions"].as_u64().unwrap(),
        );
        assert_eq!(
            (first, batches),
            (1, last),
            "actor process {s}: stored batches are not seqs 1..={last} once each\n{context}"
        );
        stored_by_epoch.insert(epoch, t);
        stored += t;
    }
    assert_eq!(
        stored,
        summary["env_steps"].as_u64().unwrap() + PREFILL,
        "stored transitions are not the learner's env steps + pre-fill: {summary}"
    );
    let acked = acknowledged(actor_logs);
    assert!(
        !acked.is_empty(),
        "no delivery lines in the actor logs\n{context}"
    );
    let mut acknowledged_total = 0;
    for (epoch, (actor, t)) in &acked {
        let s = stored_by_epoch.get(epoch).copied().unwrap_or(0);
        assert!(
            s >= *t,
            "actor {actor} epoch {epoch}: {t} transitions acknowledged, {s} stored: {summary}\n{context}"
        );
        acknowledged_total += t;
    }
    Delivery {
        acknowledged: acknowledged_total,
        stored,
        processes: streams.len(),
    }
}

/// One row of the fault table (printed with its header, so each test's output reads alone).
pub fn print_row(fault: &str, checked: &str, d: &Delivery, recover: Duration) {
    println!(
        "| fault | what was checked | acknowledged | stored | actor processes | time to recover |"
    );
    println!("|---|---|---|---|---|---|");
    println!(
        "| {fault} | {checked} | {} | {} | {} | {:.1} s |",
        d.acknowledged,
        d.stored,
        d.processes,
        recover.as_secs_f64()
    );
}

/// The actor id each container of `service` leased (its newest `leased an actor id` line).
pub fn leased_ids(dep: &Deployment, service: &str) -> Vec<u32> {
    dep.containers(service)
        .iter()
        .filter_map(|c| {
            container_logs(c)
                .lines()
                .rfind(|l| l.contains("leased an actor id"))
                .and_then(|l| fields(l).get("actor").and_then(|v| v.parse().ok()))
        })
        .collect()
}
