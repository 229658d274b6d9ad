//! Steps per second of every env through `VecEnv` (random actions, resets and ground-truth
//! graphs included), next to a baseline that only draws the random actions, so the ratio
//! shows what the env itself costs. Run: `cargo bench -p skild-bench --bench env_step`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use skild_bench::env::FastRng;
use skild_envs::vec_env::AnyVecEnv;
use skild_envs::ENV_IDS;
use std::hint::black_box;

const BATCH: usize = 64;

fn env_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_step");
    group.throughput(Throughput::Elements(BATCH as u64));
    let mut actions = vec![0u32; BATCH];

    let mut rng = FastRng::new(1);
    group.bench_function("baseline_draw_actions", |b| {
        b.iter(|| {
            rng.fill_actions(&mut actions, 9);
            black_box(&actions);
        })
    });

    for id in ENV_IDS {
        // Envs whose types are not built yet are skipped.
        let Ok(mut venv) = AnyVecEnv::new(id, BATCH, 0) else {
            continue;
        };
        let num_actions = venv.spec().num_actions() as u32;
        let mut rng = FastRng::new(1);
        group.bench_function(id, |b| {
            b.iter(|| {
                rng.fill_actions(&mut actions, num_actions);
                venv.step(&actions).expect("valid actions");
                black_box(venv.obs());
            })
        });
    }
    group.finish();
}

criterion_group!(benches, env_step);
criterion_main!(benches);
