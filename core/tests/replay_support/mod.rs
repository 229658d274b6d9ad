//! Shared builders of the replay tests: cleaning_car transitions with controlled skill
//! segments, flags, counters and graphs.
#![allow(dead_code)]

use skild_core::replay::{LowerReplay, ReplaySettings};
use skild_core::transition::{
    BatchDims, Skill, TransitionBatch, TransitionFlags, TransitionRecord,
};
use skild_envs::{spec_of, EnvSpec, Graph, MAX_TASKS};

/// The cleaning_car spec (N 6, V 18, 3 tasks).
pub fn cleaning_car() -> &'static EnvSpec {
    spec_of("cleaning_car").expect("cleaning_car is registered")
}

/// An empty cleaning_car store with reference settings.
pub fn store(capacity: usize, max_streams: usize) -> LowerReplay {
    LowerReplay::new(
        cleaning_car(),
        ReplaySettings::reference(capacity, max_streams),
    )
    .expect("valid settings")
}

/// One env step as the tests describe it.
#[derive(Debug, Clone)]
pub struct Step {
    pub env: u16,
    pub t: u32,
    pub skill: Skill,
    pub graph: Vec<u32>,
    pub flags: TransitionFlags,
    pub counter_before: u8,
    pub counter_after: u8,
}

/// Observation values derived from `t` (always inside the cleaning_car cardinalities).
pub fn obs_of(t: u32, shift: u32) -> Vec<u8> {
    cleaning_car()
        .var_cardinalities()
        .iter()
        .enumerate()
        .map(|(v, &c)| ((t + shift + v as u32) % c as u32) as u8)
        .collect()
}

/// A batch of `steps` from `actor`.
pub fn batch_of(actor: u32, steps: &[Step]) -> TransitionBatch {
    let spec = cleaning_car();
    let mut b = TransitionBatch::new(actor, BatchDims::of(spec));
    for s in steps {
        let (obs, next) = (obs_of(s.t, 0), obs_of(s.t, 1));
        let mut graph = Graph::empty(6);
        for (i, &r) in s.graph.iter().enumerate() {
            graph.set_row(i, r);
        }
        let mut rewards = [0.0; MAX_TASKS];
        rewards[0] = s.t as f32 * 0.5;
        rewards[2] = -(s.env as f32);
        let rec = TransitionRecord {
            env: s.env,
            obs: &obs,
            next_obs: &next,
            action: (s.t % 7) as u16,
            skill: s.skill,
            counter_before: s.counter_before,
            counter_after: s.counter_after,
            graph,
            true_graph: Graph::identity(6),
            rewards,
            task_success: (s.t % 2) as u8,
            flags: s.flags,
            episode: s.env as u32 * 1000,
            step: s.t,
        };
        b.push(&rec).expect("lengths match the dims");
    }
    b
}

/// Deterministic pseudo-random u32 stream (splitmix).
pub fn mix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `len` steps of env `env` starting at step `t0`: skills of length `skill_len` (lower done at
/// the last step), factor cycling with the segment, graph rows drawn from a few patterns so
/// counts pass the validity threshold; an env termination every `episode_len` steps; sticky
/// counters computed from the rows.
pub fn stream(
    env: u16,
    t0: u32,
    len: u32,
    skill_len: u32,
    episode_len: u32,
    salt: u64,
) -> Vec<Step> {
    let mut out = Vec::new();
    let mut counter = 0u8;
    let mut skill = Skill::default();
    let mut in_skill = 0;
    for t in t0..t0 + len {
        if in_skill == 0 {
            let r = mix(salt ^ ((t as u64) << 8) ^ env as u64);
            let factor = (r % 6) as u8;
            let parents = [
                1u32 << factor,
                (1 << factor) | 0b100_0000,
                (1 << factor) | 1,
            ][(r >> 8) as usize % 3];
            skill = Skill {
                factor,
                parents,
                z: ((r >> 16) % 4) as u8,
            };
            counter = 0;
        }
        let r = mix(salt.wrapping_mul(31) ^ ((t as u64) << 20) ^ env as u64);
        let graph: Vec<u32> = (0..6)
            .map(|i| [1u32 << i, (1 << i) | 0b100_0000, (1 << i) | 1][(r >> (3 * i)) as usize % 3])
            .collect();
        let reached = graph[skill.factor as usize] == skill.parents;
        let before = counter;
        counter = (counter + reached as u8).min(1);
        in_skill += 1;
        let terminated = (t + 1) % episode_len == 0;
        let skill_done = in_skill == skill_len || terminated;
        if skill_done {
            in_skill = 0;
        }
        out.push(Step {
            env,
            t,
            skill,
            graph,
            flags: TransitionFlags {
                terminated,
                truncated: false,
                skill_done,
                option_resample: in_skill == 1,
            },
            counter_before: before,
            counter_after: counter,
        });
    }
    out
}
