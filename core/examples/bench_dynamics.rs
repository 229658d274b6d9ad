//! Dynamics throughput at the paper envs' dimensions (until `skild bench dynamics` exists):
//! `cargo run --release -p skild-core --example bench_dynamics [seconds] [batch]`.

use skild_core::dynamics::bench::bench_dynamics;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let batch: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(128);
    for id in ["installing_printer", "cleaning_car", "minecraft2d"] {
        let spec = skild_envs::spec_of(id).expect("known env");
        match bench_dynamics(spec, batch, seconds) {
            Ok((updates, graphs)) => println!(
                "{:<18} N={:<2} batch={batch}: {updates:8.2} updates/s  {graphs:9.1} graphs/s",
                spec.id,
                spec.num_factors()
            ),
            Err(e) => eprintln!("{}: {e}", spec.id),
        }
    }
}
