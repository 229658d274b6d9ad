//! `skild actor`: an actor as its own process. Steps its envs with the newest weights from the
//! model server (swapped in between steps, never waiting for them after the first), and ships
//! every vector step over iceoryx2 (same host) or gRPC. The transports' windows block `send`
//! when the learner falls behind, so the actor never outruns the update ratios.

use crate::identity::{resolve, ActorIdentity, IdentityError};
use crate::rollout::{ActorSettings, CollectMode, RolloutError, SkillActor};
use skild_core::config::SkildConfig;
use skild_core::transport::{
    send_blocking, SendPatience, SenderConfig, TransitionSender, TransportError,
};
use skild_core::weights::{WeightsBundle, WeightsError};
use skild_model_server::client::{SubscriberConfig, WeightsSubscriber};
use skild_transport::grpc::registry::LeaseKeeper;
use skild_transport::grpc::serve::endpoint_url;
use skild_transport::grpc::{GrpcSender, Tls};
use skild_transport::iceoryx::{ShmConfig, ShmSender};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How an actor ships transitions.
#[derive(Debug, Clone)]
pub enum ActorTransport {
    /// gRPC to the learner's ingest address.
    Grpc(String),
    /// iceoryx2 shared memory, run name.
    Iceoryx(String),
}

/// Options of one actor process.
#[derive(Debug, Clone)]
pub struct ActorServiceOptions {
    /// Actor id (stream key): given, or leased from the learner.
    pub identity: ActorIdentity,
    /// Transport to the learner.
    pub transport: ActorTransport,
    /// Model server address.
    pub model_server: String,
    /// The run's seed; the actor's own follows from it and its id ([`crate::identity::actor_seed`]).
    pub run_seed: u64,
    /// Mutual TLS to the learner's gRPC ingest and the model server (`None` = plain text).
    pub tls: Option<Tls>,
}

/// How long an actor waits for the first weights before it gives up.
const FIRST_WEIGHTS_BUDGET: Duration = Duration::from_secs(120);

/// Why an actor process stopped with an error; each variant names the actor and the peer.
#[derive(Debug, thiserror::Error)]
pub enum ActorServiceError {
    /// Building the envs and policies or stepping them failed.
    #[error("actor {actor}: {error}")]
    Rollout { actor: u32, error: RolloutError },
    /// The weights subscription to the model server could not start.
    #[error("actor {actor}: subscribing to the model server {addr}: {error}")]
    Subscribe {
        actor: u32,
        addr: String,
        error: std::io::Error,
    },
    /// A weights bundle from the model server that does not decode or load.
    #[error("actor {actor}: weights version {version} from the model server {addr}: {error}")]
    Weights {
        actor: u32,
        version: u64,
        addr: String,
        error: WeightsError,
    },
    /// The model server published nothing in time.
    #[error("actor {actor}: no weights from the model server {addr} after {waited:?}")]
    NoWeights {
        actor: u32,
        addr: String,
        waited: Duration,
    },
    /// No id could be had from the learner, or its lease could not be kept.
    #[error("actor: {0}")]
    Identity(#[from] IdentityError),
    /// The leased id may have gone to another actor: this one stops before two share it.
    #[error("actor {actor}: {why}")]
    LeaseLost { actor: u32, why: String },
    /// The learner could not be reached over the transport.
    #[error("actor {actor}: connecting to the learner ({transport:?}): {error}")]
    Connect {
        actor: u32,
        transport: ActorTransport,
        error: TransportError,
    },
}

/// What an actor did before it stopped.
#[derive(Debug, Clone, Default)]
pub struct ActorSummary {
    /// The actor id it ran under.
    pub actor_id: u32,
    /// Env steps stepped and shipped.
    pub env_steps: u64,
    /// Weight versions loaded, in order.
    pub versions_loaded: Vec<u64>,
}

/// Run until `stop` is set or the learner goes away.
pub fn run_actor_service(
    cfg: &SkildConfig,
    opts: &ActorServiceOptions,
    stop: &AtomicBool,
) -> Result<ActorSummary, ActorServiceError> {
    let Some(me) = resolve(&opts.identity, opts.run_seed, opts.tls.as_ref(), stop)? else {
        return Ok(ActorSummary::default());
    };
    let id = me.actor_id;
    // A lost lease stops the actor like a stop request, then fails it (below).
    let lease_lost = || me.lease.as_ref().and_then(LeaseKeeper::lost);
    let halt = || stop.load(Ordering::Relaxed) || lease_lost().is_some();
    let rollout = |error| ActorServiceError::Rollout { actor: id, error };
    let mut actor = SkillActor::new(
        cfg,
        ActorSettings {
            actor_id: id,
            num_envs: cfg.env.num_envs,
            seed: me.seed,
        },
    )
    .map_err(rollout)?;
    let subscriber = WeightsSubscriber::start(
        &opts.model_server,
        SubscriberConfig {
            tls: opts.tls.clone(),
            ..SubscriberConfig::new(format!("actor-{id}"))
        },
    )
    .map_err(|error| ActorServiceError::Subscribe {
        actor: id,
        addr: opts.model_server.clone(),
        error,
    })?;
    let mut sender = connect_with_retry(opts, id, me.epoch, &halt)?;
    let mut summary = ActorSummary {
        actor_id: id,
        ..ActorSummary::default()
    };
    let mut mode = CollectMode::RandomAll;
    let waiting = Instant::now();
    let mut delivery = Delivery::new(me.epoch);
    while !halt() {
        let newest = subscriber.newest();
        if let Some(w) = newest.filter(|w| w.version > actor.weights_version()) {
            let bundle = WeightsBundle::from_safetensors(&w.safetensors).map_err(|error| {
                ActorServiceError::Weights {
                    actor: id,
                    version: w.version,
                    addr: opts.model_server.clone(),
                    error,
                }
            })?;
            actor.load_weights(&bundle).map_err(rollout)?;
            mode = CollectMode::parse(&bundle.collect_mode).unwrap_or(CollectMode::RandomAll);
            summary.versions_loaded.push(bundle.version);
            tracing::info!(
                actor = id,
                version = bundle.version,
                mode = mode.name(),
                "loaded weights"
            );
        }
        if actor.weights_version() == 0 {
            if waiting.elapsed() > FIRST_WEIGHTS_BUDGET {
                return Err(ActorServiceError::NoWeights {
                    actor: id,
                    addr: opts.model_server.clone(),
                    waited: FIRST_WEIGHTS_BUDGET,
                });
            }
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        let mut batch = actor.new_batch();
        actor.step(mode, false, &mut batch).map_err(rollout)?;
        let n = batch.len() as u64;
        // Waits while the window is full (backpressure), giving up when stopped; a broken link
        // is reconnected for up to the outage budget, then every unacknowledged batch is resent.
        let patience = SendPatience {
            outage: LEARNER_OUTAGE_BUDGET,
            stop: &halt,
        };
        match send_blocking(sender.as_mut(), batch, &patience) {
            Ok(Some(_)) => {}
            Ok(None) => break,
            Err(e) => {
                tracing::info!(actor = id, error = %e, "learner unreachable; stopping");
                break;
            }
        }
        summary.env_steps += n;
        delivery.shipped(n);
        delivery.report(id, sender.as_mut(), false);
    }
    subscriber.stop();
    if let Some(why) = lease_lost() {
        delivery.report(id, sender.as_mut(), true);
        return Err(ActorServiceError::LeaseLost { actor: id, why });
    }
    let _ = sender.flush(Duration::from_secs(2));
    delivery.report(id, sender.as_mut(), true);
    Ok(summary)
}

/// What this actor process shipped and had acknowledged, logged every few seconds and when it
/// stops, so that it can be held against what the learner stored from it (the learner's
/// summary lists each actor process by epoch).
struct Delivery {
    epoch: u64,
    batches: u64,
    /// Every batch is one vector step: the same number of transitions.
    per_batch: u64,
    logged: Instant,
}

impl Delivery {
    fn new(epoch: u64) -> Self {
        Delivery {
            epoch,
            batches: 0,
            per_batch: 0,
            logged: Instant::now(),
        }
    }

    fn shipped(&mut self, transitions: u64) {
        self.batches += 1;
        self.per_batch = transitions;
    }

    fn report(&mut self, id: u32, sender: &mut dyn TransitionSender, now: bool) {
        if !now && self.logged.elapsed() < Duration::from_secs(2) {
            return;
        }
        self.logged = Instant::now();
        let _ = sender.poll_acks();
        let in_flight = sender.in_flight() as u64;
        let acked = self.batches.saturating_sub(in_flight);
        tracing::info!(
            actor = id,
            epoch = self.epoch,
            shipped_batches = self.batches,
            acked_batches = acked,
            acked_transitions = acked * self.per_batch,
            in_flight,
            last = now,
            "delivery"
        );
    }
}

/// The learner may start after the actor: retry the transport for up to a minute.
fn connect_with_retry(
    opts: &ActorServiceOptions,
    id: u32,
    epoch: u64,
    halt: &dyn Fn() -> bool,
) -> Result<Box<dyn TransitionSender>, ActorServiceError> {
    let started = Instant::now();
    let mut delay = Duration::from_millis(100);
    let config = SenderConfig {
        epoch,
        ..SenderConfig::default()
    };
    loop {
        let attempt: Result<Box<dyn TransitionSender>, _> = match &opts.transport {
            ActorTransport::Grpc(addr) => {
                GrpcSender::connect_tls(&endpoint_url(addr), id, config, opts.tls.clone())
                    .map(|s| Box::new(s) as Box<dyn TransitionSender>)
            }
            ActorTransport::Iceoryx(run) => ShmSender::connect(&ShmConfig::new(run), id, config)
                .map(|s| Box::new(s) as Box<dyn TransitionSender>),
        };
        match attempt {
            Ok(sender) => return Ok(sender),
            Err(e) if started.elapsed() < Duration::from_secs(60) && !halt() => {
                tracing::debug!(actor = id, error = %e, "learner not reachable yet; retrying");
                std::thread::sleep(delay);
                delay = (delay * 2).min(Duration::from_secs(2));
            }
            Err(error) => {
                return Err(ActorServiceError::Connect {
                    actor: id,
                    transport: opts.transport.clone(),
                    error,
                })
            }
        }
    }
}

/// How long an actor keeps trying to reach a learner that went away (crashed, restarting).
const LEARNER_OUTAGE_BUDGET: Duration = Duration::from_secs(60);
