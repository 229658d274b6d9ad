//! `skild bench …`: throughput of the parts that set the training speed, each measured in-process
//! on this machine (figures for README's speed table). The measurements are `skild_bench`'s; this
//! module parses the flags and prints the tables.

use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use skild_bench::dynamics::bench_dynamics;
use skild_bench::learner::{bench_learner, BenchPart, LearnerBench};
use skild_bench::transport::{self, BenchConfig};
use skild_bench::weights::{self, WeightsBenchConfig, WeightsBenchRow};
use skild_core::config::{GraphSource, Method, SkildConfig};
use skild_envs::spec_of;
use skild_learner::local_run::{run_local, LocalRunOptions, PhaseSpeed};
use skild_learner::round::RunOptions;
use skild_learner::run_dir::ShutdownSignal;
use skild_learner::schedule::Phase;
use std::process::ExitCode;

use crate::config_args::ConfigArgs;
use crate::train_cmd::{parse_method, GraphsFlag, RunConfigArgs};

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
    Weights(WeightsBenchArgs),
    /// Transitions/s the learner process acknowledges at `--durability process` and `host`
    /// (ingest log, group commit), with 1, 4 and 16 gRPC actors, side by side.
    Durability(DurabilityBenchArgs),
    /// Updates/s of every learner at the configured sizes, matmul FLOPs per env step against
    /// the matmul peak measured in the same run, and `train --local`'s env steps/s per phase.
    Learner(LearnerBenchArgs),
}

/// Flags of `skild bench learner`.
#[derive(Args)]
pub struct LearnerBenchArgs {
    /// Env id (default: the config's).
    #[arg(long)]
    env: Option<String>,
    /// Graph source whose costs count (learned adds the dynamics model and graph inference).
    #[arg(long, value_enum)]
    graphs: Option<GraphsFlag>,
    /// Method whose learner work is timed (sets `train.method`), measured against skild in the
    /// same run. A skill method: env steps/s of the learner's updates of each and their ratio. A
    /// flat method (`ppo`, `elden`, with --task): `train --local` env steps/s of it and of
    /// SkiLD's phases on the same config, as ratios.
    #[arg(long, value_parser = parse_method)]
    method: Option<Method>,
    /// The task of a flat --method.
    #[arg(long)]
    task: Option<String>,
    /// Config files and overrides (sizes, batch sizes, update ratios).
    #[command(flatten)]
    config: ConfigArgs,
    /// Seconds per timed item.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Env steps per phase of the end-to-end `train --local` run (0 skips it).
    #[arg(long, default_value_t = 2000)]
    e2e_steps: u64,
    /// Worker threads of the tensor kernels (see `skild bench dynamics --threads`).
    #[arg(long)]
    threads: Option<usize>,
    /// Time only these items (comma-separated: skills, discriminator, dynamics, paired, inference,
    /// upper, e2e), e.g. one under `perf`. The matmul peak is still measured; the per-env-step
    /// limits need every item and are printed only without it.
    #[arg(long, value_delimiter = ',', value_parser = parse_learner_bench_item)]
    only: Vec<LearnerBenchItem>,
}

/// One item of `skild bench learner --only`: a timed learner, or the end-to-end run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LearnerBenchItem {
    Part(BenchPart),
    EndToEnd,
}

/// Parse an `--only` item by its name.
fn parse_learner_bench_item(name: &str) -> Result<LearnerBenchItem, String> {
    if name == "e2e" {
        return Ok(LearnerBenchItem::EndToEnd);
    }
    BenchPart::ALL
        .into_iter()
        .find(|p| p.name() == name)
        .map(LearnerBenchItem::Part)
        .ok_or_else(|| {
            let names: Vec<&str> = BenchPart::ALL.iter().map(|p| p.name()).collect();
            format!("possible items: {}, e2e", names.join(", "))
        })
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

/// Flags of `skild bench transport`.
#[derive(Args)]
pub struct TransportBenchArgs {
    /// Target batch sizes in KiB, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "16,64,256,1024")]
    batch_kib: Vec<usize>,
    /// MiB shipped per case. Short runs mostly measure start-up and the first touch of fresh
    /// shared-memory and heap pages.
    #[arg(long, default_value_t = 1024)]
    total_mib: usize,
    /// Sender window (unacknowledged batches).
    #[arg(long, default_value_t = 8)]
    window: usize,
}

/// Flags of `skild bench durability`.
#[derive(Args)]
pub struct DurabilityBenchArgs {
    /// Actor counts, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,4,16")]
    actors: Vec<usize>,
    /// Measured seconds per case.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Transitions per batch (envs per actor).
    #[arg(long, default_value_t = 20)]
    batch_len: usize,
    /// Folder for the ingest logs: on the device a run directory would use (not a tmpfs, where
    /// fsync costs nothing). Default: the system temp folder.
    #[arg(long)]
    dir: Option<std::path::PathBuf>,
}

/// Flags of `skild bench weights`.
#[derive(Args)]
pub struct WeightsBenchArgs {
    /// Payload sizes in MB (10^6 bytes), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "4,26")]
    sizes_mb: Vec<f64>,
    /// Subscriber counts, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,4,16")]
    subscribers: Vec<usize>,
    /// Timed publications per case.
    #[arg(long, default_value_t = 10)]
    publications: usize,
    /// One JSON object per case instead of a table.
    #[arg(long)]
    json: bool,
}

/// Run one `skild bench` subcommand.
pub fn run(cmd: BenchCmd) -> Result<ExitCode> {
    match cmd {
        BenchCmd::Dynamics(args) => dynamics(args),
        BenchCmd::Transport(args) => transport(args),
        BenchCmd::Weights(args) => weights(args),
        BenchCmd::Durability(args) => durability(args),
        BenchCmd::Learner(args) => learner(args),
    }
}

fn learner(args: LearnerBenchArgs) -> Result<ExitCode> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("--seconds {}: must be a positive number", args.seconds);
    }
    crate::kernel_threads::set(args.threads)?;
    if args.method.is_some_and(Method::is_flat) {
        return flat_method_speed(&args);
    }
    let cfg = RunConfigArgs {
        env: args.env,
        method: args.method,
        task: args.task,
        steps: None,
        seed: None,
        graphs: args.graphs,
        durability: None,
        config: args.config,
    }
    .resolve(&SkildConfig::default())?;
    let learned = cfg.train.graphs == GraphSource::Learned;
    let everything = args.only.is_empty();
    let parts: Vec<BenchPart> = args
        .only
        .iter()
        .filter_map(|item| match item {
            LearnerBenchItem::Part(p) => Some(*p),
            LearnerBenchItem::EndToEnd => None,
        })
        .collect();
    if parts.contains(&BenchPart::Paired) && !(learned && cfg.train.parallel_updates) {
        bail!(
            "--only paired: the paired step runs only with learned graphs (--graphs learned) and \
             train.parallel_updates = true"
        );
    }
    // A method other than skild is timed against skild in the same run (skild, method,
    // skild again, so a drift of the machine shows as a spread of the two skild figures).
    let against_skild = cfg.train.method != Method::Skild && everything;
    let mut skild_cfg = cfg.clone();
    skild_cfg.train.method = Method::Skild;
    let skild_before = if against_skild {
        Some(bench_learner(&skild_cfg, args.seconds, None)?)
    } else {
        None
    };
    let b = bench_learner(&cfg, args.seconds, (!everything).then_some(&parts[..]))?;
    println!(
        "skild bench learner: {} ({} graphs), method {}, {} kernel thread(s), {:.1} s per item",
        b.env,
        if learned { "learned" } else { "ground-truth" },
        cfg.train.method,
        b.threads,
        args.seconds
    );
    let rates: Vec<String> = b
        .matmul
        .iter()
        .map(|m| {
            let (n, r, k, c) = m.shape;
            format!("{n}×({r}×{k})·({k}×{c}) {:.1} GFLOP/s", m.gflops)
        })
        .collect();
    println!("matmul, this run: {}", rates.join("; "));
    let peak = b.peak_gflops();
    println!(
        "{:<42} {:>6} {:>9} {:>9} {:>10} {:>8} {:>6} {:>10} {:>6} {:>9} {:>7} {:>7}",
        "learner",
        "batch",
        "calls/s",
        "ms/call",
        "GFLOP/call",
        "GFLOP/s",
        "%peak",
        "calls/step",
        "cores",
        "mm alone",
        "%peak",
        "mm/call"
    );
    for i in &b.items {
        let mm = &i.matmuls;
        println!(
            "{:<42} {:>6} {:>9.2} {:>9.2} {:>10.4} {:>8.2} {:>5.0}% {:>10.2e} {:>6.2} {:>6.2} ms {:>6.0}% {:>6.0}%",
            i.name,
            i.batch,
            1.0 / i.seconds_per_call,
            i.seconds_per_call * 1e3,
            i.flops_per_call / 1e9,
            i.gflops(),
            100.0 * i.gflops() / peak,
            i.calls_per_env_step,
            i.cores_busy,
            mm.seconds_alone * 1e3,
            100.0 * mm.gflops_alone() / peak,
            100.0 * mm.seconds_alone / i.seconds_per_call
        );
    }
    println!(
        "mm alone: one call's matmuls, each timed alone at its shape and layout (best of 3); \
         %peak: their GFLOP/s then; mm/call: their share of the call's time. The matmuls of one call:"
    );
    for i in &b.items {
        println!(
            "  {:<40} {:>4} gemm calls of {:>3} shapes, {:.4} GFLOP",
            i.name,
            i.matmuls.gemm_calls,
            i.matmuls.shapes,
            i.matmuls.flops / 1e9
        );
    }
    if let Some(p) = &b.paired {
        let against = p.sequential_seconds.map_or(String::new(), |seq| {
            format!(
                "×{:.2} against the two one after the other ({:.2} ms), ",
                seq / p.seconds_per_call,
                seq * 1e3
            )
        });
        println!(
            "{:<42} {:>6} {:>9.2} {:>9.2}   {against}{:.2} cores busy",
            "dynamics + skill step side by side",
            "",
            1.0 / p.seconds_per_call,
            p.seconds_per_call * 1e3,
            p.cores_busy
        );
    }
    if !everything {
        if args.only.contains(&LearnerBenchItem::EndToEnd) && args.e2e_steps > 0 {
            print_end_to_end(&b, &cfg, args.e2e_steps, false)?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    let skills = Phase::Skills;
    let limit = b.arithmetic_limit(skills);
    let measured = b.measured_limit(skills);
    println!(
        "skills phase, per env step: {:.3} GFLOP → {:.0} env steps/s at the matmul peak; the \
         measured update speeds allow {:.0} env steps/s ({:.0}% of that limit, {:.2} GFLOP/s achieved)",
        b.flops_per_env_step(skills) / 1e9,
        limit,
        measured,
        100.0 * measured / limit,
        b.flops_per_env_step(skills) / b.seconds_per_env_step(skills) / 1e9
    );
    let matmul_limit = b.matmul_limit(skills);
    println!(
        "skills phase, matmuls only, each at its own shape's speed: {:.0} env steps/s ({:.0}% of \
         the arithmetic limit: what these shapes allow, one after the other); the measured \
         update speeds reach {:.0}% of it",
        matmul_limit,
        100.0 * matmul_limit / limit,
        100.0 * measured / matmul_limit
    );
    println!(
        "replay: {} bytes per stored transition (factored discrete values) + {:.1} bytes of priorities per slot",
        b.replay_bytes_per_transition, b.replay_priority_bytes_per_slot
    );
    if let Some(before) = skild_before {
        let after = bench_learner(&skild_cfg, args.seconds, None)?;
        print_against_skild(&b, cfg.train.method, &before, &after);
    }
    if args.e2e_steps > 0 {
        print_end_to_end(&b, &cfg, args.e2e_steps, true)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The learner's env steps/s (the measured limit) of `b` under `method` against skild's,
/// measured before and after it, per phase that trains skills.
fn print_against_skild(
    b: &LearnerBench,
    method: Method,
    before: &LearnerBench,
    after: &LearnerBench,
) {
    println!("learner work per env step, {method} against skild in this run (skild timed before and after):");
    for phase in [Phase::LowerWarmup, Phase::Skills] {
        let m = b.measured_limit(phase);
        let (s0, s1) = (before.measured_limit(phase), after.measured_limit(phase));
        let s = 0.5 * (s0 + s1);
        println!(
            "  {:<14} {method} {:>9.1} env steps/s, skild {:>9.1} ({:.1} / {:.1}): ratio {:.2}",
            phase.name(),
            m,
            s,
            s0,
            s1,
            m / s
        );
    }
}

/// `bench learner --method ppo|elden`: `train --local` env steps/s of the flat method and of
/// SkiLD's phases on the same config (SkiLD with the same graph source, no task), one after
/// the other in this process, and their ratios.
fn flat_method_speed(args: &LearnerBenchArgs) -> Result<ExitCode> {
    if args.e2e_steps == 0 {
        bail!(
            "--method {:?} measures end-to-end runs: --e2e-steps must be at least 1",
            args.method
        );
    }
    let run = RunConfigArgs {
        env: args.env.clone(),
        method: args.method,
        task: args.task.clone(),
        steps: None,
        seed: None,
        graphs: args.graphs,
        durability: None,
        config: args.config.clone(),
    };
    let flat = run.resolve(&SkildConfig::default())?;
    let skild = RunConfigArgs {
        method: Some(Method::Skild),
        task: None,
        ..run
    }
    .resolve(&SkildConfig::default())?;
    let steps = args.e2e_steps;
    let method = flat.train.method.name();
    let flat_speed = end_to_end(&flat, steps)?;
    let skild_speed = end_to_end(&skild, steps)?;
    println!(
        "skild bench learner --method {method}: env {}, task {}, `train --local` with {steps} env \
         steps per phase (tests off), the flat method then SkiLD, in this process",
        flat.env.id, flat.env.task
    );
    let print = |name: &str, s: &PhaseSpeed| {
        println!(
            "  {name:<6} {:<16} {:>9.1} env steps/s; {:.1} gradient steps/s",
            s.phase.name(),
            s.env_steps_per_sec(),
            s.gradient_steps as f64 / s.seconds.max(1e-9)
        )
    };
    for s in &flat_speed {
        print(method, s);
    }
    for s in &skild_speed {
        print("skild", s);
    }
    let Some(f) = flat_speed.last() else {
        bail!("the {method} run measured no phase");
    };
    for s in &skild_speed {
        println!(
            "  ratio {method} / skild {}: {:.2}",
            s.phase.name(),
            f.env_steps_per_sec() / s.env_steps_per_sec().max(1e-9)
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Run [`end_to_end`] and print each phase's env steps/s; with `against_limits`, also as a share
/// of the measured and the arithmetic limit (which need every item of `b`).
fn print_end_to_end(
    b: &LearnerBench,
    cfg: &SkildConfig,
    steps: u64,
    against_limits: bool,
) -> Result<()> {
    let speeds = end_to_end(cfg, steps)?;
    println!(
        "end to end, `train --local` with {steps} env steps per phase (tests off; the run ends at \
         the next episode boundary):"
    );
    for s in speeds {
        let sps = s.env_steps_per_sec();
        let (measured, limit) = (b.measured_limit(s.phase), b.arithmetic_limit(s.phase));
        let vs = if !against_limits {
            String::new()
        } else if measured.is_finite() {
            let matmuls = b.matmul_limit(s.phase);
            format!(
                " = {:.0}% of the measured limit {:.0}, {:.0}% of the matmul-only limit {:.0}, \
                 {:.0}% of the arithmetic limit {:.0}",
                100.0 * sps / measured,
                measured,
                100.0 * sps / matmuls,
                matmuls,
                100.0 * sps / limit,
                limit
            )
        } else {
            " (nothing trains)".to_string()
        };
        println!(
            "  {:<16} {:>9.1} env steps/s{vs}; {:.1} gradient steps/s",
            s.phase.name(),
            sps,
            s.gradient_steps as f64 / s.seconds.max(1e-9)
        );
    }
    Ok(())
}

/// A short `train --local` run of `cfg` with `steps` env steps in each phase, in a scratch run
/// directory that is removed afterwards.
fn end_to_end(cfg: &SkildConfig, steps: u64) -> Result<Vec<PhaseSpeed>> {
    let mut c = cfg.clone();
    c.train.init_random_steps = c.train.init_random_steps.min(steps);
    c.train.dynamics_warmup_steps = steps;
    c.train.lower_warmup_steps = steps;
    c.train.env_steps = 2 * steps;
    c.train.checkpoint_every_env_steps = u64::MAX / 4;
    c.env.test_episodes = 0;
    let dir = std::env::temp_dir().join(format!("skild-bench-learner-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let shutdown = ShutdownSignal::install()?;
    let summary = run_local(
        &c,
        &LocalRunOptions {
            run: RunOptions {
                run_dir: dir.clone(),
                resume: false,
                allow_config_change: false,
                command_line: std::env::args().collect(),
            },
            skills: None,
            progress_bar: Some(false),
            graph_eval: None,
        },
        &shutdown,
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(summary?.phase_speeds)
}

fn dynamics(args: DynamicsBenchArgs) -> Result<ExitCode> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("--seconds {}: must be a positive number", args.seconds);
    }
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    crate::kernel_threads::set(args.threads)?;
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
    let config = BenchConfig {
        batch_bytes: args.batch_kib.iter().map(|k| k << 10).collect(),
        total_bytes: args.total_mib << 20,
        window: args.window,
    };
    let rows = transport::run(&config)?;
    print!("{}", transport::render(&rows));
    Ok(ExitCode::SUCCESS)
}

/// `skild bench durability`: print the table of both settings.
fn durability(args: DurabilityBenchArgs) -> Result<ExitCode> {
    if args.actors.is_empty() || args.actors.contains(&0) || args.batch_len == 0 {
        bail!("--actors and --batch-len must be at least 1");
    }
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("--seconds {}: must be positive", args.seconds);
    }
    let config = skild_bench::durability::DurabilityConfig {
        actors: args.actors,
        seconds: args.seconds,
        batch_len: args.batch_len,
        dir: args.dir.unwrap_or_else(std::env::temp_dir),
    };
    let rows = skild_bench::durability::run(&config)?;
    print!("{}", skild_bench::durability::render(&rows));
    Ok(ExitCode::SUCCESS)
}

/// `skild bench weights`: print the broadcast latency table (or JSON lines).
fn weights(args: WeightsBenchArgs) -> Result<ExitCode> {
    if let Some(bad) = args
        .sizes_mb
        .iter()
        .find(|mb| !(mb.is_finite() && **mb > 0.0))
    {
        bail!("--sizes-mb {bad}: sizes must be positive");
    }
    if args.subscribers.contains(&0) || args.publications == 0 {
        bail!("--subscribers and --publications must be at least 1");
    }
    let config = WeightsBenchConfig {
        sizes: args.sizes_mb.iter().map(|mb| (mb * 1e6) as usize).collect(),
        subscribers: args.subscribers.clone(),
        publications: args.publications,
    };
    let rows = weights::run(&config)?;
    if args.json {
        for r in &rows {
            println!("{}", weights_json(r));
        }
    } else {
        println!(
            "weight broadcast over loopback, PublishWeights → subscriber holds the checked version"
        );
        println!(
            "     MB  subscribers  publications  median each (ms)  median all (ms)  max all (ms)"
        );
        for r in &rows {
            println!(
                "{:>7.1}  {:>11}  {:>12}  {:>16.1}  {:>15.1}  {:>12.1}",
                r.bytes as f64 / 1e6,
                r.subscribers,
                r.publications,
                r.median_each_s * 1e3,
                r.median_all_s * 1e3,
                r.max_all_s * 1e3
            );
        }
        println!("(each: one subscriber's receipt; all: until the last subscriber has it)");
    }
    Ok(ExitCode::SUCCESS)
}

fn weights_json(r: &WeightsBenchRow) -> serde_json::Value {
    serde_json::json!({
        "bytes": r.bytes,
        "subscribers": r.subscribers,
        "publications": r.publications,
        "median_each_ms": r.median_each_s * 1e3,
        "median_all_ms": r.median_all_s * 1e3,
        "max_all_ms": r.max_all_s * 1e3,
    })
}
