//! `skild dynamics train/eval` through the real binary on a tiny budget: the run directory is
//! written, held-out graph metrics are logged, a run directory is never clobbered, and the
//! checkpoint evaluates.

use std::process::{Command, Output};

fn skild(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skild"))
        .args(args)
        .output()
        .expect("run skild")
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn tiny_dynamics_run_writes_metrics_checkpoint_and_evaluates() {
    let run = std::env::temp_dir().join(format!("skild-dyn-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let run_s = run.to_str().unwrap();
    let args = [
        "dynamics",
        "train",
        "--env",
        "installing_printer",
        "--steps",
        "400",
        "--eval-every",
        "200",
        "--eval-transitions",
        "64",
        "--run-dir",
        run_s,
    ];
    let out = skild(&args);
    let s = text(&out);
    assert!(out.status.success(), "{s}");
    assert!(
        s.contains("edge precision") && s.contains("row confusion"),
        "{s}"
    );
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert!(
        metrics.starts_with("step,wall_time,name,value\n"),
        "{metrics}"
    );
    let recall_rows = metrics
        .lines()
        .filter(|l| l.contains(",graphs/recall,"))
        .count();
    assert_eq!(
        recall_rows, 2,
        "one held-out evaluation per 200 steps: {metrics}"
    );
    assert!(run.join("config.toml").is_file() && run.join("graph_eval.txt").is_file());
    let ckpt = run.join("checkpoints/latest");
    assert!(ckpt.join("dynamics.safetensors").is_file() && ckpt.join("meta.json").is_file());

    let again = skild(&args);
    assert!(!again.status.success());
    assert!(text(&again).contains("already exists"), "{}", text(&again));

    let eval = skild(&[
        "dynamics",
        "eval",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--episodes",
        "1",
    ]);
    let s = text(&eval);
    assert!(eval.status.success(), "{s}");
    assert!(
        s.contains("installing_printer after 400 env steps (80 updates)"),
        "{s}"
    );
    assert!(s.contains("transitions 150"), "{s}");
    std::fs::remove_dir_all(&run).unwrap();
}
