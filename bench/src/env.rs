//! Env throughput: step a [`AnyVecEnv`] with uniformly random actions for a while and count
//! steps (used by `skild env bench`). Single thread; resets and ground-truth graphs included.

use skild_envs::vec_env::AnyVecEnv;
use skild_envs::EnvError;
use std::time::Instant;

/// Result of [`bench_env`].
#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    /// Env id.
    pub env: String,
    /// Number of envs stepped together.
    pub batch: usize,
    /// Env steps taken (batch × `VecEnv::step` calls).
    pub steps: u64,
    /// Episodes that ended (and were reset) during the run.
    pub episodes: u64,
    /// Wall-clock seconds spent.
    pub seconds: f64,
    /// `steps / seconds`.
    pub steps_per_sec: f64,
}

/// SplitMix64: a fast seeded generator for random actions (quality is ample for benchmarking).
#[derive(Debug, Clone)]
pub struct FastRng(u64);

impl FastRng {
    /// Generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        FastRng(seed)
    }

    /// Next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (multiply-shift; bias negligible for small n).
    #[inline]
    pub fn below(&mut self, n: u32) -> u32 {
        (((self.next_u64() >> 32) * n as u64) >> 32) as u32
    }

    /// Fill `out` with uniform actions in `0..num_actions`.
    pub fn fill_actions(&mut self, out: &mut [u32], num_actions: u32) {
        for a in out {
            *a = self.below(num_actions);
        }
    }
}

/// Step `batch` envs of type `id` with random actions for about `seconds` (at least one step).
pub fn bench_env(id: &str, batch: usize, seconds: f64, seed: u64) -> Result<BenchReport, EnvError> {
    let mut venv = AnyVecEnv::new(id, batch, seed)?;
    let num_actions = venv.spec().num_actions() as u32;
    let mut rng = FastRng::new(seed ^ 0xA5A5_A5A5);
    let mut actions = vec![0u32; batch];
    let (mut calls, mut episodes) = (0u64, 0u64);
    let start = Instant::now();
    loop {
        // Check the clock every 64 calls so timing costs nothing measurable.
        for _ in 0..64 {
            rng.fill_actions(&mut actions, num_actions);
            venv.step(&actions)?;
            episodes += venv.finished_episodes().len() as u64;
            calls += 1;
        }
        if start.elapsed().as_secs_f64() >= seconds {
            break;
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let steps = calls * batch as u64;
    Ok(BenchReport {
        env: id.to_string(),
        batch,
        steps,
        episodes,
        seconds: elapsed,
        steps_per_sec: steps as f64 / elapsed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_counts_steps_and_episodes() {
        let r = bench_env("minecraft2d", 4, 0.0, 1).unwrap();
        assert_eq!(r.steps, 64 * 4);
        assert_eq!(r.episodes, 0, "64 steps < horizon 500");
        assert!(r.steps_per_sec > 0.0);
        assert!(matches!(
            bench_env("nethack", 1, 0.0, 1),
            Err(EnvError::UnknownEnv { .. })
        ));
    }

    #[test]
    fn actions_are_in_range_and_seeded() {
        let (mut a, mut b) = (FastRng::new(3), FastRng::new(3));
        let mut seen = [false; 9];
        for _ in 0..1000 {
            let x = a.below(9);
            assert_eq!(x, b.below(9));
            seen[x as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
}
