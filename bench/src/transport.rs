//! `skild bench transport`: one sender → one receiver throughput of every transport, next to a
//! plain in-process memcpy of the same bytes in the same run.
//!
//! Each case ships `total_bytes` worth of Cleaning-Car-shaped batches (N = 6, V = 18, T = 3,
//! 118 bytes per transition) of about the requested size. Batches are built before the clock
//! starts; the clock covers `send` of the first batch to `recv` + `ack` of the last. The receiver
//! takes each batch as the learner does (`recv_timeout_with`: iceoryx2 lends the shared-memory
//! sample, validated in place; the others hand over a decoded batch) and acks it, so the
//! sender's window and the acks are part of the measurement.

use skild_core::transition::{synthetic_batch, BatchDims, Column, TransitionBatch};
use skild_core::transport::{
    in_process, BatchId, SenderConfig, TransitionReceiver, TransitionSender, TransportError,
};
use skild_transport::grpc::{GrpcIngest, GrpcSender, IngestConfig};
use skild_transport::iceoryx::{ShmConfig, ShmReceiver, ShmSender};
use std::time::{Duration, Instant};

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// Target batch sizes in bytes (the batch holds as many transitions as fit).
    pub batch_bytes: Vec<usize>,
    /// Bytes shipped per case.
    pub total_bytes: usize,
    /// Sender window (unacknowledged batches).
    pub window: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            batch_bytes: vec![16 << 10, 64 << 10, 256 << 10, 1 << 20],
            total_bytes: 64 << 20,
            window: 8,
        }
    }
}

/// One measured case.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    /// `memcpy`, `in-process`, `iceoryx2` or `grpc`.
    pub transport: &'static str,
    /// Bytes per batch (all columns).
    pub batch_bytes: usize,
    /// Transitions per batch.
    pub batch_len: usize,
    /// Batches shipped.
    pub batches: usize,
    /// Wall time.
    pub seconds: f64,
    /// Time relative to the memcpy of the same bytes (1.0 = as fast as memcpy).
    pub vs_memcpy: f64,
}

impl BenchRow {
    /// Transitions per second.
    pub fn transitions_per_s(&self) -> f64 {
        (self.batch_len * self.batches) as f64 / self.seconds
    }

    /// Megabytes (10^6 bytes) per second.
    pub fn mb_per_s(&self) -> f64 {
        (self.batch_bytes * self.batches) as f64 / self.seconds / 1e6
    }
}

/// The shape the benchmark ships (Cleaning Car, spec §4B).
pub const BENCH_DIMS: BatchDims = BatchDims {
    num_factors: 6,
    num_vars: 18,
    num_tasks: 3,
};

fn pool(batch_len: usize, batches: usize) -> Vec<TransitionBatch> {
    let proto = synthetic_batch(0, BENCH_DIMS, batch_len, 1);
    (0..batches).map(|_| proto.clone()).collect()
}

fn time_memcpy(batches: &[TransitionBatch]) -> f64 {
    let mut dst = vec![0u8; batches[0].byte_size()];
    let start = Instant::now();
    for b in batches {
        let mut off = 0;
        for c in Column::ALL {
            let col = b.col(c);
            dst[off..off + col.len()].copy_from_slice(col);
            off += col.len();
        }
        std::hint::black_box(&mut dst);
    }
    start.elapsed().as_secs_f64()
}

/// Ship `batches` from a sender thread to `rx` on this thread, acking each one; seconds taken.
fn time_link<S, R>(
    mut tx: S,
    rx: &mut R,
    batches: Vec<TransitionBatch>,
) -> Result<f64, TransportError>
where
    S: TransitionSender + 'static,
    R: TransitionReceiver,
{
    let n = batches.len();
    let start = Instant::now();
    let producer = std::thread::spawn(move || -> Result<S, TransportError> {
        for b in batches {
            tx.send(b)?;
        }
        tx.flush(Duration::from_secs(60))?;
        Ok(tx)
    });
    for _ in 0..n {
        // Read in place, as the learner's ingest does (iceoryx2 lends its shared memory).
        let id = rx
            .recv_timeout_with(Duration::from_secs(60), |b| BatchId::of(b.header()))?
            .ok_or(TransportError::Timeout(
                Duration::from_secs(60),
                "a bench batch",
            ))?;
        rx.ack(id)?;
    }
    let secs = start.elapsed().as_secs_f64();
    let _tx = producer
        .join()
        .map_err(|_| TransportError::Closed("bench sender thread panicked".into()))??;
    Ok(secs)
}

/// Run every case; rows grouped by batch size, memcpy first.
pub fn run(config: &BenchConfig) -> Result<Vec<BenchRow>, TransportError> {
    let per = BENCH_DIMS.bytes_per_transition();
    let sender = |epoch| SenderConfig {
        window: config.window,
        ack_timeout: Duration::from_secs(30),
        epoch,
    };
    let run_name = format!(
        "bench-{}-{}",
        std::process::id(),
        SenderConfig::fresh_epoch() % 1_000_000
    );
    let shm = ShmConfig {
        max_window: config.window,
        payload_capacity: *config.batch_bytes.iter().max().unwrap_or(&(1 << 20)),
        ..ShmConfig::new(&run_name)
    };
    let mut shm_rx = ShmReceiver::bind(&shm)?;
    let mut grpc_rx = GrpcIngest::bind(([127, 0, 0, 1], 0).into(), IngestConfig::default())?;
    let url = format!("http://{}", grpc_rx.local_addr());
    let mut rows = Vec::new();
    for (case, &target) in config.batch_bytes.iter().enumerate() {
        let batch_len = (target / per).max(1);
        let batch_bytes = batch_len * per;
        let batches = (config.total_bytes / batch_bytes).max(config.window * 2);
        let row = |transport, seconds, memcpy: f64| BenchRow {
            transport,
            batch_bytes,
            batch_len,
            batches,
            seconds,
            vs_memcpy: seconds / memcpy,
        };
        let memcpy = time_memcpy(&pool(batch_len, batches));
        rows.push(row("memcpy", memcpy, memcpy));
        let epoch = 1 + case as u64;
        let (connect, mut local_rx) = in_process(config.window);
        let secs = time_link(
            connect.sender(0, sender(epoch)),
            &mut local_rx,
            pool(batch_len, batches),
        )?;
        rows.push(row("in-process", secs, memcpy));
        let secs = time_link(
            ShmSender::connect(&shm, 0, sender(epoch))?,
            &mut shm_rx,
            pool(batch_len, batches),
        )?;
        rows.push(row("iceoryx2", secs, memcpy));
        let secs = time_link(
            GrpcSender::connect(&url, 0, sender(epoch))?,
            &mut grpc_rx,
            pool(batch_len, batches),
        )?;
        rows.push(row("grpc", secs, memcpy));
    }
    Ok(rows)
}

/// The rows as a text table.
pub fn render(rows: &[BenchRow]) -> String {
    let mut out = format!(
        "{:<11} {:>10} {:>8} {:>8} {:>9} {:>14} {:>10} {:>10}\n",
        "transport", "batch B", "trans.", "batches", "seconds", "transitions/s", "MB/s", "× memcpy"
    );
    for r in rows {
        out += &format!(
            "{:<11} {:>10} {:>8} {:>8} {:>9.4} {:>14.0} {:>10.1} {:>10.2}\n",
            r.transport,
            r.batch_bytes,
            r.batch_len,
            r.batches,
            r.seconds,
            r.transitions_per_s(),
            r.mb_per_s(),
            r.vs_memcpy
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_bench_ships_every_batch_over_every_transport() {
        let config = BenchConfig {
            batch_bytes: vec![4 << 10],
            total_bytes: 64 << 10,
            window: 4,
        };
        let rows = run(&config).unwrap();
        let names: Vec<&str> = rows.iter().map(|r| r.transport).collect();
        assert_eq!(names, ["memcpy", "in-process", "iceoryx2", "grpc"]);
        assert!(rows
            .iter()
            .all(|r| r.batches == 16 && r.batch_len == 34 && r.seconds > 0.0));
        assert!(render(&rows).contains("iceoryx2"));
    }
}
