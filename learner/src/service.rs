//! `skild learner`: the learner [`Round`] as its own process. This file adds only what the
//! process needs around the round: its inboxes (gRPC for any host, iceoryx2 for actors on this
//! host), its servers (Stats + health, reflection, `/metrics`), the link that sends new weights
//! to the model server, and its ingest log (a batch is acknowledged once logged; a restarted
//! learner stores the log again). Updates are paid per ingested env step, so when the learner
//! is the bottleneck the transports' windows push back on the actors and the spec's ratios
//! hold.

use crate::error::RunError;
use crate::round::{Inbox, Placement, Round, RoundOptions, RunOptions};
use crate::run_dir::ShutdownSignal;
use crate::skill_learner::{LearnerError, SkillLearner};
use skild_core::config::{Durability, SkildConfig};
use skild_core::transition::{BatchView, TransitionBatch};
use skild_core::transport::BatchId;
use skild_core::weights::WeightsBundle;
use skild_model_server::client::WeightsPublisher;
use skild_model_server::weights::Weights;
use skild_proto::v1::{ActorStats, StatsSnapshot};
use skild_transport::grpc::registry::{RegistryService, DEFAULT_LEASE};
use skild_transport::grpc::serve::{serve, ServeConfig, ServiceSet, Shutdown};
use skild_transport::grpc::stats::StatsHub;
use skild_transport::grpc::{GrpcIngest, IngestConfig, Tls};
use skild_transport::iceoryx::{ShmConfig, ShmReceiver};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::ingest_log::IngestLog;
use crate::stream_tally::{StreamCount, StreamTally};

/// Where the learner listens and publishes.
#[derive(Debug, Clone)]
pub struct LearnerServiceOptions {
    /// The run (checkpoints, metrics); on resume a config change is logged in run.json.
    pub run: RunOptions,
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
    /// Mutual TLS on the ingest and Stats addresses and to the model server (`None` = plain).
    pub tls: Option<Tls>,
}

/// The actor id leases in the run directory (`ActorRegistry`).
pub const ACTOR_LEASES_FILE: &str = "actor_leases.txt";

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
    /// What was stored from each actor process over the whole run, restarts of the learner
    /// included (see [`StreamTally`]); `None` when a restart found no tally for its checkpoint.
    pub streams: Option<Vec<StreamCount>>,
}

/// The learner process's side of a round: stored batches go into the ingest log before their
/// ack, what each actor delivered into the stats, and new weights wait in `pending` for the
/// process to send them to the model server.
struct ServiceLedger {
    ingest_log: IngestLog,
    actors: BTreeMap<u32, ActorIngest>,
    pending: Option<Weights>,
    /// `None` once a restart found no tally for its checkpoint (counting on would mislead).
    tally: Option<StreamTally>,
    run_root: PathBuf,
    /// Checkpoints kept: the ingest-log files and tallies kept with them.
    keep: usize,
    /// When a stored batch is acknowledged.
    durability: Durability,
}

impl Placement for ServiceLedger {
    fn hand_over(
        &mut self,
        bundle: &WeightsBundle,
        learner: &SkillLearner,
    ) -> Result<(), RunError> {
        self.pending = Some(Weights::new(
            bundle.version,
            learner.gradient_steps(),
            bundle.env_steps,
            bundle.to_safetensors()?.into(),
        ));
        Ok(())
    }

    fn checkpointed(&mut self, env_steps: u64) -> Result<(), RunError> {
        if let Some(t) = &self.tally {
            t.save(&self.run_root, env_steps, self.keep)
                .map_err(|e| RunError::file(&self.run_root, e))?;
        }
        Ok(self.ingest_log.rotate(env_steps)?)
    }

    /// Acknowledged only once logged: a crash of this process loses nothing the actor dropped
    /// (the next start stores the log again).
    fn stored(&mut self, batch: BatchView<'_>) -> Result<(), RunError> {
        if let Some(t) = &mut self.tally {
            t.add(batch.header(), batch.len() as u64);
        }
        Ok(self.ingest_log.append(batch)?)
    }

    fn group_commit(&self) -> bool {
        self.durability == Durability::Host
    }

    /// One fsync of the ingest log for every batch of the drain (`train.durability = host`).
    fn commit(&mut self) -> Result<(), RunError> {
        Ok(self.ingest_log.sync()?)
    }

    fn acknowledged(&mut self, actor_id: u32, transitions: u64) {
        let actor = self.actors.entry(actor_id).or_default();
        actor.stored(transitions);
        actor.last_batch = Some(Instant::now());
    }

    /// A batch this learner cannot store (another env's shape, values out of range; the replay
    /// then writes nothing) is refused, not fatal: one misconfigured actor must not stop the
    /// training of the others. The log names the actor.
    fn refused(&mut self, actor_id: u32, error: LearnerError) -> Result<(), RunError> {
        tracing::warn!(actor = actor_id, error = %error, "refused a batch");
        self.actors.entry(actor_id).or_default().refused += 1;
        Ok(())
    }
}

/// Sends the ledger's pending weights to the model server. A model server that is down does
/// not stop the learner: the newest weights wait and are sent when it answers again (a newer
/// version replaces an unsent one; actors keep acting on the weights they have meanwhile).
struct ModelServerLink<'rt> {
    runtime: &'rt tokio::runtime::Runtime,
    publisher: WeightsPublisher,
    addr: String,
    /// Weights not yet accepted by the model server.
    unsent: Option<Weights>,
    /// Since when the model server has not answered (None = it answers).
    down_since: Option<Instant>,
    /// No new try before this (a try against a dead server costs a connect timeout).
    next_try: Instant,
}

/// Wait between tries to reach a model server that is down.
const MODEL_SERVER_RETRY: Duration = Duration::from_secs(2);

impl<'rt> ModelServerLink<'rt> {
    /// Connect to the model server and continue after the newest version it serves.
    fn connect(
        runtime: &'rt tokio::runtime::Runtime,
        opts: &LearnerServiceOptions,
        round: &mut Round,
    ) -> Result<Self, RunError> {
        let model_err = |e: &dyn std::fmt::Display| RunError::ModelServer {
            addr: opts.model_server.clone(),
            msg: e.to_string(),
        };
        let mut publisher = runtime
            .block_on(async { WeightsPublisher::new_tls(&opts.model_server, opts.tls.as_ref()) })
            .map_err(|e| model_err(&e))?;
        let newest = runtime
            .block_on(newest_served_version(&mut publisher))
            .map_err(|e| model_err(&e))?;
        round.learner_mut().continue_weight_versions_after(newest);
        // One quick attempt per try: the round goes on while the model server is away.
        publisher.attempts = 2;
        Ok(ModelServerLink {
            runtime,
            publisher,
            addr: opts.model_server.clone(),
            unsent: None,
            down_since: None,
            next_try: Instant::now(),
        })
    }

    fn send_pending(&mut self, ledger: &mut ServiceLedger) -> Result<(), RunError> {
        if let Some(w) = ledger.pending.take() {
            self.unsent = Some(w);
        }
        let Some(w) = &self.unsent else {
            return Ok(());
        };
        if Instant::now() < self.next_try {
            return Ok(());
        }
        match self.runtime.block_on(self.publisher.publish(w)) {
            Ok(_) => {
                if let Some(since) = self.down_since.take() {
                    tracing::info!(addr = %self.addr, version = w.version, down_s = since.elapsed().as_secs_f64(), "model server answers again; published the newest weights");
                }
                self.unsent = None;
                Ok(())
            }
            Err(e) if passing(&e) => {
                if self.down_since.is_none() {
                    tracing::warn!(addr = %self.addr, version = w.version, error = %e, "model server unreachable; training on, the newest weights wait for it");
                    self.down_since = Some(Instant::now());
                }
                self.next_try = Instant::now() + MODEL_SERVER_RETRY;
                Ok(())
            }
            Err(e) => Err(RunError::ModelServer {
                addr: self.addr.clone(),
                msg: format!("publishing weights v{}: {e}", w.version),
            }),
        }
    }
}

/// A failure that a model server restart or a passing network cut explains.
fn passing(e: &skild_transport::grpc::ClientError) -> bool {
    use skild_transport::grpc::ClientError;
    match e {
        ClientError::Unreachable { .. } => true,
        ClientError::Status { status, .. } => matches!(
            status.code(),
            tonic::Code::Unavailable
                | tonic::Code::Unknown
                | tonic::Code::DeadlineExceeded
                | tonic::Code::Aborted
                | tonic::Code::Cancelled
        ),
        ClientError::BadAddress { .. } => false,
    }
}

/// Run the learner process until `cfg.train.env_steps` env steps are consumed or a stop.
pub fn run_learner_service(
    cfg: &SkildConfig,
    opts: &LearnerServiceOptions,
    stop: &ShutdownSignal,
) -> Result<LearnerSummary, RunError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("learner-io")
        .enable_all()
        .build()
        .map_err(|e| RunError::Service {
            what: "tokio runtime",
            msg: e.to_string(),
        })?;
    LearnerProcess::start(cfg, opts, &runtime)?.run(stop)
}

/// The learner process once set up: its round, inboxes, servers and model-server link.
struct LearnerProcess<'rt> {
    runtime: &'rt tokio::runtime::Runtime,
    round: Round,
    inboxes: Vec<Inbox>,
    placement: ServiceLedger,
    link: ModelServerLink<'rt>,
    hub: StatsHub,
    server_stop: Shutdown,
    server: skild_transport::grpc::serve::RunningServer,
}

impl<'rt> LearnerProcess<'rt> {
    /// Open the round, store again what the ingest log holds past its checkpoint, bind the
    /// inboxes and servers, reach the model server, and publish the first weights.
    fn start(
        cfg: &SkildConfig,
        opts: &LearnerServiceOptions,
        runtime: &'rt tokio::runtime::Runtime,
    ) -> Result<Self, RunError> {
        let mut round = Round::open(
            cfg,
            &RoundOptions {
                run: opts.run.clone(),
                // A learner restarted before its first checkpoint starts its run again.
                resume_may_start_fresh: true,
                skills: None,
                max_streams: opts.max_streams,
                progress_bar: Some(false),
                publish_on_mode_change: true,
                graph_eval: None,
            },
        )?;
        let env_steps = round.learner().counters().env_steps;
        let keep = cfg.train.keep_checkpoints;
        let (ingest_log, logged) = IngestLog::open(round.run_dir().root(), env_steps, keep)?;
        let run_root = round.run_dir().root().to_path_buf();
        let mut tally =
            StreamTally::load(&run_root, env_steps).map_err(|e| RunError::file(&run_root, e))?;
        if tally.is_none() {
            tracing::warn!(env_steps, "no stream tally for the checkpoint resumed from; the summary will not list the actor processes");
        }
        let StoredAgain {
            actors,
            newest_logged,
        } = store_logged(&mut round, &logged, &mut tally)?;
        let inboxes = open_inboxes(cfg, opts, &round, &stored_before(&tally, &newest_logged))?;
        let hub = StatsHub::new();
        let server_stop = Shutdown::new();
        let server = runtime
            .block_on(serve(
                &ServeConfig::new(opts.stats_addr, opts.metrics_addr).with_tls(opts.tls.clone()),
                ServiceSet::new(),
                hub.clone(),
                server_stop.clone(),
            ))
            .map_err(|e| RunError::Service {
                what: "stats server",
                msg: e.to_string(),
            })?;
        println!(
            "learner: ingest {} (gRPC){}, stats {}{}",
            grpc_of(&inboxes).local_addr(),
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
        let link = ModelServerLink::connect(runtime, opts, &mut round)?;
        let placement = ServiceLedger {
            ingest_log,
            actors,
            pending: None,
            tally,
            run_root,
            keep,
            durability: cfg.train.durability,
        };
        let mut process = LearnerProcess {
            runtime,
            round,
            inboxes,
            placement,
            link,
            hub,
            server_stop,
            server,
        };
        process.round.start(&mut process.placement, true)?;
        process.link.send_pending(&mut process.placement)?;
        Ok(process)
    }

    /// Rounds until the run ends or `stop`; then the summary (also `learner_summary.json`) and
    /// the servers stopped.
    fn run(mut self, stop: &ShutdownSignal) -> Result<LearnerSummary, RunError> {
        let started = Instant::now();
        let mut last_stats = Instant::now() - Duration::from_secs(1);
        let summary = loop {
            if let Some(summary) = self.round.begin(&mut self.placement, stop)? {
                break summary;
            }
            let got = self.round.drain(&mut self.inboxes, &mut self.placement)?;
            let gradient_steps = self.round.learn(&mut self.placement)?;
            self.link.send_pending(&mut self.placement)?;
            if last_stats.elapsed() >= Duration::from_millis(500) {
                last_stats = Instant::now();
                self.publish_stats(started);
            }
            if got == 0 && gradient_steps == 0 {
                std::thread::sleep(Duration::from_millis(2));
            }
        };
        self.publish_stats(started);
        let placement = &self.placement;
        let learner_summary = LearnerSummary {
            env_steps: summary.env_steps,
            transitions_per_actor: placement
                .actors
                .iter()
                .map(|(&id, a)| (id, a.transitions))
                .collect(),
            gradient_steps: summary.gradient_steps,
            weights_version: summary.weights_version,
            interrupted: summary.interrupted,
            streams: placement.tally.as_ref().map(StreamTally::streams),
        };
        let path = self.round.run_dir().root().join("learner_summary.json");
        let json = serde_json::to_vec_pretty(&learner_summary).expect("summary serialises");
        std::fs::write(&path, json).map_err(|e| RunError::file(&path, e))?;
        self.server_stop.trigger();
        self.runtime.block_on(self.server.stopped()).ok();
        for inbox in self.inboxes {
            if let Inbox::Grpc(rx) = inbox {
                rx.shutdown();
            }
        }
        Ok(learner_summary)
    }

    fn publish_stats(&self, started: Instant) {
        let actors = &self.placement.actors;
        self.hub
            .publish(snapshot(&self.round, &self.inboxes, actors, started));
    }
}

/// What the ingest log held past the checkpoint, once stored again.
#[derive(Default)]
struct StoredAgain {
    /// What each actor delivered.
    actors: BTreeMap<u32, ActorIngest>,
    /// The newest logged batch of each actor (the receive ledgers start from it and the tally).
    newest_logged: BTreeMap<u32, BatchId>,
}

/// Store again the batches the ingest log acknowledged after the checkpoint (before a crash).
fn store_logged(
    round: &mut Round,
    logged: &[TransitionBatch],
    tally: &mut Option<StreamTally>,
) -> Result<StoredAgain, RunError> {
    let mut again = StoredAgain::default();
    if logged.is_empty() {
        return Ok(again);
    }
    let transitions: usize = logged.iter().map(TransitionBatch::len).sum();
    for b in logged {
        round.store(b.as_view())?;
        if let Some(t) = tally {
            t.add(b.header(), b.len() as u64);
        }
        let actor = b.header().actor_id;
        again
            .actors
            .entry(actor)
            .or_default()
            .stored(b.len() as u64);
        again.newest_logged.insert(actor, BatchId::of(b.header()));
    }
    tracing::info!(
        batches = logged.len(),
        transitions,
        env_steps = round.learner().counters().env_steps,
        "stored again the batches acknowledged after the checkpoint"
    );
    Ok(again)
}

/// The newest batch of every actor process stored before this start: the checkpoint's tally,
/// to which [`store_logged`] added the logged batches. Seeding the receive ledgers from the log
/// alone would miss a batch that went into the checkpoint while its ack was still on its way
/// when the learner died: the actor resends it, and it would be stored twice. Without a tally,
/// the log's newest.
fn stored_before(
    tally: &Option<StreamTally>,
    newest_logged: &BTreeMap<u32, BatchId>,
) -> Vec<BatchId> {
    match tally {
        Some(t) => t
            .streams()
            .into_iter()
            .map(|s| BatchId {
                actor_id: s.actor_id,
                sender_epoch: s.sender_epoch,
                seq: s.last_seq,
            })
            .collect(),
        None => newest_logged.values().copied().collect(),
    }
}

/// The gRPC ingest (with the actor registry) and, for same-host actors, the iceoryx2 inbox;
/// what was stored before this start counts as delivered in both.
fn open_inboxes(
    cfg: &SkildConfig,
    opts: &LearnerServiceOptions,
    round: &Round,
    stored_before: &[BatchId],
) -> Result<Vec<Inbox>, RunError> {
    // Actors started without an id get one here; a restarted learner keeps the leases of
    // the actors still alive, so none of them shares an id with a newcomer.
    let id_capacity = (opts.max_streams / cfg.env.num_envs.max(1)).max(1) as u32;
    // Batches of another env are refused at the ingest, so their actor hears why; it keeps
    // state for no more actor ids than the replay has streams for.
    let ingest = IngestConfig {
        spec: skild_envs::spec_of(&cfg.env.id).ok(),
        max_actors: id_capacity as usize,
        ..IngestConfig::default()
    };
    let leases = round.run_dir().root().join(ACTOR_LEASES_FILE);
    let registry =
        RegistryService::open(id_capacity, DEFAULT_LEASE, Some(&leases)).map_err(|e| {
            RunError::Service {
                what: "actor registry",
                msg: e.to_string(),
            }
        })?;
    let grpc = GrpcIngest::bind_full(opts.ingest_addr, ingest, opts.tls.as_ref(), Some(registry))?;
    let mut inboxes = vec![Inbox::Grpc(grpc)];
    if let Some(name) = &opts.shm_run {
        inboxes.push(Inbox::Shm(ShmReceiver::bind(&ShmConfig::new(name))?));
    }
    // Resends of what was stored are dropped as duplicates, and a reconnecting actor learns
    // they were acknowledged (exactly once across a restart).
    for &id in stored_before {
        for inbox in &mut inboxes {
            match inbox {
                Inbox::Grpc(rx) => rx.restore_delivered(id),
                Inbox::Shm(rx) => rx.restore_delivered(id),
                Inbox::InProcess(_) => {}
            }
        }
    }
    Ok(inboxes)
}

/// The gRPC inbox (always the first).
fn grpc_of(inboxes: &[Inbox]) -> &GrpcIngest {
    match &inboxes[0] {
        Inbox::Grpc(rx) => rx,
        _ => unreachable!("the learner process's first inbox is its gRPC ingest"),
    }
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
async fn newest_served_version(
    publisher: &mut WeightsPublisher,
) -> Result<u64, skild_transport::grpc::ClientError> {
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
            Err(e) => return Err(e),
        }
    }
}

/// An actor counts as connected while its last batch is this recent (iceoryx2 has no
/// connection to watch; actors ship a batch every few env steps).
const ACTOR_ACTIVE_WINDOW: Duration = Duration::from_secs(3);

fn snapshot(
    round: &Round,
    inboxes: &[Inbox],
    per_actor: &BTreeMap<u32, ActorIngest>,
    started: Instant,
) -> StatsSnapshot {
    let learner = round.learner();
    let c = learner.counters();
    let grpc_counters = grpc_of(inboxes).counters();
    let shm_refused: u64 = inboxes
        .iter()
        .map(|i| match i {
            Inbox::Shm(rx) => rx.refused(),
            _ => 0,
        })
        .sum();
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
        malformed_samples_refused: shm_refused,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_dir::test_dir::TestDir;
    use skild_core::transition::{synthetic_batch, BatchDims};
    use skild_core::transport::{in_process, InProcessSender, SenderConfig, TransitionSender};
    use skild_envs::spec_of;

    /// A fresh round in `dir` and the learner service's ledger over an ingest log there.
    fn round_and_ledger(
        dir: &TestDir,
        cfg: &SkildConfig,
        durability: Durability,
    ) -> (Round, ServiceLedger) {
        let round = Round::open(
            cfg,
            &RoundOptions {
                run: RunOptions {
                    run_dir: dir.path().join("run"),
                    resume: false,
                    allow_config_change: false,
                    command_line: vec![],
                },
                resume_may_start_fresh: false,
                skills: None,
                max_streams: 64,
                progress_bar: Some(false),
                publish_on_mode_change: true,
                graph_eval: None,
            },
        )
        .unwrap();
        let (log, _) = IngestLog::open(dir.path(), 0, 1).unwrap();
        let ledger = ServiceLedger {
            ingest_log: log,
            actors: BTreeMap::new(),
            pending: None,
            tally: Some(StreamTally::default()),
            run_root: dir.path().to_path_buf(),
            keep: 1,
            durability,
        };
        (round, ledger)
    }

    /// Actor 1 in process, having sent a batch of 5 transitions of each of `dims` (salts 1, 2,
    /// …), and the learner's inbox they wait in.
    fn sent(dims: &[BatchDims]) -> (InProcessSender, [Inbox; 1]) {
        let (connector, rx) = in_process(8);
        let mut tx = connector.sender(1, SenderConfig::default());
        for (salt, &d) in (1..).zip(dims) {
            tx.send(synthetic_batch(1, d, 5, salt)).unwrap();
        }
        (tx, [Inbox::InProcess(rx)])
    }

    #[test]
    fn a_batch_the_learner_cannot_store_is_refused_and_not_logged() {
        let dir = TestDir::new("service-refuse");
        let cfg = SkildConfig::default();
        let (mut round, mut ledger) = round_and_ledger(&dir, &cfg, Durability::Process);
        let dims = BatchDims::of(spec_of(&cfg.env.id).unwrap());
        let other = BatchDims {
            num_factors: dims.num_factors + 1,
            ..dims
        };
        let (mut tx, mut inboxes) = sent(&[other, dims]);
        assert_eq!(round.drain(&mut inboxes, &mut ledger).unwrap(), 2);
        assert_eq!(round.drain(&mut inboxes, &mut ledger).unwrap(), 0);
        let a = &ledger.actors[&1];
        assert_eq!((a.transitions, a.batches, a.refused), (5, 1, 1));
        assert_eq!(round.learner().replay().len(), 5);
        // The stored batch's ack covers the refused one before it: nothing is left to resend.
        tx.poll_acks().unwrap();
        assert_eq!(tx.in_flight(), 0);
        drop(ledger);
        let (_, logged) = IngestLog::open(dir.path(), 0, 1).unwrap();
        assert_eq!(logged.len(), 1, "only the stored batch was logged");
        assert_eq!(logged[0].header().seq, 2);
    }

    /// A batch that went into a checkpoint while its ack was still on its way when the learner
    /// died is resent by its actor: the restarted learner's ledgers start from the checkpoint's
    /// tally (the log after the checkpoint is empty), so the resend is a duplicate.
    #[test]
    fn a_resend_of_a_batch_in_the_checkpoint_is_a_duplicate_after_a_restart() {
        use skild_core::transition::BatchHeader;
        use skild_core::transport::{Admission, ReceiveLedger};
        let dir = TestDir::new("service-restart-dedup");
        let cfg = SkildConfig::default();
        let (mut round, mut ledger) = round_and_ledger(&dir, &cfg, Durability::Process);
        let dims = BatchDims::of(spec_of(&cfg.env.id).unwrap());
        let (_tx, mut inboxes) = sent(&[dims; 3]);
        assert_eq!(round.drain(&mut inboxes, &mut ledger).unwrap(), 3);
        ledger.checkpointed(15).unwrap();
        drop(ledger);
        let (_, logged) = IngestLog::open(dir.path(), 15, 1).unwrap();
        assert!(logged.is_empty(), "the checkpoint holds all three");
        let mut tally = StreamTally::load(dir.path(), 15).unwrap();
        let again = store_logged(&mut round, &logged, &mut tally).unwrap();
        let ids = stored_before(&tally, &again.newest_logged);
        assert_eq!(ids.len(), 1, "{ids:?}");
        assert_eq!((ids[0].actor_id, ids[0].seq), (1, 3));
        let mut receive = ReceiveLedger::new();
        for &id in &ids {
            receive.restore(id);
        }
        let resent = |seq| BatchHeader {
            actor_id: 1,
            sender_epoch: ids[0].sender_epoch,
            seq,
            dims,
        };
        assert_eq!(receive.admit(&resent(3)), Admission::Duplicate);
        assert_eq!(receive.admit(&resent(4)), Admission::Deliver);
    }

    /// `train.durability = host`: the acks of a drain wait for its one fsync, then all go out.
    #[test]
    fn under_host_durability_a_drain_is_acknowledged_after_its_commit() {
        let dir = TestDir::new("service-host");
        let cfg = SkildConfig::default();
        let (mut round, mut ledger) = round_and_ledger(&dir, &cfg, Durability::Host);
        assert!(ledger.group_commit());
        let dims = BatchDims::of(spec_of(&cfg.env.id).unwrap());
        let (mut tx, mut inboxes) = sent(&[dims; 3]);
        assert_eq!(round.drain(&mut inboxes, &mut ledger).unwrap(), 3);
        assert_eq!(ledger.actors[&1].transitions, 15, "all three acknowledged");
        tx.poll_acks().unwrap();
        assert_eq!(tx.in_flight(), 0);
        drop(ledger);
        let (_, logged) = IngestLog::open(dir.path(), 0, 1).unwrap();
        assert_eq!(logged.len(), 3);
    }
}
