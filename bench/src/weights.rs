//! `skild bench weights`: weight-broadcast latency over loopback, from the learner's
//! `PublishWeights` call to the moment each of 1, 4, 16 … `WeightsSubscriber`s holds the new
//! version (decoded and CRC-checked, ready to swap in).
//!
//! Server and clients run in this one process on separate runtimes, talking over real TCP
//! sockets on 127.0.0.1. Payloads are valid safetensors files of the requested size built before
//! the clock starts. Each publication waits until every subscriber has it before the next, so
//! every figure is one full broadcast (no skipping).

use skild_model_server::{
    synthetic_safetensors, ModelServerConfig, RunningModelServer, SubscriberConfig, Weights,
    WeightsPublisher, WeightsSubscriber,
};
use skild_transport::grpc::{ClientError, ServeError, Shutdown};
use std::time::{Duration, Instant};

/// What to measure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WeightsBenchConfig {
    /// Payload sizes (bytes).
    pub sizes: Vec<usize>,
    /// Subscriber counts.
    pub subscribers: Vec<usize>,
    /// Timed publications per case (after one untimed warm-up).
    pub publications: usize,
}

impl Default for WeightsBenchConfig {
    fn default() -> Self {
        WeightsBenchConfig {
            // ~26 MB: the wide Rainbow nets of cleaning_car; 4 MB: a small config.
            sizes: vec![4_000_000, 26_000_000],
            subscribers: vec![1, 4, 16],
            publications: 10,
        }
    }
}

/// One measured case.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsBenchRow {
    /// Payload bytes.
    pub bytes: usize,
    /// Subscribers.
    pub subscribers: usize,
    /// Timed publications.
    pub publications: usize,
    /// Median over all (publication, subscriber) receipts (seconds).
    pub median_each_s: f64,
    /// Median over publications of the time until the last subscriber had it (seconds).
    pub median_all_s: f64,
    /// Largest time until the last subscriber had it (seconds).
    pub max_all_s: f64,
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum WeightsBenchError {
    /// A runtime could not be built.
    #[error("tokio runtime: {0}")]
    Runtime(#[from] std::io::Error),
    /// The server did not start.
    #[error(transparent)]
    Serve(#[from] ServeError),
    /// A publication failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// Subscribers did not connect or receive in time.
    #[error("{0}")]
    Stalled(String),
}

/// Longest a case may wait for subscribers to connect or receive.
const STALL: Duration = Duration::from_secs(120);

/// Run every (size, subscribers) case.
pub fn run(config: &WeightsBenchConfig) -> Result<Vec<WeightsBenchRow>, WeightsBenchError> {
    let server_rt = runtime("bench-model-server")?;
    let client_rt = runtime("bench-subscribers")?;
    let mut rows = Vec::new();
    for &bytes in &config.sizes {
        // Two payloads, alternated: every version carries other bytes than the one before.
        let payloads = [
            synthetic_safetensors(bytes, 1),
            synthetic_safetensors(bytes, 2),
        ];
        for &subscribers in &config.subscribers {
            rows.push(case(
                &server_rt,
                &client_rt,
                &payloads,
                subscribers,
                config.publications,
            )?);
        }
    }
    Ok(rows)
}

fn runtime(name: &str) -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name(name)
        .enable_all()
        .build()
}

fn case(
    server_rt: &tokio::runtime::Runtime,
    client_rt: &tokio::runtime::Runtime,
    payloads: &[prost::bytes::Bytes; 2],
    subscribers: usize,
    publications: usize,
) -> Result<WeightsBenchRow, WeightsBenchError> {
    let shutdown = Shutdown::new();
    let config = ModelServerConfig::new(([127, 0, 0, 1], 0).into(), None);
    let server = server_rt.block_on(RunningModelServer::start(&config, shutdown.clone()))?;
    let addr = server.grpc_addr().to_string();
    let subs: Vec<WeightsSubscriber> = (0..subscribers)
        .map(|i| {
            WeightsSubscriber::spawn(
                &addr,
                SubscriberConfig::new(format!("bench-{i}")),
                client_rt.handle(),
            )
        })
        .collect();
    let connected = Instant::now();
    while (server.subscribers() as usize) < subscribers {
        if connected.elapsed() > STALL {
            return Err(WeightsBenchError::Stalled(format!(
                "{} of {subscribers} subscribers connected within {STALL:?}",
                server.subscribers()
            )));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut publisher = {
        // The lazy channel spawns its connection task on the runtime it is made in.
        let _in_runtime = client_rt.enter();
        WeightsPublisher::new(&addr)?
    };
    let mut each = Vec::with_capacity(publications * subscribers);
    let mut all = Vec::with_capacity(publications);
    // Version 1 is the untimed warm-up (connections, buffers).
    for version in 1..=(publications as u64 + 1) {
        let weights = Weights::new(
            version,
            version * 100,
            version * 1000,
            payloads[version as usize % 2].clone(),
        );
        let receipts = client_rt.block_on(async {
            let waits: Vec<_> = subs
                .iter()
                .map(|s| {
                    let mut rx = s.receiver();
                    tokio::spawn(async move {
                        let got = rx
                            .wait_for(|w| w.as_ref().is_some_and(|w| w.version >= version))
                            .await
                            .is_ok();
                        (got, Instant::now())
                    })
                })
                .collect();
            let start = Instant::now();
            publisher.publish(&weights).await?;
            let mut receipts = Vec::with_capacity(waits.len());
            for wait in waits {
                match tokio::time::timeout(STALL, wait).await {
                    Ok(Ok((true, at))) => receipts.push(at.duration_since(start).as_secs_f64()),
                    _ => {
                        return Err(WeightsBenchError::Stalled(format!(
                            "a subscriber did not receive version {version} within {STALL:?}"
                        )))
                    }
                }
            }
            Ok::<_, WeightsBenchError>(receipts)
        })?;
        if version > 1 {
            all.push(receipts.iter().copied().fold(0.0, f64::max));
            each.extend(receipts);
        }
    }
    drop(subs);
    server_rt.block_on(server.shutdown())?;
    Ok(WeightsBenchRow {
        bytes: payloads[0].len(),
        subscribers,
        publications,
        median_each_s: median(&mut each),
        median_all_s: median(&mut all.clone()),
        max_all_s: all.iter().copied().fold(0.0, f64::max),
    })
}

fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let mid = values.len() / 2;
    if values.len() % 2 == 1 {
        values[mid]
    } else {
        (values[mid - 1] + values[mid]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }

    #[test]
    fn a_tiny_case_measures_every_receipt() {
        let config = WeightsBenchConfig {
            sizes: vec![10_000],
            subscribers: vec![2],
            publications: 3,
        };
        let rows = run(&config).unwrap();
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!((r.subscribers, r.publications), (2, 3));
        assert!(r.bytes >= 10_000, "payload is at least the asked size");
        assert!(r.median_each_s <= r.max_all_s && r.median_all_s <= r.max_all_s);
    }
}
