//! What the `skild` binary prints about itself: its version with the commit it was built from,
//! and logs without terminal colour codes when they go to a pipe or a file.

mod common;

#[test]
fn version_names_the_package_version_and_a_commit() {
    let out = common::skild(&["--version"]);
    assert!(out.status.success(), "{}", common::text(&out));
    let line = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    let expected_start = format!("skild {} (commit ", env!("CARGO_PKG_VERSION"));
    let commit = line
        .strip_prefix(&expected_start)
        .and_then(|rest| rest.strip_suffix(')'))
        .unwrap_or_else(|| {
            panic!("`skild --version` printed {line:?}, want {expected_start}<commit>)")
        });
    // A short git hash, or "unknown" where the build had no git checkout.
    let is_hash = (4..=40).contains(&commit.len()) && commit.chars().all(|c| c.is_ascii_hexdigit());
    assert!(
        is_hash || commit == "unknown",
        "commit {commit:?} in {line:?}"
    );
}

#[test]
fn logs_into_a_pipe_carry_no_colour_codes() {
    let run = common::scratch("plain-logs");
    // A short tiny-config run: its checkpoint and progress lines are `tracing` events on stderr,
    // which `output()` reads through a pipe. NO_COLOR is removed so that the pipe alone decides.
    let mut cmd = common::train_local_cmd(&common::tiny_config(), &run, "ground-truth", 600, &[]);
    let out = cmd.env_remove("NO_COLOR").output().expect("run skild");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}", common::text(&out));
    assert!(
        stderr.contains(" INFO "),
        "no log line on stderr:\n{stderr}"
    );
    assert!(
        !stderr.contains("\x1b["),
        "ANSI escape in piped logs:\n{stderr}"
    );
    let _ = std::fs::remove_dir_all(&run);
}
