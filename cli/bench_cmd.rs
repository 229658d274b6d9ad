//! `skild bench …`: throughput of the parts that set the training speed, each measured in-process
//! on this machine (figures for README's speed table).

use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use skild_core::dynamics::bench::bench_dynamics;
use skild_envs::spec_of;
use std::process::ExitCode;

use crate::service_cmd;

/// The four envs of the spec, in README order.
const ENVS: [&str; 4] = [
    "installing_printer",
    "thawing",
    "cleaning_car",
    "minecraft2d",
];

/// Subcommands of `skild bench`.
#[derive(Subcommand)]
pub enum BenchCmd {
    /// Dynamics updates/s and inferred graphs/s (full masked N+2-pass pCMI) per env.
    Dynamics(DynamicsBenchArgs),
    /// Transitions/s and MB/s from one sender to one receiver over every transport, next to memcpy.
    Transport(TransportBenchArgs),
    /// Weight-broadcast latency from PublishWeights to receipt by N subscribers over loopback.
    Weights(service_cmd::BenchWeightsArgs),
}

/// Flags of `skild bench dynamics`.
#[derive(Args)]
pub struct DynamicsBenchArgs {
    /// Env id, or `all` for the four envs.
    #[arg(long, default_value = "all")]
    env: String,
    /// Seconds per env (half updates, half inference).
    #[arg(long, default_value_t = 6.0)]
    seconds: f64,
    /// Transitions per update / inference batch (the spec's dynamics batch is 128).
    #[arg(long, default_value_t = 128)]
    batch: usize,
    /// Worker threads of the tensor kernels (default: RAYON_NUM_THREADS / CANDLE_NUM_THREADS, else
    /// the physical cores). On a loaded machine 1 is often fastest: the kernels' barrier spins.
    #[arg(long)]
    threads: Option<usize>,
}

/// Set the tensor kernels' thread count; must run before the first tensor op (candle reads the
/// variables once, when its pools start).
pub fn set_kernel_threads(threads: Option<usize>) -> Result<()> {
    if let Some(n) = threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
        std::env::set_var("CANDLE_NUM_THREADS", n.to_string());
    }
    Ok(())
}

/// Flags of `skild bench transport`.
#[derive(Args)]
pub struct TransportBenchArgs {
    /// Target batch sizes in KiB, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "16,64,256,1024")]
    batch_kib: Vec<usize>,
    /// MiB shipped per case.
    #[arg(long, default_value_t = 64)]
    total_mib: usize,
    /// Sender window (unacknowledged batches).
    #[arg(long, default_value_t = 8)]
    window: usize,
}

/// Run one `skild bench` subcommand.
pub fn run(cmd: BenchCmd) -> Result<ExitCode> {
    match cmd {
        BenchCmd::Dynamics(args) => dynamics(args),
        BenchCmd::Transport(args) => transport(args),
        BenchCmd::Weights(args) => service_cmd::bench(service_cmd::BenchCommand::Weights(args)),
    }
}

fn dynamics(args: DynamicsBenchArgs) -> Result<ExitCode> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("--seconds {}: must be a positive number", args.seconds);
    }
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    set_kernel_threads(args.threads)?;
    let ids: Vec<&str> = if args.env == "all" {
        ENVS.to_vec()
    } else {
        vec![args.env.as_str()]
    };
    println!(
        "{:<20} {:>3} {:>6} {:>8} {:>12} {:>12}",
        "env", "N", "batch", "threads", "updates/s", "graphs/s"
    );
    for id in ids {
        let spec = spec_of(id)?;
        let b = bench_dynamics(spec, args.batch, args.seconds)?;
        println!(
            "{:<20} {:>3} {:>6} {:>8} {:>12.2} {:>12.1}",
            spec.id,
            spec.num_factors(),
            args.batch,
            b.threads,
            b.updates_per_sec,
            b.graphs_per_sec
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn transport(args: TransportBenchArgs) -> Result<ExitCode> {
    if args.batch_kib.is_empty() || args.batch_kib.contains(&0) {
        bail!("--batch-kib: sizes must be at least 1 KiB");
    }
    if args.total_mib == 0 || args.window == 0 {
        bail!("--total-mib and --window must be at least 1");
    }
    let config = skild_transport::bench::BenchConfig {
        batch_bytes: args.batch_kib.iter().map(|k| k << 10).collect(),
        total_bytes: args.total_mib << 20,
        window: args.window,
    };
    let rows = skild_transport::bench::run(&config)?;
    print!("{}", skild_transport::bench::render(&rows));
    Ok(ExitCode::SUCCESS)
}
