//! `skild train --local`, `skild eval`, `skild plot` end to end through the binary, on the tiny
//! test config (small nets, short phases).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn skild() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skild"))
}

fn tiny_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/configs/tiny.toml")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("skild-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run skild");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "skild failed ({}):\nstdout:\n{stdout}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn train(run_dir: &Path, graphs: &str, steps: u64, extra: &[&str]) -> String {
    let mut cmd = skild();
    cmd.args([
        "train",
        "--local",
        "--env",
        "installing_printer",
        "--graphs",
        graphs,
    ])
    .args(["--steps", &steps.to_string(), "--seed", "3", "--no-bar"])
    .arg("--config")
    .arg(tiny_config())
    .arg("--run-dir")
    .arg(run_dir)
    .args(extra);
    run_ok(&mut cmd)
}

/// metrics.csv as name → (step → value).
fn metrics(run_dir: &Path) -> BTreeMap<String, BTreeMap<u64, f64>> {
    let text = std::fs::read_to_string(run_dir.join("metrics.csv")).unwrap();
    let mut out: BTreeMap<String, BTreeMap<u64, f64>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        out.entry(f[2].to_string())
            .or_default()
            .insert(f[0].parse().unwrap(), f[3].parse().unwrap());
    }
    out
}

#[test]
fn ground_truth_run_trains_every_learner_checkpoints_and_evaluates() {
    let dir = scratch("train-gt");
    // printer: 4 envs × 150 steps = 600 env steps per episode round.
    let out = train(&dir, "ground-truth", 1800, &[]);
    assert!(out.contains("finished at 1800 env steps"), "{out}");
    for f in [
        "config.toml",
        "run.json",
        "metrics.csv",
        "checkpoints/latest",
    ] {
        assert!(dir.join(f).exists(), "missing {f}");
    }
    let m = metrics(&dir);
    for name in [
        "losses/rainbow",
        "losses/diayn",
        "charts/SPS",
        "charts/graph_coverage",
    ] {
        assert!(
            m.contains_key(name),
            "metric {name} missing: {:?}",
            m.keys()
        );
    }
    // Skill phase from 300 steps: the history fills and π_G is updated.
    let coverage = m["charts/graph_coverage"].values().last().copied().unwrap();
    assert!(coverage >= 1.0, "no graph-history rows after training");
    assert!(m.contains_key("losses/ppo_value"), "π_G never updated");
    assert!(m.contains_key("test/success"));
    // Evaluation and plotting of the finished run.
    let recording = dir.join("eval-graphs.jsonl");
    let vis = run_ok(
        skild()
            .args(["eval", "graphs", "--episodes", "4", "--checkpoint"])
            .arg(&dir)
            .arg("--record")
            .arg(&recording),
    );
    assert!(vis.contains("% of 4 episodes"), "{vis}");
    assert!(vis.contains("-> "), "{vis}");
    // The recorded episodes are the evaluated ones, in the trace format: they replay exactly.
    assert!(vis.contains("recorded 4 episodes"), "{vis}");
    let replay = run_ok(skild().args(["env", "replay"]).arg(&recording));
    assert!(replay.contains("4/4 episodes match"), "{replay}");
    let task = run_ok(
        skild()
            .args(["eval", "task", "--episodes", "4", "--checkpoint"])
            .arg(&dir),
    );
    assert!(task.contains("success rate"), "{task}");
    let plot = run_ok(skild().args(["plot", "--run-dir"]).arg(&dir));
    assert!(dir.join("curves.png").is_file(), "{plot}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn resume_continues_bit_for_bit() {
    let whole = scratch("resume-whole");
    let split = scratch("resume-split");
    train(&whole, "learned", 1200, &[]);
    train(&split, "learned", 600, &[]);
    train(&split, "learned", 1200, &["--resume"]);
    let (a, b) = (metrics(&whole), metrics(&split));
    let mut compared = 0;
    for (name, series) in &a {
        if !name.starts_with("losses/") {
            continue;
        }
        let last = series.iter().next_back().unwrap();
        let other = b[name]
            .get(last.0)
            .unwrap_or_else(|| panic!("{name} at {}", last.0));
        assert_eq!(
            last.1, other,
            "{name} at step {} differs after resume",
            last.0
        );
        compared += 1;
    }
    assert!(compared >= 2, "too few losses to compare: {:?}", a.keys());
    std::fs::remove_dir_all(&whole).ok();
    std::fs::remove_dir_all(&split).ok();
}

#[test]
fn task_phase_trains_a_fresh_policy_over_frozen_skills() {
    let skills = scratch("task-skills");
    train(&skills, "ground-truth", 1200, &[]);
    let task = scratch("task-run");
    let mut cmd = skild();
    cmd.args([
        "train",
        "--local",
        "--env",
        "installing_printer",
        "--task",
        "install_printer",
    ])
    .args(["--steps", "1200", "--seed", "4", "--no-bar", "--config"])
    .arg(tiny_config())
    .arg("--skills")
    .arg(skills.join("checkpoints/latest"))
    .arg("--run-dir")
    .arg(&task);
    let out = run_ok(&mut cmd);
    assert!(out.contains("finished at 1200 env steps"), "{out}");
    let m = metrics(&task);
    assert!(
        m.contains_key("losses/ppo_policy"),
        "π_task never updated: {:?}",
        m.keys()
    );
    assert!(
        !m.contains_key("losses/rainbow"),
        "frozen skills were trained"
    );
    std::fs::remove_dir_all(&skills).ok();
    std::fs::remove_dir_all(&task).ok();
}

#[test]
fn bad_flags_and_configs_are_named() {
    let out = skild()
        .args(["train", "--env", "printer"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--local"));
    let out = skild()
        .args([
            "train",
            "--local",
            "--env",
            "nope",
            "--run-dir",
            "/tmp/skild-never",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("env.id"));
    let bad = std::env::temp_dir().join(format!("skild-bad-{}.toml", std::process::id()));
    std::fs::write(&bad, "[lower]\nbatch_sise = 3\n").unwrap();
    let out = skild()
        .args(["train", "--local", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("batch_sise"));
    std::fs::remove_file(&bad).ok();
}
