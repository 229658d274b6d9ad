//! `cargo run --release -p skild-transport --example bench_transport [total MiB]`: the same
//! measurement `skild bench transport` prints (one sender → one receiver per transport, next to
//! a memcpy of the same bytes).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut config = skild_transport::bench::BenchConfig::default();
    if let Some(mib) = std::env::args().nth(1) {
        config.total_bytes = mib
            .parse::<usize>()
            .map_err(|e| format!("total MiB {mib:?}: {e}"))?
            << 20;
    }
    let rows = skild_transport::bench::run(&config)?;
    print!("{}", skild_transport::bench::render(&rows));
    Ok(())
}
