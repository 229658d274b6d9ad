//! Steps per second of the mini-behavior envs: one thread, uniformly random actions, `reset` at
//! truncation, ground-truth graph every step, observation written every step.
//!
//! `cargo run --release -p skild-envs --example mini_behavior_speed`

use skild_envs::mini_behavior::{CleaningCar, InstallingPrinter, Thawing};
use skild_envs::FactoredEnv;
use std::hint::black_box;
use std::time::Instant;

fn run<E: FactoredEnv>(name: &str, mut env: E, steps: u64) {
    let n = env.spec().num_actions() as u64;
    let mut obs = vec![0u8; env.spec().num_vars()];
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut acc = 0u64;
    let start = Instant::now();
    for i in 0..steps {
        // xorshift: the action source must cost far less than a step
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let info = env.step((x % n) as usize).expect("valid action");
        env.observe(&mut obs);
        acc = acc.wrapping_add(info.graph.row(0) as u64 + obs[0] as u64);
        if info.truncated {
            env.reset(i);
        }
    }
    let secs = start.elapsed().as_secs_f64();
    black_box(acc);
    println!(
        "{name:20} {:>6.2} M steps/s ({steps} steps in {secs:.3} s)",
        steps as f64 / secs / 1e6
    );
}

fn main() {
    let steps = 20_000_000;
    run("installing_printer", InstallingPrinter::new(0), steps);
    run("thawing", Thawing::new(0), steps);
    run("cleaning_car", CleaningCar::new(0), steps);
}
