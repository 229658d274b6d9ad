//! `skild model-server` and `skild stats` through the real binary: the server prints its bound
//! addresses, serves published weights' figures to `skild stats --json`, `--watch` streams,
//! an unreachable address exits 1, and SIGTERM stops the server cleanly.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

const WAIT: Duration = Duration::from_secs(30);

fn skild(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skild"))
        .args(args)
        .output()
        .expect("run skild")
}

/// A child process killed when the test ends, however it ends.
struct Running {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Running {
    fn spawn(args: &[&str]) -> Running {
        let mut child = Command::new(env!("CARGO_BIN_EXE_skild"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start skild");
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Running { child, lines }
    }

    fn line(&self) -> String {
        self.lines.recv_timeout(WAIT).expect("a line of output")
    }

    /// SIGTERM, then the exit status (killed if it does not stop).
    fn terminate(mut self) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(sent.success(), "kill -TERM {pid}");
        for _ in 0..300 {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("skild did not stop on SIGTERM");
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn after<'a>(line: &'a str, prefix: &str) -> &'a str {
    line.strip_prefix(prefix)
        .unwrap_or_else(|| panic!("{line:?} does not start with {prefix:?}"))
}

#[test]
fn model_server_serves_stats_to_skild_stats_and_stops_on_sigterm() {
    let server = Running::spawn(&[
        "model-server",
        "--addr",
        "127.0.0.1:0",
        "--metrics-addr",
        "127.0.0.1:0",
        "--keep",
        "2",
    ]);
    let addr = after(&server.line(), "model-server grpc ").to_string();
    let metrics = after(&server.line(), "model-server metrics ").to_string();
    assert!(
        metrics.starts_with("http://127.0.0.1:") && metrics.ends_with("/metrics"),
        "{metrics}"
    );

    let out = skild(&["stats", "--addr", &addr, "--json"]);
    assert!(out.status.success(), "{out:?}");
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["protocol_version"], 1);
    assert_eq!(s["weight_version"], 0);

    // A learner publishes two versions; the figures follow.
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let mut publisher = skild_model_server::WeightsPublisher::new(&addr).unwrap();
        for v in 1..=2 {
            let bytes = skild_model_server::synthetic_safetensors(1000, v as u32);
            let w = skild_model_server::Weights::new(v, 10 * v, 500 * v, bytes);
            assert_eq!(publisher.publish(&w).await.unwrap(), v);
        }
    });
    let out = skild(&["stats", "--addr", &addr, "--json"]);
    assert!(out.status.success(), "{out:?}");
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (s["weight_version"].as_u64(), s["env_steps"].as_u64()),
        (Some(2), Some(1000))
    );
    assert_eq!(s["actors_connected"], 0);

    let out = skild(&["stats", "--addr", &addr]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{out:?}");
    assert!(
        table.lines().any(|l| l.trim() == "weight version    2"),
        "{table}"
    );

    let watch = Running::spawn(&[
        "stats",
        "--addr",
        &addr,
        "--json",
        "--watch",
        "--interval-ms",
        "50",
    ]);
    for _ in 0..2 {
        let s: serde_json::Value = serde_json::from_str(&watch.line()).unwrap();
        assert_eq!(s["weight_version"], 2);
    }
    drop(watch);

    let status = server.terminate();
    assert!(
        status.success(),
        "model-server exits 0 on SIGTERM: {status:?}"
    );
    let out = skild(&["stats", "--addr", &addr, "--timeout-ms", "2000"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
}

#[test]
fn stats_against_nothing_exits_1_naming_the_address() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("127.0.0.1:{port}");
    let out = skild(&["stats", "--addr", &addr, "--timeout-ms", "2000"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("no stats from {addr}: cannot reach")),
        "{err}"
    );
}
