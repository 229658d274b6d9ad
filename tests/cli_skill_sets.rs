//! Released skill sets: `skild skills export` writes a set that `eval graphs` and the task phase
//! use as they use the checkpoint it came from, and every set shipped in `models/` loads and
//! evaluates to the figures its manifest records.

mod common;

use common::{run_ok, scratch, skild, skild_cmd, text, tiny_config};
use skild_learner::skill_set::{Manifest, SkillSet};
use std::path::{Path, PathBuf};

fn train(run_dir: &Path, extra: &[&str]) {
    let mut cmd = skild_cmd();
    cmd.args(["train", "--local", "--env", "installing_printer"])
        .args(["--graphs", "ground-truth", "--steps", "1200", "--seed", "2"])
        .arg("--no-bar")
        .arg("--config")
        .arg(tiny_config())
        .arg("--run-dir")
        .arg(run_dir)
        .args(extra);
    run_ok(&mut cmd);
}

/// `eval graphs` on `checkpoint`: its stdout and its `--json` result.
fn eval_graphs(checkpoint: &Path, episodes: usize, seed: u64) -> (String, serde_json::Value) {
    let json = checkpoint.with_extension("eval.json");
    let mut cmd = skild_cmd();
    cmd.args(["eval", "graphs", "--checkpoint"])
        .arg(checkpoint)
        .args(["--episodes", &episodes.to_string()])
        .args(["--seed", &seed.to_string(), "--json"])
        .arg(&json);
    // The line naming the JSON file differs by path only.
    let out: String = run_ok(&mut cmd)
        .lines()
        .filter(|l| !l.starts_with("wrote "))
        .map(|l| format!("{l}\n"))
        .collect();
    let value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    std::fs::remove_file(&json).ok();
    (out, value)
}

/// The graph selection of a checkpoint's `eval graphs --json`: one entry per history row, each
/// induced in the replay, π_G's probabilities summing to 100 %, the evaluation's executions of
/// each row matching its reach lines.
fn check_selection(json: &serde_json::Value, text: &str) {
    let rows = json["selection"].as_array().expect("a selection");
    let history: usize = text
        .split_whitespace()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .expect("`graph selection: the N history rows`");
    assert_eq!(rows.len(), history, "{text}");
    let mut percent = 0.0;
    for r in rows {
        assert!(r["replay_count"].as_i64().unwrap() > 0, "{r}");
        let p = r["policy_percent"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&p), "{r}");
        percent += p;
        let reached = r["eval_reached"].as_array().unwrap();
        assert!(reached[0].as_u64() <= reached[1].as_u64(), "{r}");
        assert!(text.contains(r["row"].as_str().unwrap()), "{text}");
    }
    assert!(
        (percent - 100.0).abs() < 1e-3 * rows.len() as f64,
        "π_G's probabilities sum to {percent} %"
    );
    assert!(
        rows.iter().any(|r| r["executions"].as_u64().unwrap() > 0),
        "the replay holds skill executions of history rows"
    );
}

fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap())
        .filter(|m| m.is_file())
        .map(|m| m.len())
        .sum()
}

fn latest_checkpoint(run: &Path) -> PathBuf {
    let name = std::fs::read_to_string(run.join("checkpoints/latest")).unwrap();
    run.join("checkpoints").join(name.trim())
}

#[test]
fn an_exported_set_evaluates_and_feeds_the_task_phase_like_its_checkpoint() {
    let skills = scratch("sets-skills");
    train(&skills, &[]);
    let set = scratch("sets-set").join("printer-tiny");
    let mut export = skild_cmd();
    export
        .args(["skills", "export", "--checkpoint"])
        .arg(&skills)
        .arg("--out")
        .arg(&set)
        .args(["--episodes", "6", "--seed", "7"]);
    let out = run_ok(&mut export);
    assert!(out.contains("skill set"), "{out}");

    // Smaller than the checkpoint: no replay, no target nets, no optimiser state.
    let checkpoint = latest_checkpoint(&skills);
    assert!(!set.join("replay.bin").exists());
    assert!(
        folder_bytes(&set) * 2 < folder_bytes(&checkpoint),
        "set {} B, checkpoint {} B",
        folder_bytes(&set),
        folder_bytes(&checkpoint)
    );
    let manifest = Manifest::load(&set).unwrap();
    assert_eq!(manifest.name, "printer-tiny");
    assert_eq!(
        (manifest.env.as_str(), manifest.method.as_str()),
        ("installing_printer", "skild")
    );
    assert_eq!(manifest.env_steps, 1200);
    assert!(
        manifest.trained_with[0].starts_with("skild train --local"),
        "{:?}",
        manifest.trained_with
    );
    assert!(
        manifest.trained_by.contains("(commit "),
        "{}",
        manifest.trained_by
    );
    SkillSet::load(&set).unwrap();

    // The set evaluates as its checkpoint does, and as the manifest says.
    let (set_out, set_json) = eval_graphs(&set, 6, 7);
    let (ckpt_out, ckpt_json) = eval_graphs(&checkpoint, 6, 7);
    // Only the checkpoint has a replay to read π_G's choices off; the rest is the same.
    let (ckpt_common, ckpt_selection) = ckpt_out
        .split_once("graph selection: ")
        .expect("a checkpoint's eval shows its graph selection");
    assert!(!set_out.contains("graph selection"), "{set_out}");
    assert_eq!(set_out, ckpt_common, "same rows, shares and replay counts");
    assert!(set_json.get("selection").is_none(), "{set_json}");
    check_selection(&ckpt_json, ckpt_selection);
    let rows = &set_json["ground_truth"];
    assert_eq!(rows, &ckpt_json["ground_truth"]);
    let recorded = serde_json::to_value(&manifest.eval.ground_truth).unwrap();
    assert_eq!(rows, &recorded, "the manifest's figures are the set's");

    // A task phase on the set learns exactly what one on the checkpoint learns.
    let from_set = scratch("sets-task-from-set");
    let from_ckpt = scratch("sets-task-from-checkpoint");
    for (run, source) in [(&from_set, &set), (&from_ckpt, &checkpoint)] {
        train(
            run,
            &[
                "--task",
                "install_printer",
                "--skills",
                source.to_str().unwrap(),
            ],
        );
    }
    for file in ["upper.safetensors", "acting_weights.safetensors"] {
        let a = std::fs::read(latest_checkpoint(&from_set).join(file)).unwrap();
        let b = std::fs::read(latest_checkpoint(&from_ckpt).join(file)).unwrap();
        assert!(a == b, "{file} differs between the task runs");
    }

    // What a set cannot be used for is refused, naming why.
    let again = skild(&[
        "skills",
        "export",
        "--checkpoint",
        skills.to_str().unwrap(),
        "--out",
        set.to_str().unwrap(),
    ]);
    assert!(!again.status.success() && text(&again).contains("not empty"));
    let task_export = skild(&[
        "skills",
        "export",
        "--checkpoint",
        from_set.to_str().unwrap(),
        "--out",
        scratch("sets-from-task").to_str().unwrap(),
    ]);
    assert!(
        !task_export.status.success() && text(&task_export).contains("task-phase checkpoint"),
        "{}",
        text(&task_export)
    );
    let other_method = scratch("sets-task-diayn");
    let mut cmd = skild_cmd();
    cmd.args(["train", "--local", "--env", "installing_printer"])
        .args([
            "--graphs",
            "ground-truth",
            "--steps",
            "600",
            "--method",
            "diayn",
        ])
        .args(["--task", "install_printer", "--no-bar", "--skills"])
        .arg(&set)
        .arg("--config")
        .arg(tiny_config())
        .arg("--run-dir")
        .arg(&other_method);
    let out = cmd.output().unwrap();
    assert!(
        !out.status.success() && text(&out).contains("train.method = skild"),
        "{}",
        text(&out)
    );
    for dir in [&skills, &set, &from_set, &from_ckpt, &other_method] {
        std::fs::remove_dir_all(dir).ok();
    }
}

/// The sets shipped in `models/`: at most 25 MB in all, each with a manifest; each evaluates to
/// its manifest's figures. Those figures were measured on one CPU; another CPU type sums the
/// matrix products in another order, which can flip a near-tied action and change an episode,
/// so a share may move by a few episodes there (a wrongly loaded net moves it far more).
#[test]
fn released_sets_in_models_load_and_evaluate_to_their_manifest() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut sets: Vec<PathBuf> = std::fs::read_dir(&models)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    sets.sort();
    assert!(!sets.is_empty(), "no skill set in {}", models.display());
    let total: u64 = sets.iter().map(|s| folder_bytes(s)).sum();
    assert!(total <= 25_000_000, "models/ holds {total} bytes");
    for set in sets {
        let manifest = Manifest::load(&set).unwrap();
        assert_eq!(
            set.file_name().unwrap().to_str().unwrap(),
            manifest.name,
            "{}",
            set.display()
        );
        let loaded = SkillSet::load(&set).unwrap();
        assert_eq!(loaded.config.env.id, manifest.env);
        assert_eq!(loaded.config.train.method.name(), manifest.method);
        let (_, json) = eval_graphs(&set, manifest.eval.episodes, manifest.eval.seed);
        let rows = json["ground_truth"].as_object().unwrap();
        let slack = 100.0 * 5.0 / manifest.eval.episodes as f64;
        for (row, &recorded) in &manifest.eval.ground_truth {
            let got = rows.get(row).and_then(|v| v.as_f64()).unwrap_or(0.0);
            assert!(
                (got - recorded).abs() <= slack,
                "{}: {row}: {got}% now, {recorded}% in the manifest",
                manifest.name
            );
        }
    }
}
