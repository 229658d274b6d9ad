//! `skild learner`: the learner as its own process. It ingests from both transports at once
//! (gRPC for any host, iceoryx2 for actors on this host) into the same [`SkillLearner`] that
//! `train --local` uses, runs the owed updates, publishes weights to the model server, serves
//! Stats (+ health, reflection, `/metrics`) and checkpoints. Updates are paid per ingested env
//! step, so when the learner is the bottleneck the transports' windows push back on the actors
//! and the spec's ratios hold.

use crate::run_checkpoint::save_run_checkpoint;
use crate::run_dir::{OpenMode, RunDir, ShutdownSignal};
use crate::skill_learner::SkillLearner;
use anyhow::{Context, Result};
use skild_core::config::SkildConfig;
use skild_core::transition::{BatchView, TransitionBatch};
use skild_core::transport::{BatchId, TransitionReceiver};
use skild_model_server::client::WeightsPublisher;
use skild_model_server::weights::Weights;
use skild_proto::v1::{ActorStats, StatsSnapshot};
use skild_transport::grpc::serve::{serve, ServeConfig, ServiceSet, Shutdown};
use skild_transport::grpc::stats::StatsHub;
use skild_transport::grpc::{GrpcIngest, IngestConfig};
use skild_transport::iceoryx::{ShmConfig, ShmReceiver};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::ingest_log::IngestLog;

/// Where the learner listens and publishes.
#[derive(Debug, Clone)]
pub struct LearnerServiceOptions {
    /// Run directory (checkpoints, metrics).
    pub run_dir: PathBuf,
    /// Continue the run from its latest checkpoint.
    pub resume: bool,
    /// gRPC transition ingest.
    pub ingest_addr: SocketAddr,
    /// Stats + health + reflection.
    pub stats_addr: SocketAddr,
    /// Prometheus `/metrics`.
    pub metrics_addr: Option<SocketAddr>,
    /// iceoryx2 run name for same-host actors (`None` = gRPC only).
    pub shm_run: Option<String>,
    /// Model server address.
    pub model_server: String,
    /// Env streams expected (actors × envs per actor).
    pub max_streams: usize,
    /// Command line for run.json.
    pub command_line: Vec<String>,
}

/// What a finished learner reports (also written to `learner_summary.json`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct LearnerSummary {
    /// Counted env steps.
    pub env_steps: u64,
    /// Transitions received per actor.
    pub transitions_per_actor: BTreeMap<u32, u64>,
    /// Gradient steps.
    pub gradient_steps: u64,
    /// Weight versions published.
    pub weights_version: u64,
    /// Stopped by a signal.
    pub interrupted: bool,
}

/// Run the learner process until `cfg.train.env_steps` env steps are consumed or a stop.
pub fn run_learner_service(
    cfg: &SkildConfig,
    opts: &LearnerServiceOptions,
    stop: &ShutdownSignal,
) -> Result<LearnerSummary> {
    cfg.validate()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("learner-io")
        .enable_all()
        .build()?;
    let run = RunDir::open(
        &opts.run_dir,
        cfg,
        OpenMode {
            resume: opts.resume,
            allow_config_change: false,
        },
        opts.command_line.clone(),
    )?;
    let mut learner = SkillLearner::new(cfg, opts.max_streams)?;
    let store = run.checkpoints();
    if opts.resume {
        if let Some(loaded) = store.load_latest(cfg, false, &candle_core::Device::Cpu)? {
            learner.load(&loaded.folder)?;
            tracing::info!(env_steps = learner.counters().env_steps, "resumed");
        }
    }
    // Batches acknowledged after that checkpoint, before a crash: store them again.
    let (mut ingest_log, logged) = IngestLog::open(run.root(), learner.counters().env_steps)?;
    let mut actors: BTreeMap<u32, ActorIngest> = BTreeMap::new();
    // Newest logged batch of each actor: what the receive ledgers start from (below).
    let mut newest_logged: BTreeMap<u32, BatchId> = BTreeMap::new();
    if !logged.is_empty() {
        let transitions: usize = logged.iter().map(TransitionBatch::len).sum();
        for b in &logged {
            learner.ingest(b)?;
            let actor = actors.entry(b.header().actor_id).or_default();
            actor.stored(b.len() as u64);
            newest_logged.insert(b.header().actor_id, BatchId::of(b.header()));
        }
        tracing::info!(
            batches = logged.len(),
            transitions,
            env_steps = learner.counters().env_steps,
            "stored again the batches acknowledged after the checkpoint"
        );
    }
    let mut grpc = GrpcIngest::bind(opts.ingest_addr, IngestConfig::default())?;
    let mut shm = match &opts.shm_run {
        Some(name) => Some(ShmReceiver::bind(&ShmConfig::new(name))?),
        None => None,
    };
    // What the log holds counts as delivered: resends of it are dropped as duplicates, and a
    // reconnecting actor learns they were acknowledged (exactly once across a restart).
    for &id in newest_logged.values() {
        grpc.restore_delivered(id);
        if let Some(rx) = shm.as_mut() {
            rx.restore_delivered(id);
        }
    }
    let hub = StatsHub::new();
    let server_stop = Shutdown::new();
    let server = runtime.block_on(serve(
        &ServeConfig::new(opts.stats_addr, opts.metrics_addr),
        ServiceSet::new(),
        hub.clone(),
        server_stop.clone(),
    ))?;
    println!(
        "learner: ingest {} (gRPC){}, stats {}{}",
        grpc.local_addr(),
        opts.shm_run
            .as_ref()
            .map(|r| format!(", iceoryx2 run `{r}`"))
            .unwrap_or_default(),
        server.grpc_addr(),
        server
            .metrics_addr()
            .map(|a| format!(", metrics http://{a}/metrics"))
            .unwrap_or_default()
    );
    let mut publisher = runtime.block_on(async { WeightsPublisher::new(&opts.model_server) })?;
    let newest = runtime.block_on(newest_served_version(&mut publisher, &opts.model_server))?;
    learner.continue_weight_versions_after(newest);
    let mut publish = |learner: &mut SkillLearner| -> Result<u64> {
        let bundle = learner.publish()?;
        let w = Weights::new(
            bundle.version,
            learner.gradient_steps(),
            bundle.env_steps,
            bundle.to_safetensors()?.into(),
        );
        runtime.block_on(publisher.publish(&w)).with_context(|| {
            format!("publishing weights v{} to {}", w.version, opts.model_server)
        })?;
        Ok(bundle.version)
    };
    publish(&mut learner)?;
    let mut last_publish = learner.counters().env_steps;
    let mut last_mode = learner.phase().collect_mode();
    let mut next_checkpoint = cfg.train.checkpoint_every_env_steps.max(1);
    let started = Instant::now();
    let mut last_stats = Instant::now() - Duration::from_secs(1);
    let mut metrics = run.metrics_writer()?;
    let interrupted = loop {
        if stop.is_requested() {
            break true;
        }
        if learner.counters().env_steps >= cfg.train.env_steps {
            break false;
        }
        // Drain what both transports hold, but only until a few gradient steps are owed: the
        // updates then follow the data closely (short rounds, fresh stats, steady backpressure
        // on the actors) instead of paying a long debt after a burst.
        let mut got = 0usize;
        for _ in 0..64 {
            if learner.updates_owed() >= MAX_UPDATES_OWED_PER_ROUND {
                break;
            }
            let mut any = ingest_next(&mut grpc, &mut learner, &mut ingest_log, &mut actors)?;
            if let Some(rx) = shm.as_mut() {
                // Stored straight from the shared-memory sample, then acked.
                any |= ingest_next(rx, &mut learner, &mut ingest_log, &mut actors)?;
            }
            if !any {
                break;
            }
            got += 1;
        }
        let report = learner.train()?;
        let steps = learner.counters().env_steps;
        let mode = learner.phase().collect_mode();
        if report.upper_updated
            || report.history_grew
            || mode != last_mode
            || steps >= last_publish + cfg.train.publish_weights_every_env_steps
        {
            publish(&mut learner)?;
            last_publish = steps;
            last_mode = mode;
        }
        if steps >= next_checkpoint {
            save_run_checkpoint(&run, &learner, &[], cfg)?;
            ingest_log.rotate(steps)?;
            next_checkpoint = (steps / cfg.train.checkpoint_every_env_steps.max(1) + 1)
                * cfg.train.checkpoint_every_env_steps.max(1);
        }
        if last_stats.elapsed() >= Duration::from_millis(500) {
            last_stats = Instant::now();
            hub.publish(snapshot(&learner, &grpc, shm.as_ref(), &actors, started));
            let l = learner.losses();
            let mut scalars: Vec<(&str, f64)> = vec![
                ("charts/graph_coverage", learner.history().len() as f64),
                ("charts/replay_size", learner.replay().len() as f64),
            ];
            for (k, v) in [
                ("losses/dynamics", l.dynamics),
                ("losses/rainbow", l.lower),
                ("losses/diayn", l.discriminator),
                ("losses/ppo_value", l.ppo_value),
            ] {
                if let Some(v) = v {
                    scalars.push((k, v));
                }
            }
            metrics.scalars(steps, &scalars)?;
        }
        if got == 0 && report.gradient_steps == 0 {
            std::thread::sleep(Duration::from_millis(2));
        }
    };
    hub.publish(snapshot(&learner, &grpc, shm.as_ref(), &actors, started));
    save_run_checkpoint(&run, &learner, &[], cfg)?;
    ingest_log.rotate(learner.counters().env_steps)?;
    let summary = LearnerSummary {
        env_steps: learner.counters().env_steps,
        transitions_per_actor: actors.iter().map(|(&id, a)| (id, a.transitions)).collect(),
        gradient_steps: learner.gradient_steps(),
        weights_version: learner.counters().weights_version,
        interrupted,
    };
    std::fs::write(
        run.root().join("learner_summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    server_stop.trigger();
    runtime.block_on(server.stopped()).ok();
    grpc.shutdown();
    Ok(summary)
}

/// Store, log and ack the next batch `rx` holds; `false` when it held none. The batch is read
/// where the transport keeps it ([`TransitionReceiver::try_recv_with`]).
fn ingest_next<R: TransitionReceiver>(
    rx: &mut R,
    learner: &mut SkillLearner,
    log: &mut IngestLog,
    actors: &mut BTreeMap<u32, ActorIngest>,
) -> Result<bool> {
    let Some(ingested) = rx.try_recv_with(|b| ingest(learner, log, b))? else {
        return Ok(false);
    };
    match ingested? {
        Ingested::Stored(stored) => acknowledge(rx, stored, actors)?,
        Ingested::Refused { actor_id } => actors.entry(actor_id).or_default().refused += 1,
    }
    Ok(true)
}

/// What [`acknowledge`] needs of a stored batch.
struct Stored {
    id: BatchId,
    transitions: u64,
}

/// What [`ingest`] did with a batch.
enum Ingested {
    Stored(Stored),
    Refused { actor_id: u32 },
}

/// Store and log `batch`. A batch this learner cannot store (another env's shape, values out of
/// range; the replay then writes nothing) is refused, not fatal: one misconfigured actor must not
/// stop the training of the others. The log names the actor. It is not acked here, but the
/// transport counted it as delivered, so the actor's next ack covers it (acks are cumulative):
/// the batch is dropped rather than resent forever.
fn ingest(
    learner: &mut SkillLearner,
    log: &mut IngestLog,
    batch: BatchView<'_>,
) -> Result<Ingested> {
    let h = batch.header();
    if let Err(e) = learner.ingest(batch) {
        tracing::warn!(actor = h.actor_id, seq = h.seq, error = %e, "refused a batch");
        return Ok(Ingested::Refused {
            actor_id: h.actor_id,
        });
    }
    log.append(batch)?;
    Ok(Ingested::Stored(Stored {
        id: BatchId::of(h),
        transitions: batch.len() as u64,
    }))
}

/// Acknowledged only once stored and logged: a crash of this process loses nothing the actor
/// dropped (the next start stores the log again).
fn acknowledge(
    rx: &mut dyn TransitionReceiver,
    stored: Stored,
    actors: &mut BTreeMap<u32, ActorIngest>,
) -> Result<()> {
    rx.ack(stored.id)?;
    let actor = actors.entry(stored.id.actor_id).or_default();
    actor.stored(stored.transitions);
    actor.last_batch = Some(Instant::now());
    Ok(())
}

/// What the learner has stored from one actor (for stats and the summary).
#[derive(Debug, Default)]
struct ActorIngest {
    transitions: u64,
    /// Batches stored.
    batches: u64,
    /// Batches refused because the replay could not store them.
    refused: u64,
    /// When its newest batch was stored (none yet after a restart that only re-ingested its log).
    last_batch: Option<Instant>,
}

impl ActorIngest {
    /// Count one stored batch of `transitions`.
    fn stored(&mut self, transitions: u64) {
        self.transitions += transitions;
        self.batches += 1;
    }
}

/// The newest weight version the model server holds (0 = none), waiting up to 30 s for it to
/// come up.
async fn newest_served_version(publisher: &mut WeightsPublisher, addr: &str) -> Result<u64> {
    let started = Instant::now();
    loop {
        match publisher.get(0).await {
            Ok(w) => return Ok(w.version),
            Err(e)
                if e.status()
                    .is_some_and(|s| s.code() == tonic::Code::NotFound) =>
            {
                return Ok(0)
            }
            Err(e) if started.elapsed() < Duration::from_secs(30) => {
                tracing::debug!(error = %e, "model server not answering yet");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => {
                return Err(e).with_context(|| format!("asking {addr} for its newest weights"))
            }
        }
    }
}

/// Ingestion pauses for training once this many gradient steps are owed (≈1 s of updates at
/// the spec's network sizes).
const MAX_UPDATES_OWED_PER_ROUND: f64 = 8.0;

/// An actor counts as connected while its last batch is this recent (iceoryx2 has no
/// connection to watch; actors ship a batch every few env steps).
const ACTOR_ACTIVE_WINDOW: Duration = Duration::from_secs(3);

fn snapshot(
    learner: &SkillLearner,
    grpc: &GrpcIngest,
    shm: Option<&ShmReceiver>,
    per_actor: &BTreeMap<u32, ActorIngest>,
    started: Instant,
) -> StatsSnapshot {
    let c = learner.counters();
    let grpc_counters = grpc.counters();
    let actors: Vec<ActorStats> = per_actor
        .iter()
        .map(|(&id, a)| {
            let grpc = grpc_counters.get(&id);
            ActorStats {
                actor_id: id,
                transitions_received: a.transitions,
                connected: a
                    .last_batch
                    .is_some_and(|t| t.elapsed() < ACTOR_ACTIVE_WINDOW),
                batches_received: a.batches + a.refused,
                duplicates_dropped: grpc.map_or(0, |s| s.duplicates),
                gaps_dropped: grpc.map_or(0, |s| s.gaps),
                batches_refused: a.refused,
            }
        })
        .collect();
    let l = learner.losses();
    let losses: std::collections::HashMap<String, f64> = [
        ("dynamics", l.dynamics),
        ("rainbow", l.lower),
        ("diayn", l.discriminator),
        ("ppo_policy", l.ppo_policy),
        ("ppo_value", l.ppo_value),
    ]
    .into_iter()
    .filter_map(|(k, v)| v.map(|v| (k.to_string(), v)))
    .collect();
    StatsSnapshot {
        protocol_version: skild_proto::PROTOCOL_VERSION,
        env_steps: c.env_steps,
        actors_connected: actors.iter().filter(|a| a.connected).count() as u32,
        actors,
        updates: [
            ("dynamics".to_string(), c.dynamics_updates),
            ("lower".to_string(), c.lower_updates),
            ("discriminator".to_string(), c.discriminator_updates),
            ("upper".to_string(), c.upper_updates),
        ]
        .into(),
        replay_size: learner.replay().len() as u64,
        graph_coverage: learner.history().len() as u64,
        losses,
        weight_version: c.weights_version,
        uptime_s: started.elapsed().as_secs_f64(),
        malformed_samples_refused: shm.map_or(0, ShmReceiver::refused),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skild_core::transition::{synthetic_batch, BatchDims};
    use skild_core::transport::{in_process, SenderConfig, TransitionSender};
    use skild_envs::spec_of;

    #[test]
    fn a_batch_the_learner_cannot_store_is_refused_and_not_logged() {
        let cfg = SkildConfig::default();
        let mut learner = SkillLearner::new(&cfg, 64).unwrap();
        let dir = std::env::temp_dir().join(format!("skild-service-refuse-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (mut log, _) = IngestLog::open(&dir, 0).unwrap();
        let dims = BatchDims::of(spec_of(&cfg.env.id).unwrap());
        let other = BatchDims {
            num_factors: dims.num_factors + 1,
            ..dims
        };
        let (connector, mut rx) = in_process(8);
        let mut tx = connector.sender(1, SenderConfig::default());
        tx.send(synthetic_batch(1, other, 5, 1)).unwrap();
        tx.send(synthetic_batch(1, dims, 5, 2)).unwrap();
        let mut actors = BTreeMap::new();
        for _ in 0..2 {
            assert!(ingest_next(&mut rx, &mut learner, &mut log, &mut actors).unwrap());
        }
        assert!(!ingest_next(&mut rx, &mut learner, &mut log, &mut actors).unwrap());
        let a = &actors[&1];
        assert_eq!((a.transitions, a.batches, a.refused), (5, 1, 1));
        assert_eq!(learner.replay().len(), 5);
        // The stored batch's ack covers the refused one before it: nothing is left to resend.
        tx.poll_acks().unwrap();
        assert_eq!(tx.in_flight(), 0);
        drop(log);
        let (_, logged) = IngestLog::open(&dir, 0).unwrap();
        assert_eq!(logged.len(), 1, "only the stored batch was logged");
        assert_eq!(logged[0].header().seq, 2);
        std::fs::remove_dir_all(&dir).ok();
    }
}
