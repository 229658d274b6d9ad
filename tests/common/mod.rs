//! Helpers shared by the end-to-end tests: running the `skild` binary, scratch folders, and
//! child processes that end with the test.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Output};

/// The `skild` binary of this build, to add arguments to.
pub fn skild_cmd() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skild"))
}

/// The tiny SkiLD config of the end-to-end tests (small nets, short phases).
pub fn tiny_config() -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/configs/tiny.toml")
}

/// `skild train --local` on Installing a Printer with seed 3 and no progress bar, for `steps`
/// env steps on `graphs` with `config`, into `run_dir`, plus `extra` flags.
pub fn train_local_cmd(
    config: &std::path::Path,
    run_dir: &std::path::Path,
    graphs: &str,
    steps: u64,
    extra: &[&str],
) -> Command {
    let mut cmd = skild_cmd();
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
    .arg(config)
    .arg("--run-dir")
    .arg(run_dir)
    .args(extra);
    cmd
}

/// Run `skild <args>` to completion.
pub fn skild(args: &[&str]) -> Output {
    skild_cmd().args(args).output().expect("run skild")
}

/// stdout then stderr of a finished command.
pub fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Run `cmd`, assert it succeeded (printing both streams if not), return its stdout.
pub fn run_ok(cmd: &mut Command) -> String {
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

/// A path of its own for this test process under the temp dir, removed if it exists.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("skild-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A loopback address that was free a moment ago.
pub fn free_port() -> String {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .to_string()
}

/// Log text without the ANSI colour codes tracing writes.
pub fn without_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// A child process killed when the test ends, however it ends.
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
