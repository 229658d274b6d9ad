//! Throughput of the lower replay for cleaning_car dims (N 6, V 18), 3M slots, 20 streams.
//! A measurement, not a check: run with
//! `cargo test -p skild-core --release --test replay_throughput -- --ignored --nocapture`.

mod replay_support;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use replay_support::*;
use std::time::Instant;

#[test]
#[ignore = "measurement; prints figures"]
fn ingest_and_sample_rates_for_cleaning_car() {
    let mut st = store(3_000_000, 20);
    // 20 envs × 25 steps per batch, as an actor with 20 envs would ship them.
    let batches: Vec<_> = (0..8u32)
        .map(|k| {
            batch_of(
                1,
                &(0..20u16)
                    .flat_map(|e| stream(e, k * 25, 25, 20, 300, e as u64))
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    let start = Instant::now();
    let mut n = 0;
    while n < 3_000_000 {
        n += st
            .ingest(&batches[(n / 500) % batches.len()])
            .unwrap()
            .len();
    }
    let ingest = n as f64 / start.elapsed().as_secs_f64();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let reps = 300;
    let t = Instant::now();
    for _ in 0..reps {
        let d = st.sample_dynamics(128, &mut rng).unwrap();
        st.update_dynamics_priorities(&d.sampled, &vec![vec![0.1; 18]; 128])
            .unwrap();
    }
    let dynamics = reps as f64 / t.elapsed().as_secs_f64();
    let (mut sample_s, mut update_s) = (0.0, 0.0);
    for k in 0..reps {
        let t = Instant::now();
        let b = st.sample_policy(k % 6, 64, &mut rng).unwrap();
        sample_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        st.update_policy_priorities(k % 6, &b.sampled, &[0.3; 64])
            .unwrap();
        update_s += t.elapsed().as_secs_f64();
    }
    let policy = reps as f64 / (sample_s + update_s);
    let per_batch_ms = |s: f64| 1e3 * s / reps as f64;
    println!(
        "policy: sample {:.2} ms + PSER update {:.2} ms per batch",
        per_batch_ms(sample_s),
        per_batch_ms(update_s)
    );
    let t = Instant::now();
    for _ in 0..reps {
        st.sample_uniform(128, true, &mut rng).unwrap();
    }
    let uniform = reps as f64 / t.elapsed().as_secs_f64();
    println!("ingest: {ingest:.0} transitions/s (batches of 500)");
    println!("dynamics sample 128 + priority update: {dynamics:.0} batches/s");
    println!("policy sample 64 (HER + n-step) + PSER update: {policy:.0} batches/s");
    println!("uniform sample 128 (reached filter): {uniform:.0} batches/s");
    println!(
        "bytes per stored transition: {} columns + {:.1} priorities; total for 3M slots {:.1} MB",
        st.bytes_per_transition(),
        st.priority_bytes_per_slot(),
        st.total_bytes() as f64 / 1e6
    );
}
