//! Creating, refusing and resuming run directories.

use skild_core::config::SkildConfig;

use super::directory::{OpenMode, RunDir, RUN_CONFIG_FILE};
use super::metrics;
use super::test_dir::TestDir;

fn args(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

#[test]
fn create_writes_config_and_run_json_and_refuses_to_clobber() {
    let dir = TestDir::new("rundir_create");
    let root = dir.path().join("run1");
    let mut config = SkildConfig::default();
    config.train.seed = 3;
    let cmd = args(&["skild", "train", "--run-dir", "run1"]);
    let run = RunDir::open(&root, &config, OpenMode::default(), cmd.clone()).unwrap();
    assert_eq!(SkildConfig::load(&run.config_path()).unwrap(), config);
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.info_path()).unwrap()).unwrap();
    assert_eq!(info["env_id"], "installing_printer");
    assert_eq!(info["seed"], 3);
    assert_eq!(info["command_line"][2], "--run-dir");
    assert!(info["started_at"].as_str().unwrap().ends_with('Z'));
    for sub in ["tb", "checkpoints", "logs"] {
        assert!(root.join(sub).is_dir(), "{sub}");
    }
    assert_eq!(run.latest_checkpoint().unwrap(), None);

    let err = RunDir::open(&root, &config, OpenMode::default(), cmd.clone())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("already holds a run") && err.contains("--resume"),
        "{err}"
    );
    assert_eq!(
        SkildConfig::load(&run.config_path()).unwrap(),
        config,
        "the run is untouched"
    );

    let other = dir.path().join("notes");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("todo.txt"), "x").unwrap();
    let err = RunDir::create(&other, &config, cmd.clone())
        .unwrap_err()
        .to_string();
    assert!(err.contains("not empty"), "{err}");

    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    RunDir::create(&empty, &config, cmd).unwrap();
}

#[test]
fn resume_checks_the_config_and_records_itself() {
    let dir = TestDir::new("rundir_resume");
    let root = dir.path().join("run");
    let config = SkildConfig::default();
    let run = RunDir::create(&root, &config, args(&["skild", "train"])).unwrap();
    let mut w = run.metrics_writer().unwrap();
    w.scalar(metrics::SPS, 10, 5.0).unwrap();
    drop(w);

    let resume = OpenMode {
        resume: true,
        allow_config_change: false,
    };
    let again = RunDir::open(
        &root,
        &config,
        resume,
        args(&["skild", "train", "--resume"]),
    )
    .unwrap();
    assert_eq!(again.info().resumes.len(), 1);
    assert_eq!(again.info().resumes[0].command_line[2], "--resume");
    assert_eq!(again.info().started_at, run.info().started_at);
    assert_eq!(again.read_metrics().unwrap().get(metrics::SPS).len(), 1);

    let mut changed = config.clone();
    changed.upper.lr = 5e-4;
    let err = RunDir::open(&root, &changed, resume, vec![])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`upper.lr` is 0.0001 there but 0.0005 now"),
        "{err}"
    );
    assert!(err.contains(RUN_CONFIG_FILE), "{err}");

    let allow = OpenMode {
        resume: true,
        allow_config_change: true,
    };
    let changed_run = RunDir::open(&root, &changed, allow, vec![]).unwrap();
    assert_eq!(changed_run.info().resumes[1].changed_keys, ["upper.lr"]);
    assert_eq!(
        SkildConfig::load(&changed_run.config_path()).unwrap(),
        changed
    );

    let err = RunDir::open(&dir.path().join("nothing"), &config, resume, vec![])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("not a run directory") && err.contains("config.toml"),
        "{err}"
    );

    std::fs::write(root.join("run.json"), r#"{"env_id": 5}"#).unwrap();
    let err = RunDir::open(&root, &changed, resume, vec![])
        .unwrap_err()
        .to_string();
    assert!(err.contains("run.json") && err.contains("env_id"), "{err}");
}
