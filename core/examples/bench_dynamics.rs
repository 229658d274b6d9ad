//! Dynamics throughput at the paper envs' dimensions (the CLI form is `skild bench dynamics`):
//! `cargo run --release -p skild-core --example bench_dynamics [seconds] [batch] [env]`.

use skild_core::dynamics::bench::bench_dynamics;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let batch: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(128);
    let ids: Vec<String> = match args.get(3) {
        Some(id) => vec![id.clone()],
        None => [
            "installing_printer",
            "thawing",
            "cleaning_car",
            "minecraft2d",
        ]
        .map(String::from)
        .to_vec(),
    };
    for id in &ids {
        let spec = skild_envs::spec_of(id).expect("known env");
        match bench_dynamics(spec, batch, seconds) {
            Ok(b) => println!(
                "{:<18} N={:<2} batch={batch} threads={}: {:8.2} updates/s  {:9.1} graphs/s",
                spec.id,
                spec.num_factors(),
                b.threads,
                b.updates_per_sec,
                b.graphs_per_sec
            ),
            Err(e) => eprintln!("{}: {e}", spec.id),
        }
    }
}
