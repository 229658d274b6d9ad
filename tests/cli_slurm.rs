//! `skild experiment run --on slurm` against a real one-node Slurm cluster started by the test
//! (tests/slurm_support): a plan runs to completion with its records and a status that matches
//! `sacct`; a cancelled skill job resumes from its checkpoint on the next `experiment run` and
//! gives the bits of an uninterrupted run; a job past its time limit is submitted again and
//! finishes; bad input is refused before anything is submitted. Where the Slurm packages are
//! missing the test prints `SKIPPED: <reason>`.

mod common;
mod slurm_support;

use common::{run_ok, scratch, skild_cmd, text};
use slurm_support::Cluster;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const SKILLS: &str = "installing_printer/skild/s0/skills";
const TASK: &str = "installing_printer/skild/s0/install_printer-spec";
const FLAT: &str = "installing_printer/ppo/s0/install_printer-spec";

/// The tiny plan with one seed and `skill_steps`, as `<dir>/<name>.toml`.
fn write_plan(dir: &Path, name: &str, skill_steps: u64, methods: &str) -> PathBuf {
    let root = env!("CARGO_MANIFEST_DIR");
    let text = std::fs::read_to_string(Path::new(root).join("tests/plans/tiny.toml"))
        .unwrap()
        .replace("seeds = [0, 1]", "seeds = [0]")
        .replace("methods = [\"skild\", \"ppo\"]", methods)
        .replace("skill_steps = 600", &format!("skill_steps = {skill_steps}"))
        .replace(
            "\"../configs/tiny.toml\"",
            &format!("\"{root}/tests/configs/tiny.toml\""),
        );
    std::fs::create_dir_all(dir).unwrap();
    let plan = dir.join(format!("{name}.toml"));
    std::fs::write(&plan, text).unwrap();
    plan
}

/// `skild experiment <what> PLAN --dir D --store S` against the cluster.
fn experiment(cluster: &Cluster, what: &str, plan: &Path, dir: &Path) -> std::process::Command {
    let mut cmd = cluster.command(env!("CARGO_BIN_EXE_skild"));
    cmd.args(["experiment", what])
        .arg(plan)
        .arg("--dir")
        .arg(dir.join("exp"))
        .arg("--store")
        .arg(dir.join("results"));
    if what == "run" {
        cmd.args(["--on", "slurm", "--cpus-per-job", "1"]);
    }
    cmd
}

/// The Slurm ids the runner submitted for `job`, oldest first.
fn slurm_ids(dir: &Path, job: &str) -> Vec<String> {
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("exp/slurm.json")).unwrap())
            .unwrap();
    state["jobs"][job]
        .as_array()
        .map(|subs| {
            subs.iter()
                .map(|s| s["slurm_id"].as_str().unwrap().to_string())
                .collect()
        })
        .unwrap_or_default()
}

fn record(dir: &Path, plan: &str, job: &str) -> PathBuf {
    dir.join("results").join(plan).join(format!("{job}.json"))
}

/// Wait for the first checkpoint of the run at `run_dir`, then stop its `skild train` process
/// (SIGSTOP) so that it cannot finish before the test acts on it.
fn stop_after_first_checkpoint(run_dir: &Path) {
    let start = Instant::now();
    while !run_dir.join("checkpoints/latest").is_file() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint in {run_dir:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let pattern = format!("train --local .*--run-dir {}", run_dir.display());
    let out = std::process::Command::new("pgrep")
        .args(["-f", &pattern])
        .output()
        .unwrap();
    let pids = String::from_utf8_lossy(&out.stdout);
    let pid: i32 = pids
        .lines()
        .next()
        .unwrap_or_else(|| panic!("no train process for {run_dir:?}"))
        .parse()
        .unwrap();
    // SAFETY: kill(2) on the job's own process.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
}

fn checkpoint_files(run_dir: &Path) -> Vec<(String, Vec<u8>)> {
    let latest = std::fs::read_to_string(run_dir.join("checkpoints/latest")).unwrap();
    let dir = run_dir.join("checkpoints").join(latest.trim());
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e == "safetensors" || e == "bin")
        })
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

#[test]
fn plans_run_on_a_real_slurm_cluster() {
    let Some(cluster) = Cluster::start("plans") else {
        return;
    };
    let dir = scratch("slurm");

    // 1. A plan to completion: every job recorded, the status as sacct says, nothing twice.
    let plan = write_plan(
        &dir.join("a"),
        "tiny-slurm",
        600,
        "methods = [\"skild\", \"ppo\"]",
    );
    let a = dir.join("a");
    let out = run_ok(&mut experiment(&cluster, "run", &plan, &a));
    assert!(out.contains("3 submitted"), "{out}");
    assert!(
        out.contains(&format!("submit   {TASK} as slurm job")) && out.contains("(after "),
        "{out}"
    );
    cluster.wait_idle(Duration::from_secs(300));
    for job in [SKILLS, TASK, FLAT] {
        assert!(record(&a, "tiny-slurm", job).is_file(), "{job}: no record");
    }
    let status = run_ok(&mut experiment(&cluster, "status", &plan, &a));
    for job in [SKILLS, TASK, FLAT] {
        let ids = slurm_ids(&a, job);
        assert_eq!(ids.len(), 1, "{job}: {ids:?}");
        assert_eq!(cluster.sacct_state(&ids[0]), "COMPLETED");
        assert!(
            status.contains(&format!(
                "recorded {job} (slurm job {}: done (COMPLETED))",
                ids[0]
            )),
            "{status}"
        );
    }
    let again = run_ok(&mut experiment(&cluster, "run", &plan, &a));
    assert!(again.contains("3 finished, 0 submitted"), "{again}");

    // 2. A cancelled skill job resumes from its checkpoint, to the bits of an uninterrupted run.
    let b = dir.join("b");
    let plan_b = write_plan(&b, "tiny-cancel", 6000, "methods = [\"skild\"]");
    run_ok(&mut experiment(&cluster, "run", &plan_b, &b));
    let skills_run = b.join("exp/runs").join(SKILLS);
    stop_after_first_checkpoint(&skills_run);
    let first = slurm_ids(&b, SKILLS)[0].clone();
    assert!(cluster
        .command("scancel")
        .arg(&first)
        .status()
        .unwrap()
        .success());
    cluster.wait_idle(Duration::from_secs(60));
    assert_eq!(cluster.sacct_state(&first), "CANCELLED");
    let task_first = slurm_ids(&b, TASK)[0].clone();
    assert!(
        cluster.sacct_state(&task_first).starts_with("CANCELLED"),
        "the task job waits on a cancelled skill job: {}",
        cluster.sacct_state(&task_first)
    );
    let status = run_ok(&mut experiment(&cluster, "status", &plan_b, &b));
    assert!(
        status.contains(&format!("started  {SKILLS} (slurm job {first}: cancelled")),
        "{status}"
    );
    let out = run_ok(&mut experiment(&cluster, "run", &plan_b, &b));
    assert!(out.contains("2 submitted"), "{out}");
    cluster.wait_idle(Duration::from_secs(300));
    assert!(record(&b, "tiny-cancel", TASK).is_file());
    let log = std::fs::read_to_string(b.join("exp/logs/installing_printer__skild__s0__skills.log"))
        .unwrap();
    assert!(
        log.contains("--resume"),
        "the cancelled job did not resume:\n{log}"
    );
    // The same plan, uninterrupted, on this machine.
    let whole = dir.join("whole");
    run_ok(
        skild_cmd()
            .args(["experiment", "run"])
            .arg(&plan_b)
            .arg("--dir")
            .arg(whole.join("exp")),
    );
    let (split, straight) = (
        checkpoint_files(&skills_run),
        checkpoint_files(&whole.join("exp/runs").join(SKILLS)),
    );
    assert!(!split.is_empty());
    assert_eq!(
        split.iter().map(|f| &f.0).collect::<Vec<_>>(),
        straight.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in split.iter().zip(&straight) {
        assert!(
            x == y,
            "{name} differs between the resumed and the uninterrupted run"
        );
    }

    // 3. A job past its time limit is submitted again and finishes.
    let c = dir.join("c");
    let plan_c = write_plan(&c, "tiny-timeout", 6000, "methods = [\"skild\"]");
    run_ok(experiment(&cluster, "run", &plan_c, &c).args(["--time-limit", "1"]));
    stop_after_first_checkpoint(&c.join("exp/runs").join(SKILLS));
    cluster.wait_idle(Duration::from_secs(240));
    let timed_out = slurm_ids(&c, SKILLS)[0].clone();
    assert_eq!(cluster.sacct_state(&timed_out), "TIMEOUT");
    let status = run_ok(&mut experiment(&cluster, "status", &plan_c, &c));
    assert!(status.contains("past its time limit (TIMEOUT)"), "{status}");
    run_ok(&mut experiment(&cluster, "run", &plan_c, &c));
    cluster.wait_idle(Duration::from_secs(300));
    assert!(record(&c, "tiny-timeout", SKILLS).is_file());
    assert!(record(&c, "tiny-timeout", TASK).is_file());
    assert_eq!(slurm_ids(&c, SKILLS).len(), 2);

    // 4. Bad input is refused before anything is submitted, and the plan's state is unchanged.
    let before = std::fs::read_to_string(a.join("exp/slurm.json")).unwrap();
    let d = dir.join("d");
    let plan_d = write_plan(&d, "tiny-slurm", 600, "methods = [\"skild\", \"ppo\"]");
    let bad = experiment(&cluster, "run", &plan_d, &d)
        .args(["--partition", "gpu-nowhere"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(
        text(&bad).contains("partition \"gpu-nowhere\" does not exist"),
        "{}",
        text(&bad)
    );
    assert!(!d.join("exp").exists());
    let no_sbatch = experiment(&cluster, "run", &plan_d, &d)
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    assert!(
        text(&no_sbatch).contains("`sbatch` is not on PATH"),
        "{}",
        text(&no_sbatch)
    );
    let ro = cluster
        .command(env!("CARGO_BIN_EXE_skild"))
        .args(["experiment", "run"])
        .arg(&plan_d)
        .args(["--on", "slurm", "--dir", "/proc/skild-exp"])
        .output()
        .unwrap();
    assert!(!ro.status.success());
    assert!(text(&ro).contains("/proc/skild-exp"), "{}", text(&ro));
    assert_eq!(
        std::fs::read_to_string(a.join("exp/slurm.json")).unwrap(),
        before
    );
    assert!(cluster.run("squeue", &["-h"]).trim().is_empty());
    std::fs::remove_dir_all(&dir).ok();
}
