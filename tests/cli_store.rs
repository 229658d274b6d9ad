//! The results store end to end (`skild experiment run --store`, `skild report --store`): records
//! appear as jobs finish, a fresh clone of the store skips every recorded job, a recorded skill
//! job retrains (to the same bits) when its task jobs need its checkpoint, a changed config is
//! refused naming the key, damaged records are named, the report from the store alone equals the
//! one from the experiment directory, and the README check fails on a changed figure.

mod common;

use common::{run_ok, scratch, skild_cmd as skild, text};
use std::path::{Path, PathBuf};

const SKILLS: &str = "installing_printer/skild/s0/skills";
const TASK: &str = "installing_printer/skild/s0/install_printer-spec";
const FLAT: &str = "installing_printer/ppo/s0/install_printer-spec";

/// The tiny plan with one seed, as `<dir>/tiny-store.toml` (its stem names the store folder).
fn write_plan(dir: &Path, extra_config: Option<&Path>) -> PathBuf {
    let root = env!("CARGO_MANIFEST_DIR");
    let mut configs = format!("\"{root}/tests/configs/tiny.toml\"");
    if let Some(extra) = extra_config {
        configs.push_str(&format!(", \"{}\"", extra.display()));
    }
    let text = std::fs::read_to_string(Path::new(root).join("tests/plans/tiny.toml"))
        .unwrap()
        .replace("seeds = [0, 1]", "seeds = [0]")
        .replace("\"../configs/tiny.toml\"", &configs);
    std::fs::create_dir_all(dir).unwrap();
    let plan = dir.join("tiny-store.toml");
    std::fs::write(&plan, text).unwrap();
    plan
}

fn experiment(plan: &Path, exp: &Path, store: &Path) -> std::process::Command {
    let mut cmd = skild();
    cmd.args(["experiment", "run"])
        .arg(plan)
        .arg("--dir")
        .arg(exp)
        .arg("--store")
        .arg(store);
    cmd
}

fn record(store: &Path, job: &str) -> PathBuf {
    store.join("tiny-store").join(format!("{job}.json"))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn a_store_accumulates_and_a_fresh_clone_continues_where_it_stopped() {
    let dir = scratch("store");
    let plan = write_plan(&dir, None);
    let store = dir.join("results");
    let out = run_ok(&mut experiment(&plan, &dir.join("exp"), &store));
    assert!(out.contains("3 jobs, 0 already finished"), "{out}");
    for job in [SKILLS, TASK, FLAT] {
        let r = json(&record(&store, job));
        assert_eq!(r["plan"], "tiny-store");
        assert_eq!(r["job"]["id"], job);
        assert!(r["wall_seconds"].as_f64().unwrap() > 0.0, "{r}");
        assert_eq!(r["attempts"], 1);
        assert!(r["trained_by"].as_str().unwrap().starts_with("0."), "{r}");
        let size = std::fs::metadata(record(&store, job)).unwrap().len();
        assert!(size < 20_000, "{job}: record of {size} bytes");
    }
    let task = json(&record(&store, TASK));
    assert_eq!(task["steps"], 600);
    assert_eq!(
        json(&record(&store, FLAT))["steps"],
        1200,
        "flat: K_pt + K_ft"
    );
    assert!(!task["curves"]["test/episode/success"]
        .as_array()
        .unwrap()
        .is_empty());

    // A fresh clone: the store alone, a new experiment directory. Nothing runs.
    let clone = dir.join("clone");
    copy_dir(&store, &clone);
    let again = run_ok(&mut experiment(&plan, &dir.join("exp-fresh"), &clone));
    assert!(again.contains("3 jobs, 3 already finished"), "{again}");
    assert!(!again.contains("start "), "{again}");

    // The report from the store alone equals the one from the experiment directory.
    let from_dir = dir.join("report-dir");
    let from_store = dir.join("report-store");
    run_ok(
        skild()
            .arg("report")
            .arg(dir.join("exp"))
            .arg("--out")
            .arg(&from_dir),
    );
    let out = run_ok(
        skild()
            .args(["report", "--store"])
            .arg(&clone)
            .args(["--plan", "tiny-store", "--out"])
            .arg(&from_store),
    );
    assert!(out.contains("3 of 3 jobs recorded"), "{out}");
    let md = std::fs::read_to_string(from_store.join("report.md")).unwrap();
    assert_eq!(
        std::fs::read_to_string(from_dir.join("report.md")).unwrap(),
        md
    );
    let png = "success-installing_printer-install_printer-spec.png";
    assert!(
        std::fs::read(from_dir.join(png)).unwrap() == std::fs::read(from_store.join(png)).unwrap(),
        "{png} differs"
    );
    assert!(md.contains("(n=1)") && !md.contains("± 0.00 (n=1)"), "{md}");

    // A task record gone, and no checkpoint here: the skill job retrains, to the same bits.
    std::fs::remove_file(record(&clone, TASK)).unwrap();
    let out = run_ok(&mut experiment(&plan, &dir.join("exp-retrain"), &clone));
    assert!(out.contains(&format!("retrain  {SKILLS}")), "{out}");
    assert!(!out.contains("warning"), "{out}");
    let (kept, redone) = (json(&record(&store, TASK)), json(&record(&clone, TASK)));
    assert_eq!(kept["eval"]["success"], redone["eval"]["success"]);
    assert_eq!(kept["curves"], redone["curves"]);
    assert_eq!(kept["config_digest"], redone["config_digest"]);

    // A changed config is refused, naming the key and the record.
    let overlay = dir.join("lr.toml");
    std::fs::write(&overlay, "[upper]\nlr = 0.002\n").unwrap();
    let changed = write_plan(&dir, Some(&overlay));
    let refused = experiment(&changed, &dir.join("exp"), &store)
        .output()
        .unwrap();
    let said = text(&refused);
    assert!(!refused.status.success(), "{said}");
    assert!(said.contains("`upper.lr`"), "{said}");
    assert!(
        said.contains(&record(&store, SKILLS).display().to_string()),
        "{said}"
    );
    let plan = write_plan(&dir, None);

    // A truncated record: the run refuses it by name; the report names it and reads the rest.
    let damaged = record(&clone, FLAT);
    let text_of = std::fs::read_to_string(&damaged).unwrap();
    std::fs::write(&damaged, &text_of[..text_of.len() / 3]).unwrap();
    let refused = experiment(&plan, &dir.join("exp-fresh"), &clone)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        text(&refused).contains(&damaged.display().to_string()),
        "{}",
        text(&refused)
    );
    let report = skild()
        .args(["report", "--store"])
        .arg(&clone)
        .arg("--out")
        .arg(dir.join("report-damaged"))
        .output()
        .unwrap();
    let said = text(&report);
    assert_eq!(report.status.code(), Some(1), "{said}");
    assert!(
        said.contains(&damaged.display().to_string()) && said.contains("damaged"),
        "{said}"
    );
    assert!(said.contains("2 of 3 jobs recorded"), "{said}");

    // A store that cannot be written is named before any job runs.
    let ro = experiment(&plan, &dir.join("exp-ro"), Path::new("/proc/skild-results"))
        .output()
        .unwrap();
    assert!(!ro.status.success());
    assert!(text(&ro).contains("/proc/skild-results"), "{}", text(&ro));
    assert!(!dir.join("exp-ro").join("runs").exists());

    // The README table from the store; the check fails on a changed figure.
    let readme = dir.join("README.md");
    std::fs::write(
        &readme,
        "# x\n<!-- results:begin -->\n<!-- results:end -->\nafter\n",
    )
    .unwrap();
    let readme_cmd = |check: bool| {
        let mut cmd = skild();
        cmd.args(["report", "--store"])
            .arg(&store)
            .arg("--readme")
            .arg(&readme);
        if check {
            cmd.arg("--check");
        }
        cmd.output().unwrap()
    };
    assert!(readme_cmd(false).status.success());
    let written = std::fs::read_to_string(&readme).unwrap();
    let row = written
        .lines()
        .find(|l| l.starts_with("| install_printer | ground-truth | spec |"))
        .unwrap_or_else(|| panic!("no row in\n{written}"));
    assert!(row.contains("(n=1)"), "{row}");
    assert!(written.ends_with("<!-- results:end -->\nafter\n"));
    assert!(readme_cmd(true).status.success());
    let cell = row.split('|').nth(5).unwrap().to_string();
    let edited = row.replacen(&cell, " 9.99 (n=1) ", 1);
    std::fs::write(&readme, written.replace(row, &edited)).unwrap();
    let check = readme_cmd(true);
    assert_eq!(check.status.code(), Some(1));
    assert!(text(&check).contains("9.99"), "{}", text(&check));
    std::fs::remove_dir_all(&dir).ok();
}

/// The README's results table is what the repository's store holds.
#[test]
fn the_readme_results_table_is_generated_from_the_results_store() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = skild()
        .current_dir(root)
        .args([
            "report",
            "--store",
            "results",
            "--readme",
            "README.md",
            "--check",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
}

/// A skill job with `eval_every` records each milestone as it passes it, and the report draws
/// the rows against skill steps from the records as from the run.
#[test]
fn milestones_are_recorded_on_the_way_and_reported() {
    let dir = scratch("store-milestones");
    std::fs::create_dir_all(&dir).unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let plan = dir.join("tiny-milestones.toml");
    std::fs::write(
        &plan,
        format!(
            "configs = [\"{root}/tests/configs/tiny.toml\"]\nmethods = [\"skild\"]\nseeds = [0]\n\
             [[env]]\nid = \"installing_printer\"\ngraphs = \"ground-truth\"\n\
             skill_steps = 1800\neval_every = 600\n[eval]\ngraph_episodes = 4\nseed = 7\n"
        ),
    )
    .unwrap();
    let store = dir.join("results");
    let out = run_ok(&mut experiment(&plan, &dir.join("exp"), &store));
    let folder = store.join("tiny-milestones/installing_printer/skild/s0");
    for (file, steps) in [
        ("skills@600.json", 600),
        ("skills@1200.json", 1200),
        ("skills.json", 1800),
    ] {
        let r = json(&folder.join(file));
        assert_eq!(r["steps"], steps, "{file}");
        assert_eq!(r["eval"]["kind"], "graphs");
        let last = r["curves"]["test/lower/reached_graph"]
            .as_array()
            .and_then(|c| c.last().cloned());
        assert!(
            last.is_none_or(|p| p[0].as_u64().unwrap() <= steps),
            "{file}: a curve past its milestone"
        );
    }
    assert!(out.contains("skills@600.json"), "{out}");
    let (a, b) = (dir.join("report-dir"), dir.join("report-store"));
    run_ok(
        skild()
            .arg("report")
            .arg(dir.join("exp"))
            .arg("--out")
            .arg(&a),
    );
    run_ok(
        skild()
            .args(["report", "--store"])
            .arg(&store)
            .arg("--out")
            .arg(&b),
    );
    let md = std::fs::read_to_string(b.join("report.md")).unwrap();
    assert_eq!(std::fs::read_to_string(a.join("report.md")).unwrap(), md);
    assert!(
        md.contains("### Visitation against skill steps, skild"),
        "{md}"
    );
    assert!(md.contains("| row | 600 | 1200 | 1800 |"), "{md}");
    assert!(b.join("visitation-installing_printer-skild.png").is_file());
    // Each evaluation also reads what π_G chose from off its checkpoint.
    let selection = json(&folder.join("skills@1200.json"))["eval"]["selection"].clone();
    assert!(
        selection.as_array().is_some_and(|s| !s.is_empty()),
        "{selection}"
    );
    assert!(md.contains("### Can π_G choose these rows? skild"), "{md}");

    // A job on its way (its end not recorded yet) still shows its milestones.
    std::fs::remove_file(folder.join("skills.json")).unwrap();
    let c = dir.join("report-on-its-way");
    run_ok(
        skild()
            .args(["report", "--store"])
            .arg(&store)
            .arg("--out")
            .arg(&c),
    );
    let md = std::fs::read_to_string(c.join("report.md")).unwrap();
    assert!(md.contains("0 of 1 jobs finished"), "{md}");
    assert!(md.contains("| row | 600 | 1200 | 1800 |"), "{md}");
    assert!(!md.contains("### Visitation, every induced row"), "{md}");
    std::fs::remove_dir_all(&dir).ok();
}
