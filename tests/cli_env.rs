//! `skild env …` through the real binary: replay verdicts and exit codes, clear errors on bad
//! input, rendering to files.

mod common;

use common::{skild, text};
use std::path::PathBuf;

fn shared() -> PathBuf {
    skild_envs::find_shared_dir(env!("CARGO_MANIFEST_DIR").as_ref()).expect(
        "shared/ with the reference traces not found beside the checkout (set SKILD_SHARED)",
    )
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("skild-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn replay_of_every_public_trace_reports_all_episodes_matching() {
    let traces: Vec<String> = [
        "installing_printer",
        "thawing",
        "cleaning_car",
        "minecraft2d",
    ]
    .iter()
    .map(|e| {
        shared()
            .join("traces")
            .join(format!("{e}.jsonl"))
            .display()
            .to_string()
    })
    .collect();
    let args: Vec<&str> = std::iter::once("env")
        .chain(std::iter::once("replay"))
        .chain(traces.iter().map(String::as_str))
        .collect();
    let out = skild(&args);
    let s = text(&out);
    assert!(out.status.success(), "{s}");
    assert_eq!(s.matches("20/20 episodes match").count(), 4, "{s}");
}

#[test]
fn replay_of_a_corrupted_trace_names_the_step_and_exits_1() {
    let src = std::fs::read_to_string(shared().join("traces/installing_printer.jsonl")).unwrap();
    let first = src.lines().next().unwrap();
    let mut ep: serde_json::Value = serde_json::from_str(first).unwrap();
    ep["steps"][4]["obs"]["printer"][0] = serde_json::json!(1);
    let path = scratch("corrupt.jsonl");
    std::fs::write(&path, format!("{ep}\n{first}\n")).unwrap();
    let out = skild(&["env", "replay", path.to_str().unwrap()]);
    let s = text(&out);
    assert_eq!(out.status.code(), Some(1), "{s}");
    assert!(s.contains("1/2 episodes match"), "{s}");
    assert!(s.contains("step 4") && s.contains("obs[printer]"), "{s}");
}

#[test]
fn malformed_trace_line_is_an_error_naming_line_and_field() {
    let path = scratch("malformed.jsonl");
    std::fs::write(&path, "\n{\"format_version\": 2, \"env\": [1]}\n").unwrap();
    let out = skild(&["env", "replay", path.to_str().unwrap()]);
    let s = text(&out);
    assert_eq!(out.status.code(), Some(2), "{s}");
    assert!(s.contains(":2: field `env`"), "{s}");
}

#[test]
fn unknown_env_and_bad_flags_are_clear_errors() {
    let out = skild(&["env", "bench", "--env", "pong", "--seconds", "0.1"]);
    let s = text(&out);
    assert!(!out.status.success());
    assert!(
        s.contains("unknown env \"pong\"") && s.contains("cleaning_car"),
        "{s}"
    );
    let out = skild(&["env", "bench", "--env", "thawing", "--batch", "0"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("--batch"), "{}", text(&out));
}

#[test]
fn render_writes_png_and_gif_and_prints_the_grid() {
    let png = scratch("frame.png");
    let gif = scratch("episode.gif");
    let out = skild(&[
        "env",
        "render",
        "--env",
        "cleaning_car",
        "--steps",
        "6",
        "--png",
        png.to_str().unwrap(),
        "--gif",
        gif.to_str().unwrap(),
    ]);
    let s = text(&out);
    assert!(out.status.success(), "{s}");
    assert!(s.contains("7 frames"), "{s}");
    assert!(
        s.lines().filter(|l| l.starts_with('#')).count() >= 2,
        "no grid rows printed: {s}"
    );
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    assert_eq!(&std::fs::read(&gif).unwrap()[..3], b"GIF");
}
