//! Throughput of the lower replay at Cleaning Car's dimensions (N 6, V 18) with 3M slots over
//! 20 env streams, filled before timing: ingest of 500-transition batches, the dynamics sample
//! with its PER update, a factor's policy sample (HER + n-step) with its PSER update, and the
//! uniform sample of reached transitions. Run: `cargo bench -p skild-bench --bench replay`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skild_core::replay::synthetic::{self, DataShape};
use skild_core::replay::{LowerReplay, ReplaySettings};
use skild_core::transition::TransitionBatch;
use skild_envs::spec_of;
use std::hint::black_box;

const CAPACITY: usize = 3_000_000;
const STREAMS: u16 = 20;
const BATCH_LEN: u32 = 500;

fn replay(c: &mut Criterion) {
    let spec = spec_of("cleaning_car").expect("cleaning_car is registered");
    let shape = DataShape {
        skill_len: 20,
        ..DataShape::default()
    };
    let batches: Vec<TransitionBatch> = (0..STREAMS)
        .map(|env| synthetic::batch(spec, env, BATCH_LEN, shape, env as u64))
        .collect();
    let mut store = LowerReplay::new(spec, ReplaySettings::reference(CAPACITY, STREAMS as usize))
        .expect("valid settings");
    for k in 0..CAPACITY / BATCH_LEN as usize {
        store
            .ingest(&batches[k % batches.len()])
            .expect("synthetic batches fit the store");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut group = c.benchmark_group("replay");

    group.throughput(Throughput::Elements(BATCH_LEN as u64));
    let mut next = 0;
    group.bench_function("ingest_500", |b| {
        b.iter(|| {
            next = (next + 1) % batches.len();
            black_box(store.ingest(&batches[next]).expect("ingest"));
        })
    });

    group.throughput(Throughput::Elements(128));
    let errors = vec![vec![0.1f32; spec.num_vars()]; 128];
    group.bench_function("dynamics_sample_128_and_per_update", |b| {
        b.iter(|| {
            let d = store.sample_dynamics(128, &mut rng).expect("sample");
            store
                .update_dynamics_priorities(&d.sampled, &errors)
                .expect("priorities");
        })
    });

    group.throughput(Throughput::Elements(64));
    let (mut factor, td) = (0, [0.3f32; 64]);
    group.bench_function("policy_sample_64_her_nstep_and_pser_update", |b| {
        b.iter(|| {
            factor = (factor + 1) % spec.num_factors();
            let p = store.sample_policy(factor, 64, &mut rng).expect("sample");
            store
                .update_policy_priorities(factor, &p.sampled, &td)
                .expect("priorities");
        })
    });

    group.throughput(Throughput::Elements(128));
    group.bench_function("uniform_sample_128_reached", |b| {
        b.iter(|| black_box(store.sample_uniform(128, true, &mut rng).expect("sample")))
    });
    group.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
