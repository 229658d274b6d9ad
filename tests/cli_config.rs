//! `skild config show` through the real binary: layered --config files and --set overrides,
//! each value printed with its doc line, and errors that name the bad key.

mod common;

use common::{run_ok, skild, skild_cmd, text};

const REPO: &str = env!("CARGO_MANIFEST_DIR");

#[test]
fn config_show_layers_files_and_sets_and_prints_each_value_with_its_doc() {
    let out = run_ok(skild_cmd().current_dir(REPO).args([
        "config",
        "show",
        "--config",
        "configs/laptop.toml",
        "--config",
        "configs/overlays/small-nets.toml",
        "--set",
        "train.seed=7",
    ]));
    // Each section holds its own keys: split the output at the headers.
    let section = |name: &str| -> &str {
        let start = out
            .find(&format!("[{name}]\n"))
            .unwrap_or_else(|| panic!("no [{name}]:\n{out}"));
        let rest = &out[start..];
        &rest[..rest[1..].find("\n[").map_or(rest.len(), |i| i + 1)]
    };
    let train = section("train");
    assert!(train.contains("\nseed = 7\n"), "--set: {train}");
    assert!(
        train.contains("\nenv_steps = 100000\n"),
        "laptop.toml: {train}"
    );
    assert!(
        train.contains("# Seed of every RNG stream of the run.\nseed = 7\n"),
        "doc above the value: {train}"
    );
    assert!(
        section("lower").contains("\nhidden = [128, 128]\n"),
        "small-nets.toml: {out}"
    );
    assert!(
        section("upper").contains("\nhidden = [128, 128]\n"),
        "small-nets.toml: {out}"
    );
    // A key no layer names keeps its default.
    assert!(section("lower").contains("\ngamma = 0.9\n"), "{out}");
    // Every value line has a doc line above it.
    let lines: Vec<&str> = out.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        if line.contains(" = ") && !line.starts_with('#') {
            assert!(
                i > 0 && lines[i - 1].starts_with("# "),
                "no doc above {line:?}"
            );
        }
    }
}

#[test]
fn config_show_errors_name_the_bad_key_or_file() {
    let out = skild(&["config", "show", "--set", "train.sed=7"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("train.sed"), "{}", text(&out));

    let out = skild(&["config", "show", "--set", "lower.hidden=wide"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("lower.hidden"), "{}", text(&out));

    let out = skild(&["config", "show", "--set", "train.seed"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("KEY=VALUE"), "{}", text(&out));

    let bad = std::env::temp_dir().join(format!("skild-bad-config-{}.toml", std::process::id()));
    std::fs::write(&bad, "[upper]\nhiden = [64]\n").unwrap();
    let out = skild_cmd()
        .args([
            "config",
            "show",
            "--config",
            "configs/laptop.toml",
            "--config",
        ])
        .arg(&bad)
        .current_dir(REPO)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&bad);
    assert!(!out.status.success());
    let msg = text(&out);
    assert!(
        msg.contains(&bad.display().to_string()) && msg.contains("hiden"),
        "{msg}"
    );
}

#[test]
fn a_method_section_given_to_another_method_is_refused_naming_both() {
    let out = skild(&[
        "config",
        "show",
        "--set",
        "train.method=diayn",
        "--set",
        "csd.hidden=64",
    ]);
    assert!(!out.status.success());
    let msg = text(&out);
    for word in ["--set csd.hidden=64", "method csd", "train.method is diayn"] {
        assert!(msg.contains(word), "{word}: {msg}");
    }
    // The method from `train --method`, refused before a run directory is made.
    let run_dir = std::env::temp_dir().join(format!("skild-foreign-{}", std::process::id()));
    let out = skild_cmd()
        .args([
            "train",
            "--local",
            "--method",
            "coins",
            "--set",
            "dusdi.penalty_scale=2.0",
        ])
        .arg("--run-dir")
        .arg(&run_dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let msg = text(&out);
    for word in [
        "dusdi.penalty_scale",
        "method dusdi",
        "train.method is coins",
    ] {
        assert!(msg.contains(word), "{word}: {msg}");
    }
    assert!(!run_dir.exists());
    // A shared overlay that names no method sizes every method.
    run_ok(skild_cmd().args([
        "config",
        "show",
        "--config",
        &format!("{REPO}/tests/configs/tiny.toml"),
        "--set",
        "train.method=diayn",
    ]));
}
