//! `skild bench dynamics` through the real binary: one env, a short budget, positive figures.

use std::process::Command;

#[test]
fn bench_dynamics_prints_positive_update_and_graph_rates() {
    let out = Command::new(env!("CARGO_BIN_EXE_skild"))
        .args([
            "bench",
            "dynamics",
            "--env",
            "installing_printer",
            "--seconds",
            "0.2",
        ])
        .output()
        .expect("run skild");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("updates/s") && stdout.contains("graphs/s"),
        "{stdout}"
    );
    let row = stdout
        .lines()
        .find(|l| l.starts_with("installing_printer"))
        .unwrap_or_else(|| panic!("no printer row: {stdout}"));
    // env, N, batch, threads, updates/s, graphs/s
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cols.len(), 6, "{row}");
    assert_eq!((cols[1], cols[2]), ("3", "128"), "{row}");
    let figures: Vec<f64> = cols[3..].iter().map(|c| c.parse().unwrap()).collect();
    assert!(figures.iter().all(|&x| x > 0.0), "{row}");
}

#[test]
fn bench_dynamics_rejects_an_unknown_env_by_name() {
    let out = Command::new(env!("CARGO_BIN_EXE_skild"))
        .args([
            "bench",
            "dynamics",
            "--env",
            "no_such_env",
            "--seconds",
            "0.1",
        ])
        .output()
        .expect("run skild");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no_such_env"));
}
