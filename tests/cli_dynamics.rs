//! `skild dynamics train/eval/sampling` through the real binary on a tiny budget: the run
//! directory is an ordinary one (the same checkpoint store and `latest` pointer as every run),
//! held-out graph metrics are logged, a run directory is never clobbered, the checkpoint
//! evaluates, and `--resume` continues the run from it.

mod common;

use common::{skild, text};

/// The tiny config's printer: 4 envs × 150 steps = 600 env steps between episode boundaries.
fn dynamics_args<'a>(run: &'a str, config: &'a str, steps: &'a str) -> Vec<&'a str> {
    vec![
        "dynamics",
        "train",
        "--env",
        "installing_printer",
        "--steps",
        steps,
        "--eval-every",
        "600",
        "--eval-transitions",
        "64",
        "--config",
        config,
        "--run-dir",
        run,
    ]
}

/// The newest checkpoint folder of a run.
fn latest(run: &std::path::Path) -> std::path::PathBuf {
    let name = std::fs::read_to_string(run.join("checkpoints/latest")).unwrap();
    run.join("checkpoints").join(name.trim())
}

#[test]
fn tiny_dynamics_run_writes_metrics_checkpoint_and_evaluates() {
    let run = common::scratch("dyn-test");
    let run_s = run.to_str().unwrap();
    let config = common::tiny_config();
    let config_s = config.to_str().unwrap();
    let args = dynamics_args(run_s, config_s, "1200");
    let out = skild(&args);
    let s = text(&out);
    assert!(out.status.success(), "{s}");
    assert!(
        s.contains("edge precision") && s.contains("row confusion"),
        "{s}"
    );
    // 0.2 dynamics updates per env step (the spec's warm-up ratio), nothing else trains.
    assert!(s.contains("(1200 env steps, 240 updates"), "{s}");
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
        "one held-out evaluation per 600 steps: {metrics}"
    );
    assert!(run.join("config.toml").is_file() && run.join("graph_eval.txt").is_file());
    // The one checkpoint layout: numbered folders, a `latest` pointer, no placeholder files.
    let ckpt = latest(&run);
    assert!(ckpt.ends_with("000000001200"), "{}", ckpt.display());
    for f in [
        "dynamics.safetensors",
        "replay.bin",
        "state.json",
        "config.toml",
    ] {
        assert!(ckpt.join(f).is_file(), "missing {f}");
    }
    assert!(!ckpt.join("weights.safetensors").exists());

    let again = skild(&args);
    assert!(!again.status.success());
    assert!(
        text(&again).contains("already holds a run"),
        "{}",
        text(&again)
    );

    let eval = skild(&["dynamics", "eval", "--checkpoint", run_s, "--episodes", "1"]);
    let s = text(&eval);
    assert!(eval.status.success(), "{s}");
    assert!(
        s.contains("installing_printer after 1200 env steps (240 updates)"),
        "{s}"
    );
    assert!(s.contains("transitions 150"), "{s}");

    // Where the dynamics PER draws, read from the run's replay (the run dir resolves to latest).
    let sampling = skild(&["dynamics", "sampling", "--checkpoint", run_s]);
    let s = text(&sampling);
    assert!(sampling.status.success(), "{s}");
    assert!(
        s.contains("installing_printer at 1200 env steps (240 updates): 1200 stored transitions, dynamics priority Surprise"),
        "{s}"
    );
    let moves = s
        .lines()
        .find(|l| l.starts_with("agent, action -> agent "))
        .unwrap_or_else(|| panic!("no row of agent moves: {s}"));
    let cols: Vec<f64> = moves
        .split_whitespace()
        .rev()
        .take(4)
        .map(|c| c.parse().unwrap())
        .collect();
    // ratio = draw % / data %, and random play moves the agent in some of the 1200 steps.
    let (ratio, draw, data) = (cols[0], cols[1], cols[2]);
    assert!(data > 0.0 && draw > 0.0, "{moves}");
    assert!((ratio - draw / data).abs() < 0.01, "{moves}");
    let copy = run.join("copies/of/checkpoint");
    std::fs::create_dir_all(&copy).unwrap();
    std::fs::copy(ckpt.join("state.json"), copy.join("state.json")).unwrap();
    let bad = skild(&[
        "dynamics",
        "sampling",
        "--checkpoint",
        copy.to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(text(&bad).contains("config.toml"), "{}", text(&bad));

    // A threshold sweep re-thresholds one inference pass; the dump holds every transition.
    let dump = run.join("eval.csv");
    let sweep = skild(&[
        "dynamics",
        "eval",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--episodes",
        "1",
        "--cmi-thresholds",
        "1e9,0.02",
        "--correct-threshold",
        "0.2",
        "--dump-csv",
        dump.to_str().unwrap(),
    ]);
    let s = text(&sweep);
    assert!(sweep.status.success(), "{s}");
    assert!(
        s.contains("== edge threshold ε = 0.02 ==")
            && s.contains("== edge threshold ε = 1000000000 =="),
        "{s}"
    );
    assert!(s.contains("correct iff NLL < 0.2"), "{s}");
    let csv = std::fs::read_to_string(&dump).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    // transition, action, 10 + 10 variables, 3 + 3 graph rows, 3 × 4 pCMI values, 10 NLLs.
    assert_eq!(
        rows[0].len(),
        2 + 20 + 6 + 12 + 10,
        "{}",
        csv.lines().next().unwrap()
    );
    assert_eq!(rows.len(), 151, "header + one row per transition");
    assert!(rows.iter().all(|r| r.len() == rows[0].len()));
    assert!(rows[0].contains(&"cmi_printer_to_agent") && rows[0].contains(&"gt_agent"));
    assert!(rows[0].contains(&"nll_printer_0") && rows[0][40] == "nll_agent_0");
    assert!(rows[1..]
        .iter()
        .all(|r| r[28..].iter().all(|c| c.parse::<f32>().unwrap() >= 0.0)));
    // The inferred rows are at the first ε given: at ε = 1e9 no row keeps a parent but itself.
    for r in &rows[1..] {
        for (i, c) in r[25..28].iter().enumerate() {
            let bits: u32 = c.parse().unwrap();
            assert!(bits & !(1 << i) == 0, "row {i} = {bits} at ε 1e9");
        }
    }
    for (flag, named) in [
        ("--cmi-thresholds=-1", "--cmi-thresholds: -1"),
        ("--correct-threshold=0", "--correct-threshold: 0"),
    ] {
        let bad = skild(&[
            "dynamics",
            "eval",
            "--checkpoint",
            ckpt.to_str().unwrap(),
            flag,
        ]);
        assert!(!bad.status.success(), "{flag} was accepted");
        assert!(text(&bad).contains(named), "{}", text(&bad));
    }

    // --resume continues from the checkpoint up to the new total, appending to metrics.csv.
    let mut resume = dynamics_args(run_s, config_s, "2400");
    resume.push("--resume");
    let out = skild(&resume);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("(2400 env steps, 480 updates"),
        "{}",
        text(&out)
    );
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let steps: Vec<&str> = metrics
        .lines()
        .filter(|l| l.contains(",graphs/recall,"))
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(steps, ["600", "1200", "1800", "2400"], "{metrics}");
    assert_eq!(metrics.matches("step,wall_time").count(), 1, "{metrics}");
    let eval = skild(&["dynamics", "eval", "--checkpoint", run_s, "--episodes", "1"]);
    assert!(
        text(&eval).contains("after 2400 env steps (480 updates)"),
        "{}",
        text(&eval)
    );

    // A resume that would change what was trained is refused, naming the flag.
    let mut wrong = resume.clone();
    wrong[3] = "thawing";
    let out = skild(&wrong);
    assert!(!out.status.success());
    assert!(text(&out).contains("--env thawing"), "{}", text(&out));
    std::fs::remove_dir_all(&run).ok();
}

#[test]
fn resume_without_a_run_names_the_missing_file() {
    let run = common::scratch("dyn-noresume");
    let out = skild(&[
        "dynamics",
        "train",
        "--env",
        "installing_printer",
        "--steps",
        "100",
        "--run-dir",
        run.to_str().unwrap(),
        "--resume",
    ]);
    assert!(!out.status.success());
    assert!(text(&out).contains("config.toml"), "{}", text(&out));
}

/// Ctrl-C (SIGINT) between eval points writes a checkpoint at the current step and exits with
/// 130; `--resume` continues from that step (the interrupted episodes start again), not from
/// the last eval point.
#[test]
fn ctrl_c_checkpoints_the_warm_up_where_it_stopped() {
    let run = common::scratch("dyn-ctrl-c");
    let config = common::tiny_config();
    let mut cmd = common::skild_cmd();
    cmd.args(["dynamics", "train", "--env", "installing_printer"])
        .args(["--steps", "1000000", "--eval-every", "1000000"])
        .args(["--eval-transitions", "64", "--config"])
        .arg(&config)
        .arg("--run-dir")
        .arg(&run)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    let mut child = common::KillOnDrop(cmd.spawn().unwrap());
    // metrics.csv is written after the handler is installed; let a few hundred steps run.
    while !run.join("metrics.csv").exists() {
        assert!(child.0.try_wait().unwrap().is_none(), "the run ended early");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    // SAFETY: kill(2) on our own child's pid has no memory effects.
    assert_eq!(unsafe { libc::kill(child.0.id() as i32, libc::SIGINT) }, 0);
    let status = child.0.wait().unwrap();
    assert_eq!(status.code(), Some(130), "exit status {status}");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(latest(&run).join("state.json")).unwrap())
            .unwrap();
    let stopped_at = state["training"]["env_step"].as_u64().unwrap();
    assert!(stopped_at > 0 && stopped_at < 1_000_000, "{state}");

    let total = (stopped_at + 100).to_string();
    let out = common::skild(&[
        "dynamics",
        "train",
        "--env",
        "installing_printer",
        "--steps",
        &total,
        "--eval-every",
        "1000000",
        "--eval-transitions",
        "64",
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        run.to_str().unwrap(),
        "--resume",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    // The restarted episodes end together 600 env steps later: the first boundary past --steps.
    let end = stopped_at + 600;
    assert!(
        text(&out).contains(&format!("({end} env steps")),
        "{}",
        text(&out)
    );
    std::fs::remove_dir_all(&run).ok();
}

/// `dynamics eval` reads the dynamics model of a `train --local` run on learned graphs (its run
/// dir), and names the reason when a run has none (ground-truth graphs).
#[test]
fn a_skill_runs_dynamics_model_evaluates() {
    let train = |run: &std::path::Path, graphs: &str| {
        common::run_ok(&mut common::train_local_cmd(
            &common::tiny_config(),
            run,
            graphs,
            600,
            &[],
        ))
    };
    let learned = common::scratch("dyn-eval-learned");
    train(&learned, "learned");
    let latest = std::fs::read_to_string(learned.join("checkpoints/latest")).unwrap();
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            learned
                .join("checkpoints")
                .join(latest.trim())
                .join("state.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let updates = state["training"]["counters"]["dynamics_updates"]
        .as_u64()
        .unwrap();
    assert!(updates > 0, "{state}");
    let eval = skild(&[
        "dynamics",
        "eval",
        "--checkpoint",
        learned.to_str().unwrap(),
        "--episodes",
        "1",
    ]);
    let s = text(&eval);
    assert!(eval.status.success(), "{s}");
    // The update count is the loaded trainer's own: a fresh model would say 0.
    let head = format!(
        "installing_printer after {} env steps ({updates} updates)",
        state["training"]["env_step"]
    );
    assert!(s.contains(&head), "wanted `{head}` in:\n{s}");
    assert!(s.contains("edge precision"), "{s}");

    let truth = common::scratch("dyn-eval-truth");
    train(&truth, "ground-truth");
    let eval = skild(&["dynamics", "eval", "--checkpoint", truth.to_str().unwrap()]);
    assert!(!eval.status.success());
    assert!(
        text(&eval).contains("ground-truth graphs") && text(&eval).contains("no dynamics model"),
        "{}",
        text(&eval)
    );
    for dir in [&learned, &truth] {
        std::fs::remove_dir_all(dir).ok();
    }
}
