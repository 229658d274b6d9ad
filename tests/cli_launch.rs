//! `skild launch --local` end to end: a model server, a learner and two actors as separate
//! processes on loopback — one actor over iceoryx2, one over gRPC.

use std::path::Path;
use std::process::Command;

#[test]
fn launch_runs_model_server_learner_and_two_actors_over_both_transports() {
    let run = std::env::temp_dir().join(format!("skild-test-launch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/configs/tiny.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_skild"))
        .args(["launch", "--local", "--actors", "2", "--grpc-actors", "1"])
        .args([
            "--env",
            "installing_printer",
            "--graphs",
            "ground-truth",
            "--steps",
            "2400",
        ])
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(&run)
        .output()
        .expect("run skild launch");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let logs = stdout
        .lines()
        .find_map(|l| l.strip_prefix("logs in ").and_then(|r| r.split(',').next()))
        .map(str::to_string)
        .unwrap_or_default();
    let log = |name: &str| std::fs::read_to_string(Path::new(&logs).join(name)).unwrap_or_default();
    assert!(
        out.status.success(),
        "launch failed: {stdout}\n{}\nlearner log:\n{}\nactor-0 log:\n{}\nactor-1 log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        log("learner.log"),
        log("actor-0.log"),
        log("actor-1.log")
    );
    assert!(stdout.contains("learner stats 127.0.0.1:"), "{stdout}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("learner_summary.json")).unwrap())
            .unwrap();
    assert!(summary["env_steps"].as_u64().unwrap() >= 2400, "{summary}");
    // Both actors delivered, and every counted env step came from them.
    let per_actor = summary["transitions_per_actor"].as_object().unwrap();
    let total: u64 = per_actor.values().map(|v| v.as_u64().unwrap()).sum();
    assert!(
        per_actor["0"].as_u64().unwrap() > 0 && per_actor["1"].as_u64().unwrap() > 0,
        "{summary}"
    );
    let prefill = 600; // tiny.toml init_random_steps
    assert_eq!(
        total,
        summary["env_steps"].as_u64().unwrap() + prefill,
        "{summary}"
    );
    assert!(summary["gradient_steps"].as_u64().unwrap() > 0, "{summary}");
    // Weights reached the actors with increasing versions.
    for name in ["actor-0.log", "actor-1.log"] {
        let text = log(name);
        let line = text
            .lines()
            .find(|l| l.contains("weight versions loaded"))
            .unwrap_or_else(|| panic!("{name} has no summary:\n{text}"));
        let versions: Vec<u64> = line
            .rsplit('[')
            .next()
            .unwrap()
            .trim_end_matches(']')
            .split(',')
            .filter_map(|v| v.trim().parse().ok())
            .collect();
        assert!(versions.len() >= 2, "{name}: {line}");
        assert!(versions.windows(2).all(|w| w[0] < w[1]), "{name}: {line}");
    }
    // Learning metrics moved.
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert!(metrics.contains("losses/rainbow"), "{metrics}");
    std::fs::remove_dir_all(&run).ok();
}
