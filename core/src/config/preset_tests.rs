//! The presets and overlays of configs/ resolve to exactly the configs of the single files they
//! replaced: each former file's keys are written out here (its TOML without the comments), and
//! each replacement layers the new files and `--set` overrides as the docs show them.
//! Also: configs/spec.toml is the built-in defaults, written out.

use super::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The config of `--config files... --set sets...` (paths relative to the repo root).
fn layered(files: &[&str], sets: &[&str]) -> SkildConfig {
    let files: Vec<PathBuf> = files.iter().map(|f| repo().join(f)).collect();
    let sets: Vec<KeyOverride> = sets.iter().map(|s| s.parse().unwrap()).collect();
    SkildConfig::layered(&SkildConfig::default(), &files, &sets)
        .unwrap_or_else(|e| panic!("{files:?} {sets:?}: {e}"))
}

/// The key/values of the former configs/laptop.toml.
const OLD_LAPTOP: &str = r#"
[env]
num_envs = 20

[train]
env_steps = 100000
init_random_steps = 2000
dynamics_warmup_steps = 30000
lower_warmup_steps = 20000
upper_update_every_env_steps = 10000
schedule_every_env_steps = 10000
test_every_env_steps = 10000
checkpoint_every_env_steps = 10000
"#;

/// The key/values of the former configs/laptop-small-nets.toml.
const OLD_LAPTOP_SMALL_NETS: &str = r#"
[env]
num_envs = 20

[train]
env_steps = 300000
init_random_steps = 2000
dynamics_warmup_steps = 30000
lower_warmup_steps = 20000
upper_update_every_env_steps = 10000
schedule_every_env_steps = 10000
test_every_env_steps = 10000
checkpoint_every_env_steps = 10000

[lower]
hidden = [128, 128]

[upper]
hidden = [128, 128]
"#;

/// The key/values of the former configs/laptop-small-nets-task.toml.
const OLD_LAPTOP_SMALL_NETS_TASK: &str = r#"
[env]
num_envs = 20

[train]
env_steps = 300000
init_random_steps = 2000
dynamics_warmup_steps = 30000
lower_warmup_steps = 20000
upper_update_every_env_steps = 10000
schedule_every_env_steps = 10000
test_every_env_steps = 10000
checkpoint_every_env_steps = 10000

[lower]
hidden = [128, 128]

[upper]
task_policy_selects_z = true
hidden = [128, 128]
"#;

/// The key/values of the former configs/laptop-small-nets-task-fast.toml.
const OLD_LAPTOP_SMALL_NETS_TASK_FAST: &str = r#"
[env]
num_envs = 20

[train]
env_steps = 300000
init_random_steps = 2000
dynamics_warmup_steps = 30000
lower_warmup_steps = 20000
upper_update_every_env_steps = 10000
schedule_every_env_steps = 10000
test_every_env_steps = 10000
checkpoint_every_env_steps = 10000

[lower]
hidden = [128, 128]

[upper]
task_policy_selects_z = true
hidden = [128, 128]
lr = 0.001
repeat_per_collect = 10
minibatch_size = 256
"#;

/// The key/values of the former configs/laptop-small-nets-task-fast-noise-free.toml.
const OLD_LAPTOP_SMALL_NETS_TASK_FAST_NOISE_FREE: &str = r#"
[env]
num_envs = 20

[train]
env_steps = 300000
init_random_steps = 2000
dynamics_warmup_steps = 30000
lower_warmup_steps = 20000
upper_update_every_env_steps = 10000
schedule_every_env_steps = 10000
test_every_env_steps = 10000
checkpoint_every_env_steps = 10000

[lower]
explore_in_task_phase = false
hidden = [128, 128]

[upper]
task_policy_selects_z = true
hidden = [128, 128]
lr = 0.001
repeat_per_collect = 10
minibatch_size = 256
"#;

/// The key/values of the former configs/laptop-small-nets-history-min20.toml.
const OLD_LAPTOP_SMALL_NETS_HISTORY_MIN20: &str = r#"
[env]
num_envs = 20

[train]
env_steps = 300000
init_random_steps = 2000
dynamics_warmup_steps = 30000
lower_warmup_steps = 20000
upper_update_every_env_steps = 10000
schedule_every_env_steps = 10000
test_every_env_steps = 10000
checkpoint_every_env_steps = 10000

[lower]
hidden = [128, 128]

[upper]
hidden = [128, 128]
history_min_count = 20
"#;

/// The key/values of the former configs/laptop-small-nets-spec-warmup.toml.
const OLD_LAPTOP_SMALL_NETS_SPEC_WARMUP: &str = r#"
[env]
num_envs = 20

[train]
env_steps = 600000
init_random_steps = 2000
dynamics_warmup_steps = 300000
lower_warmup_steps = 20000
upper_update_every_env_steps = 10000
schedule_every_env_steps = 10000
test_every_env_steps = 10000
checkpoint_every_env_steps = 10000

[lower]
hidden = [128, 128]

[upper]
hidden = [128, 128]
"#;

/// The key/values of the former configs/dynamics-no-mixup.toml.
const OLD_DYNAMICS_NO_MIXUP: &str = r#"
[dynamics]
mixup_alpha = 0.0
"#;

/// The key/values of the former configs/dynamics-no-mixup-nll-priority.toml.
const OLD_DYNAMICS_NO_MIXUP_NLL_PRIORITY: &str = r#"
[dynamics]
mixup_alpha = 0.0

[replay]
dynamics_priority = "nll"
"#;

/// The key/values of the former configs/dynamics-no-mixup-5x-updates.toml.
const OLD_DYNAMICS_NO_MIXUP_5X_UPDATES: &str = r#"
[dynamics]
mixup_alpha = 0.0

[train]
dynamics_updates_per_env_step = 1.0
"#;

/// The key/values of the former configs/bench-service.toml.
const OLD_BENCH_SERVICE: &str = r#"
[env]
num_envs = 20

[train]
init_random_steps = 500
dynamics_warmup_steps = 500
lower_warmup_steps = 500
upper_update_every_env_steps = 10000
schedule_every_env_steps = 1000
test_every_env_steps = 1000000
checkpoint_every_env_steps = 1000000
"#;

const LAPTOP: &str = "configs/laptop.toml";
const SMALL_NETS: &str = "configs/overlays/small-nets.toml";
const NO_MIXUP: &str = "configs/overlays/no-mixup.toml";
const SKILL_STEPS: &str = "train.env_steps=300000";

/// Each former file, and the `--config` files and `--set` overrides that replace it.
fn replacements() -> Vec<(
    &'static str,
    &'static str,
    Vec<&'static str>,
    Vec<&'static str>,
)> {
    vec![
        ("laptop", OLD_LAPTOP, vec![LAPTOP], vec![]),
        (
            "laptop-small-nets",
            OLD_LAPTOP_SMALL_NETS,
            vec![LAPTOP, SMALL_NETS],
            vec![SKILL_STEPS],
        ),
        (
            "laptop-small-nets-task",
            OLD_LAPTOP_SMALL_NETS_TASK,
            vec![LAPTOP, SMALL_NETS, "configs/overlays/task-selects-z.toml"],
            vec![SKILL_STEPS],
        ),
        (
            "laptop-small-nets-task-fast",
            OLD_LAPTOP_SMALL_NETS_TASK_FAST,
            vec![LAPTOP, SMALL_NETS, "configs/overlays/task-fast.toml"],
            vec![SKILL_STEPS],
        ),
        (
            "laptop-small-nets-task-fast-noise-free",
            OLD_LAPTOP_SMALL_NETS_TASK_FAST_NOISE_FREE,
            vec![
                LAPTOP,
                SMALL_NETS,
                "configs/overlays/task-fast.toml",
                "configs/overlays/noise-free-skills.toml",
            ],
            vec![SKILL_STEPS],
        ),
        (
            "laptop-small-nets-history-min20",
            OLD_LAPTOP_SMALL_NETS_HISTORY_MIN20,
            vec![LAPTOP, SMALL_NETS, "configs/overlays/history-min20.toml"],
            vec![SKILL_STEPS],
        ),
        (
            "laptop-small-nets-spec-warmup",
            OLD_LAPTOP_SMALL_NETS_SPEC_WARMUP,
            vec![LAPTOP, SMALL_NETS, "configs/overlays/spec-warmup.toml"],
            vec![],
        ),
        (
            "dynamics-no-mixup",
            OLD_DYNAMICS_NO_MIXUP,
            vec![NO_MIXUP],
            vec![],
        ),
        (
            "dynamics-no-mixup-nll-priority",
            OLD_DYNAMICS_NO_MIXUP_NLL_PRIORITY,
            vec![NO_MIXUP, "configs/overlays/dynamics-nll-priority.toml"],
            vec![],
        ),
        (
            "dynamics-no-mixup-5x-updates",
            OLD_DYNAMICS_NO_MIXUP_5X_UPDATES,
            vec![NO_MIXUP, "configs/overlays/dynamics-5x-updates.toml"],
            vec![],
        ),
        (
            "bench-service",
            OLD_BENCH_SERVICE,
            vec!["configs/bench-service.toml"],
            vec![],
        ),
    ]
}

#[test]
fn layered_presets_and_overlays_give_the_former_single_files() {
    for (name, old, files, sets) in replacements() {
        let want = SkildConfig::from_toml_str(old, name).unwrap();
        assert_eq!(layered(&files, &sets), want, "configs/{name}.toml");
        // The former file changed something: the comparison is not defaults against defaults.
        assert_ne!(want, SkildConfig::default(), "{name}");
    }
}

#[test]
fn spec_preset_is_the_defaults() {
    assert_eq!(layered(&["configs/spec.toml"], &[]), SkildConfig::default());
    let text = std::fs::read_to_string(repo().join("configs/spec.toml")).unwrap();
    let table: toml::Table = text.parse().unwrap();
    assert!(
        table["train"].as_table().unwrap().len() >= 10,
        "spec.toml writes the schedule out"
    );
}

/// Every file in configs/ carries a header comment and no work history.
#[test]
fn shipped_configs_say_what_they_are_for_without_history() {
    for dir in ["configs", "configs/overlays"] {
        for entry in std::fs::read_dir(repo().join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            assert!(
                text.starts_with("# "),
                "{}: no header comment",
                path.display()
            );
            let lower = text.to_lowercase();
            for word in ["session", "yesterday", "today", "i tried", "we tried"] {
                assert!(!lower.contains(word), "{}: {word:?}", path.display());
            }
        }
    }
}
