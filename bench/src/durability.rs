//! `skild bench durability`: transitions per second the learner process can acknowledge at
//! `train.durability = process` and `host`, with 1, 4 and 16 gRPC actors, side by side in one run.
//!
//! The learner's ack path without its training: actors ship Installing-Printer-shaped batches
//! (one vector step of `batch_len` envs each) as fast as their window allows; the receiver drains
//! what waits, as the learner's round does, appends each batch to a real ingest log
//! ([`IngestLog`]), fsyncs the log once per drain under `host` (group commit), then acks the
//! drain. A learner that trains between drains lets more batches wait for each fsync, so these
//! figures bound the cost from above. The log goes to `dir`: a tmpfs there makes fsync free and
//! the comparison meaningless.

use skild_core::config::Durability;
use skild_core::transition::{synthetic_batch, BatchDims, TransitionBatch};
use skild_core::transport::{BatchId, SenderConfig, TransitionReceiver, TransitionSender};
use skild_envs::spec_of;
use skild_learner::ingest_log::{IngestLog, IngestLogError};
use skild_transport::grpc::{GrpcIngest, GrpcSender, IngestConfig};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct DurabilityConfig {
    /// Actor counts, one case each per durability.
    pub actors: Vec<usize>,
    /// Measured seconds per case.
    pub seconds: f64,
    /// Transitions per batch (the envs of one actor).
    pub batch_len: usize,
    /// Folder for the ingest logs (one subfolder per case, removed after it).
    pub dir: PathBuf,
}

/// One measured case.
#[derive(Debug, Clone, PartialEq)]
pub struct DurabilityRow {
    /// The setting measured.
    pub durability: Durability,
    /// Actors shipping.
    pub actors: usize,
    /// Transitions acknowledged in the measured time.
    pub transitions: u64,
    /// Drains (each one fsync under `host`).
    pub drains: u64,
    /// The measured time.
    pub seconds: f64,
}

impl DurabilityRow {
    /// Acknowledged transitions per second.
    pub fn per_s(&self) -> f64 {
        self.transitions as f64 / self.seconds
    }
}

/// Why a case could not run.
#[derive(Debug, thiserror::Error)]
pub enum DurabilityBenchError {
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] skild_core::transport::TransportError),
    /// The ingest log failed.
    #[error(transparent)]
    Log(#[from] IngestLogError),
    /// An actor thread panicked.
    #[error("a bench actor thread panicked")]
    Panicked,
}

/// Every case: for each actor count, `process` then `host`.
pub fn run(config: &DurabilityConfig) -> Result<Vec<DurabilityRow>, DurabilityBenchError> {
    let mut rows = Vec::new();
    for (i, &actors) in config.actors.iter().enumerate() {
        for (j, durability) in [Durability::Process, Durability::Host]
            .into_iter()
            .enumerate()
        {
            let dir = config.dir.join(format!(
                "skild-bench-durability-{}-{i}-{j}",
                std::process::id()
            ));
            let row = case(config, actors, durability, &dir);
            let _ = std::fs::remove_dir_all(&dir);
            rows.push(row?);
        }
    }
    Ok(rows)
}

fn case(
    config: &DurabilityConfig,
    actors: usize,
    durability: Durability,
    dir: &std::path::Path,
) -> Result<DurabilityRow, DurabilityBenchError> {
    let dims = BatchDims::of(spec_of("installing_printer").expect("a known env"));
    let (mut log, _) = IngestLog::open(dir, 0, 1)?;
    let mut rx = GrpcIngest::bind(([127, 0, 0, 1], 0).into(), IngestConfig::default())?;
    let url = format!("http://{}", rx.local_addr());
    let stop = Arc::new(AtomicBool::new(false));
    let mut senders = Vec::new();
    for id in 0..actors as u32 {
        let mut tx = GrpcSender::connect(
            &url,
            id,
            SenderConfig {
                ack_timeout: Duration::from_secs(60),
                ..SenderConfig::default()
            },
        )?;
        let batch: TransitionBatch = synthetic_batch(id, dims, config.batch_len.max(1), id);
        let stop = stop.clone();
        senders.push(std::thread::spawn(
            move || -> Result<(), skild_core::transport::TransportError> {
                while !stop.load(Ordering::Relaxed) {
                    tx.send(batch.clone())?;
                }
                tx.flush(Duration::from_secs(60))
            },
        ));
    }
    let mut held: Vec<(BatchId, u64)> = Vec::new();
    let mut drain =
        |rx: &mut GrpcIngest, log: &mut IngestLog| -> Result<u64, DurabilityBenchError> {
            let mut store = |b: skild_core::transition::BatchView<'_>| {
                log.append(b)
                    .map(|()| (BatchId::of(b.header()), b.len() as u64))
            };
            let Some(first) = rx.recv_timeout_with(Duration::from_millis(50), &mut store)? else {
                return Ok(0);
            };
            held.push(first?);
            while let Some(next) = rx.try_recv_with(&mut store)? {
                held.push(next?);
            }
            if durability == Durability::Host {
                log.sync()?;
            }
            let mut acked = 0;
            for (id, len) in held.drain(..) {
                rx.ack(id)?;
                acked += len;
            }
            Ok(acked)
        };
    // Warm-up: connections up, the first batches through.
    let warm = Instant::now() + Duration::from_millis(300);
    while Instant::now() < warm {
        drain(&mut rx, &mut log)?;
    }
    let start = Instant::now();
    let (mut transitions, mut drains) = (0, 0);
    while start.elapsed().as_secs_f64() < config.seconds {
        transitions += drain(&mut rx, &mut log)?;
        drains += 1;
    }
    let seconds = start.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    // The senders' flush waits for acks: keep acking until every one is done.
    while senders.iter().any(|s| !s.is_finished()) {
        drain(&mut rx, &mut log)?;
    }
    for s in senders {
        s.join().map_err(|_| DurabilityBenchError::Panicked)??;
    }
    Ok(DurabilityRow {
        durability,
        actors,
        transitions,
        drains,
        seconds,
    })
}

/// The table: one row per actor count, both settings and their ratio.
pub fn render(rows: &[DurabilityRow]) -> String {
    let mut out = String::from(
        "| actors | process: transitions/s | host: transitions/s | host / process | host: transitions per fsync |\n|---|---|---|---|---|\n",
    );
    for pair in rows.chunks(2) {
        let [p, h] = pair else { continue };
        out.push_str(&format!(
            "| {} | {:.0} | {:.0} | {:.2} | {:.1} |\n",
            p.actors,
            p.per_s(),
            h.per_s(),
            h.per_s() / p.per_s(),
            h.transitions as f64 / h.drains.max(1) as f64,
        ));
    }
    out
}
