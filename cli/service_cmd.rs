//! Service commands: `skild model-server` (the weights broadcast role) and `skild stats` (the
//! client users query any role's Stats service with).

use crate::tls_args::TlsArgs;
use anyhow::Context as _;
use clap::Args;
use skild_model_server::{ModelServerConfig, RunningModelServer};
use skild_proto::v1::StatsSnapshot;
use skild_transport::grpc::serve::shutdown_signal;
use skild_transport::grpc::{Shutdown, StatsClient};
use std::collections::BTreeMap;
use std::io::Write as _;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

/// `skild model-server`.
#[derive(Args, Debug)]
pub struct ModelServerArgs {
    /// gRPC address to serve ModelServer, Stats, health and reflection on (port 0 = any free port).
    #[arg(long, default_value = "127.0.0.1:50052")]
    addr: SocketAddr,
    /// Address of the Prometheus `/metrics` endpoint (none when absent).
    #[arg(long)]
    metrics_addr: Option<SocketAddr>,
    /// Weight versions kept for GetWeights (older ones answer NOT_FOUND).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(1..))]
    keep: u64,
    /// Largest weights payload accepted, in MiB.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u64).range(1..=1024))]
    max_weights_mib: u64,
    #[command(flatten)]
    tls: TlsArgs,
}

/// `skild stats`.
#[derive(Args, Debug)]
pub struct StatsArgs {
    /// Stats address of a learner or model server (`HOST:PORT`).
    #[arg(long)]
    addr: String,
    /// One JSON object per snapshot instead of a table.
    #[arg(long)]
    json: bool,
    /// Keep printing a snapshot every `--interval-ms` until Ctrl-C.
    #[arg(long)]
    watch: bool,
    /// Interval of `--watch` in milliseconds (the server clamps it to 50..=60000).
    #[arg(long, default_value_t = 1000)]
    interval_ms: u32,
    /// How long to try to reach the server, in milliseconds.
    #[arg(long, default_value_t = 5000)]
    timeout_ms: u64,
    #[command(flatten)]
    tls: TlsArgs,
}

/// `skild health`.
#[derive(Args, Debug)]
pub struct HealthArgs {
    /// gRPC address of a learner (its stats address), model server or actor (`HOST:PORT`).
    #[arg(long)]
    addr: String,
    /// Service to ask about (`""` = the whole server).
    #[arg(long, default_value = "")]
    service: String,
    /// How long to try to reach the server, in milliseconds.
    #[arg(long, default_value_t = 3000)]
    timeout_ms: u64,
    #[command(flatten)]
    tls: TlsArgs,
}

/// Ask a role's gRPC health service: exit 0 when it is SERVING, 1 otherwise (a container
/// health check; the image has no shell or curl).
pub fn health(args: HealthArgs) -> anyhow::Result<ExitCode> {
    let timeout = Duration::from_millis(args.timeout_ms);
    let tls = args.tls.load()?;
    let reply = runtime()?.block_on(async {
        tokio::time::timeout(
            timeout,
            skild_transport::grpc::probe::health(&args.addr, &args.service, timeout, tls.as_ref()),
        )
        .await
    });
    Ok(match reply {
        Ok(Ok(skild_transport::grpc::probe::ServingStatus::Serving)) => {
            println!("{} SERVING", args.addr);
            ExitCode::SUCCESS
        }
        Ok(Ok(status)) => {
            println!("{} {}", args.addr, status.as_str_name());
            ExitCode::from(1)
        }
        Ok(Err(e)) => {
            eprintln!("error: health of {}: {e}", args.addr);
            ExitCode::from(1)
        }
        Err(_) => {
            eprintln!("error: health of {}: no answer in {timeout:?}", args.addr);
            ExitCode::from(1)
        }
    })
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")
}

/// Serve until Ctrl-C or SIGTERM.
pub fn model_server(args: ModelServerArgs) -> anyhow::Result<ExitCode> {
    let config = ModelServerConfig {
        grpc_addr: args.addr,
        metrics_addr: args.metrics_addr,
        keep: args.keep as usize,
        max_weights_bytes: (args.max_weights_mib as usize) << 20,
        tls: args.tls.load()?,
    };
    runtime()?.block_on(async {
        let shutdown = Shutdown::new();
        let server = RunningModelServer::start(&config, shutdown.clone()).await?;
        // Printed on stdout so scripts (and `skild launch`) can read the bound ports.
        println!("model-server grpc {}", server.grpc_addr());
        if let Some(m) = server.metrics_addr() {
            println!("model-server metrics http://{m}/metrics");
        }
        std::io::stdout().flush().ok();
        tokio::spawn(async move {
            shutdown_signal().await;
            tracing::info!("stop signal received; shutting down");
            shutdown.trigger();
        });
        server.stopped().await?;
        eprintln!("model-server stopped");
        Ok(ExitCode::SUCCESS)
    })
}

/// Query a Stats service; exit 1 when it cannot be reached or fails.
pub fn stats(args: StatsArgs) -> anyhow::Result<ExitCode> {
    let tls = args.tls.load()?;
    runtime()?.block_on(async {
        let timeout = Duration::from_millis(args.timeout_ms);
        let mut client = match StatsClient::connect_tls(&args.addr, timeout, tls.as_ref()).await {
            Ok(c) => c,
            Err(e) => {
                eprintln!("error: no stats from {}: {e}", args.addr);
                return Ok(ExitCode::from(1));
            }
        };
        if !args.watch {
            return Ok(match client.get().await {
                Ok(s) => {
                    print_snapshot(&args, &s);
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::from(1)
                }
            });
        }
        let mut stream = match client.watch(args.interval_ms).await {
            Ok(s) => s,
            Err(e) => {
                eprintln!("error: {e}");
                return Ok(ExitCode::from(1));
            }
        };
        loop {
            let next = tokio::select! {
                next = stream.message() => next,
                _ = shutdown_signal() => return Ok(ExitCode::SUCCESS),
            };
            match next {
                Ok(Some(s)) => print_snapshot(&args, &s),
                Ok(None) => {
                    eprintln!("{} ended the stats stream", args.addr);
                    return Ok(ExitCode::SUCCESS);
                }
                Err(status) => {
                    eprintln!("error: {}", client.status(status));
                    return Ok(ExitCode::from(1));
                }
            }
        }
    })
}

fn print_snapshot(args: &StatsArgs, s: &StatsSnapshot) {
    if args.json {
        println!("{}", snapshot_json(s));
    } else {
        print!("{}", snapshot_table(&args.addr, s));
    }
    std::io::stdout().flush().ok();
}

/// The snapshot as one JSON object (maps with sorted keys, actors by id).
pub fn snapshot_json(s: &StatsSnapshot) -> serde_json::Value {
    let mut actors: Vec<_> = s.actors.iter().collect();
    actors.sort_by_key(|a| a.actor_id);
    let actors: Vec<_> = actors
        .iter()
        .map(|a| {
            serde_json::json!({
                "actor_id": a.actor_id,
                "transitions_received": a.transitions_received,
                "batches_received": a.batches_received,
                "duplicates_dropped": a.duplicates_dropped,
                "gaps_dropped": a.gaps_dropped,
                "batches_refused": a.batches_refused,
                "connected": a.connected,
            })
        })
        .collect();
    let updates: BTreeMap<_, _> = s.updates.iter().collect();
    // JSON has no NaN/Inf: such losses become null.
    let losses: BTreeMap<_, _> = s
        .losses
        .iter()
        .map(|(k, v)| (k, serde_json::Number::from_f64(*v)))
        .collect();
    serde_json::json!({
        "protocol_version": s.protocol_version,
        "env_steps": s.env_steps,
        "actors": actors,
        "updates": updates,
        "replay_size": s.replay_size,
        "graph_coverage": s.graph_coverage,
        "losses": losses,
        "weight_version": s.weight_version,
        "actors_connected": s.actors_connected,
        "uptime_s": s.uptime_s,
        "malformed_samples_refused": s.malformed_samples_refused,
    })
}

/// The snapshot as a human-readable table.
pub fn snapshot_table(addr: &str, s: &StatsSnapshot) -> String {
    let mut out = format!("stats of {addr} (up {:.1} s)\n", s.uptime_s);
    for (name, value) in [
        ("env steps", s.env_steps.to_string()),
        ("replay size", s.replay_size.to_string()),
        ("graph coverage", s.graph_coverage.to_string()),
        ("weight version", s.weight_version.to_string()),
        ("actors connected", s.actors_connected.to_string()),
        ("malformed refused", s.malformed_samples_refused.to_string()),
    ] {
        out.push_str(&format!("  {name:<18}{value}\n"));
    }
    if !s.actors.is_empty() {
        out.push_str("  actor   transitions    batches  duplicates   gaps  refused  connected\n");
        let mut actors: Vec<_> = s.actors.iter().collect();
        actors.sort_by_key(|a| a.actor_id);
        for a in actors {
            out.push_str(&format!(
                "  {:<6}{:>13}{:>11}{:>12}{:>7}{:>9}  {}\n",
                a.actor_id,
                a.transitions_received,
                a.batches_received,
                a.duplicates_dropped,
                a.gaps_dropped,
                a.batches_refused,
                if a.connected { "yes" } else { "no" }
            ));
        }
    }
    let updates: BTreeMap<_, _> = s.updates.iter().collect();
    for (learner, n) in updates {
        out.push_str(&format!("  updates {learner:<10}{n}\n"));
    }
    let losses: BTreeMap<_, _> = s.losses.iter().collect();
    for (loss, v) in losses {
        out.push_str(&format!("  {loss:<18}{v:.6}\n"));
    }
    out
}
