//! Throughput of the learner update steps at the spec sizes (cleaning_car: N 6, hidden 512,
//! lower batch 64, discriminator batch 128), on a synthetic replay of varied skills and graphs.
//!
//! `cargo run --release -p skild-learner --example bench_updates -- [lower_calls] [disc_calls]`

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skild_core::algo::rewards::AdaptiveDiaynGate;
use skild_core::config::SkildConfig;
use skild_core::replay::{LowerReplay, ReplaySettings};
use skild_core::transition::{
    BatchDims, Skill, TransitionBatch, TransitionFlags, TransitionRecord,
};
use skild_envs::{spec_of, Graph, GraphRow, MAX_TASKS};
use skild_learner::updates::{DiscriminatorLearner, LowerLearner};

fn mix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let lower_calls = args.first().copied().unwrap_or(20);
    let disc_calls = args.get(1).copied().unwrap_or(200);
    let spec = spec_of("cleaning_car")?;
    let mut cfg = SkildConfig::default();
    cfg.env.id = "cleaning_car".into();
    cfg.replay.capacity = 100_000;
    let (n, streams, per_stream) = (spec.num_factors(), 20u16, 2_000u32);
    let mut replay = LowerReplay::new(spec, ReplaySettings::from_config(&cfg, streams as usize))?;
    let cards = spec.var_cardinalities();
    let mut rows = Vec::new();
    for env in 0..streams {
        let mut b = TransitionBatch::new(1, BatchDims::of(spec));
        let (mut skill, mut counter, mut obs) = (Skill::default(), 0u8, vec![0u8; cards.len()]);
        for t in 0..per_stream {
            let r = mix(((env as u64) << 32) ^ t as u64);
            if t % 20 == 0 {
                let factor = (r % n as u64) as u8;
                skill = Skill {
                    factor,
                    parents: (1 << factor) | [0, 1 << n, 1][(r >> 8) as usize % 3],
                    z: ((r >> 16) % 4) as u8,
                };
                counter = 0;
            }
            let mut graph = Graph::empty(n);
            for i in 0..n {
                graph.set_row(
                    i,
                    (1 << i) | [0, 1 << n, 1][(r >> (20 + 2 * i)) as usize % 3],
                );
            }
            let next: Vec<u8> = cards
                .iter()
                .enumerate()
                .map(|(v, &c)| (mix(r ^ v as u64) % c as u64) as u8)
                .collect();
            let before = counter;
            counter =
                (counter + u8::from(graph.row(skill.factor as usize) == skill.parents)).min(1);
            b.push(&TransitionRecord {
                env,
                obs: &obs,
                next_obs: &next,
                action: (r % 7) as u16,
                skill,
                counter_before: before,
                counter_after: counter,
                graph,
                true_graph: Graph::identity(n),
                rewards: [0.0; MAX_TASKS],
                task_success: 0,
                flags: TransitionFlags {
                    skill_done: t % 20 == 19,
                    option_resample: t % 20 == 0,
                    ..TransitionFlags::default()
                },
                episode: 0,
                step: t,
            })?;
            obs = next;
        }
        replay.ingest(&b)?;
    }
    // Gate on for every row, so each lower call also runs the discriminator reward forward.
    let mut gate = AdaptiveDiaynGate::new(0.75, 200);
    for i in 0..n as u8 {
        for extra in [0, 1 << n, 1] {
            let row = GraphRow {
                factor: i,
                parents: (1 << i) | extra,
            };
            gate.record(row, true);
            rows.push(row);
        }
    }
    gate.update_schedules(&rows);

    let mut disc = DiscriminatorLearner::new(spec, &cfg, 0)?;
    let mut lower = LowerLearner::new(spec, &cfg, 0)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    lower.update(&mut replay, &disc, &gate, &mut rng)?; // warm-up
    let t0 = Instant::now();
    let mut loss = 0.0;
    for _ in 0..lower_calls {
        loss = lower.update(&mut replay, &disc, &gate, &mut rng)?.loss;
    }
    let lower_s = t0.elapsed().as_secs_f64() / lower_calls as f64;
    disc.update(&replay, &mut rng)?;
    let t0 = Instant::now();
    for _ in 0..disc_calls {
        disc.update(&replay, &mut rng)?;
    }
    let disc_s = t0.elapsed().as_secs_f64() / disc_calls as f64;
    println!(
        "lower update (N={n}, hidden 512, batch 64, all factors): {:.1} ms  = {:.2} calls/s = {:.1} factor-net steps/s  (last loss {loss:.3})",
        lower_s * 1e3,
        1.0 / lower_s,
        n as f64 / lower_s
    );
    println!(
        "discriminator update (batch 128, hidden 512): {:.2} ms = {:.1} updates/s",
        disc_s * 1e3,
        1.0 / disc_s
    );
    Ok(())
}
