//! The vanilla PPO baseline of the downstream results: a flat PPO policy over primitive actions,
//! trained on the task reward from scratch (no skills), on the same env budget as SkiLD's task
//! phase. It reuses the masked-PPO learner of π_G with an all-valid mask over the A actions and
//! one record per env step.

use crate::evaluation::{round_seed, TestResult, EVAL_SEED_OFFSET};
use crate::run_dir::metrics;
use crate::run_dir::RunDirError;
use crate::run_dir::{
    Extra, MetricsWriter, OpenMode, Phase, ProgressSnapshot, ProgressView, RunDir, ShutdownSignal,
    TrainingState,
};
use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skild_actor::acting::sample_masked;
use skild_core::config::{ConfigError, SkildConfig};
use skild_core::updates::{UpdateError, UpperBatch, UpperLearner};
use skild_envs::vec_env::AnyVecEnv;
use skild_envs::{EnvError, EnvSpec};
use std::path::{Path, PathBuf};

/// Env steps per PPO rollout (all envs together).
pub const ROLLOUT_STEPS: usize = 2048;

/// The policy and PPO state in a baseline run's checkpoint. A checkpoint is written at every
/// test and at the end, so `skild eval task` can read a run that is still going.
pub const POLICY_FILE: &str = "ppo_baseline.safetensors";

/// What can stop a baseline run or its evaluation; the wrapped errors name their file, env or
/// setting.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    RunDir(#[from] RunDirError),
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Building or updating the PPO learner failed.
    #[error("baseline PPO: {0}")]
    Update(UpdateError),
    /// The policy's forward pass over a rollout's observations failed.
    #[error("baseline policy forward pass: {0}")]
    Forward(candle_core::Error),
    /// Saving or loading the policy file failed (`action`: saving, loading).
    #[error("{action} the baseline policy {path}: {error}")]
    PolicyFile {
        action: &'static str,
        path: PathBuf,
        error: UpdateError,
    },
}

/// What a baseline run reports.
#[derive(Debug, Clone)]
pub struct BaselineSummary {
    /// Env steps trained.
    pub env_steps: u64,
    /// PPO updates.
    pub updates: u64,
    /// Test success rate at the end.
    pub test_success: f64,
}

/// Train flat PPO on `cfg.env.task` for `cfg.train.env_steps` env steps in `run_dir`.
pub fn run_ppo_baseline(
    cfg: &SkildConfig,
    run_dir: &Path,
    command_line: Vec<String>,
    shutdown: &ShutdownSignal,
) -> Result<BaselineSummary, BaselineError> {
    cfg.validate()?;
    let run = RunDir::open(run_dir, cfg, OpenMode::default(), command_line)?;
    let mut metrics_out = run.metrics_writer()?;
    let (spec, task, mut ppo) = fresh_policy(cfg)?;
    let mask = vec![true; spec.num_actions()];
    let e = cfg.env.num_envs;
    let mut envs = AnyVecEnv::new(&cfg.env.id, e, cfg.train.seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.train.seed ^ 0xBA5E);
    let (d, v, t) = (spec.flat_dim(), spec.num_vars(), spec.tasks.len());
    let mut flat = vec![0f32; e * d];
    let mut env_steps = 0u64;
    let mut updates = 0u64;
    let mut next_test = cfg.train.test_every_env_steps;
    let mut test_success = 0.0;
    // A bar on a terminal, an info line every 30 s otherwise.
    let mut progress = ProgressView::auto(cfg.train.env_steps);
    while env_steps < cfg.train.env_steps && !shutdown.is_requested() {
        let mut batch = UpperBatch::default();
        // Per env stream, then concatenated: GAE runs along each stream.
        let mut streams: Vec<UpperBatch> = (0..e).map(|_| UpperBatch::default()).collect();
        let (mut ep_return, mut ep_success, mut episodes) = (0f64, 0usize, 0usize);
        for _ in 0..ROLLOUT_STEPS.div_ceil(e) {
            one_hot(spec, envs.obs(), &mut flat);
            let actions = act(&ppo, &flat, e, &mask, &mut rng)?;
            envs.step(&actions)?;
            for k in 0..e {
                let s = &mut streams[k];
                s.obs.extend_from_slice(&flat[k * d..(k + 1) * d]);
                let mut next = vec![0f32; d];
                spec.one_hot_into(&envs.next_obs()[k * v..(k + 1) * v], &mut next);
                s.obs_next.extend_from_slice(&next);
                s.actions.push(actions[k]);
                s.rewards.push(envs.rewards()[k * t + task] as f64);
                s.terminated.push(envs.terminated()[k]);
                s.truncated.push(envs.truncated()[k]);
                s.stream_end.push(false);
            }
            for ep in envs.finished_episodes() {
                episodes += 1;
                ep_return += ep.returns[task] as f64;
                ep_success += usize::from(ep.success[task]);
            }
            env_steps += e as u64;
        }
        for mut s in streams {
            if let Some(last) = s.stream_end.last_mut() {
                *last = true;
            }
            append(&mut batch, s);
        }
        let stats = ppo
            .update(&batch, &mask, &mut rng)
            .map_err(BaselineError::Update)?;
        updates += 1;
        let mut scalars = vec![
            (metrics::LOSS_PPO_POLICY, stats.clip_loss),
            (metrics::LOSS_PPO_VALUE, stats.vf_loss),
            (metrics::LOSS_PPO_ENTROPY, stats.entropy),
        ];
        if episodes > 0 {
            scalars.push((metrics::EPISODIC_RETURN, ep_return / episodes as f64));
            scalars.push((metrics::TRAIN_SUCCESS, ep_success as f64 / episodes as f64));
        }
        metrics_out.scalars(env_steps, &scalars)?;
        if env_steps >= next_test || env_steps >= cfg.train.env_steps {
            next_test += cfg.train.test_every_env_steps.max(1);
            test_success = test(cfg, spec, &ppo, &mask, task, &mut metrics_out, env_steps)?;
            save_policy(&ppo, &run, cfg, env_steps, updates)?;
        }
        progress.update(&ProgressSnapshot {
            env_steps: env_steps.min(cfg.train.env_steps),
            updates,
            phase: Phase::Task,
            graph_coverage: None,
            last_loss: Some((metrics::TEST_SUCCESS.into(), test_success)),
        });
    }
    progress.finish(&format!(
        "baseline ppo: {env_steps} env steps, {updates} PPO updates, test success {test_success:.3}"
    ));
    // The last full iteration tested and saved; only a Ctrl-C can leave later updates unsaved.
    if shutdown.is_requested() {
        save_policy(&ppo, &run, cfg, env_steps, updates)?;
    }
    Ok(BaselineSummary {
        env_steps,
        updates,
        test_success,
    })
}

/// The env's spec, the task's index and a fresh seeded flat policy over its primitive actions.
fn fresh_policy(
    cfg: &SkildConfig,
) -> Result<(&'static EnvSpec, usize, UpperLearner), BaselineError> {
    let spec = skild_envs::spec_of(&cfg.env.id)?;
    let task = crate::round::task_index(cfg);
    let ppo = UpperLearner::new(
        spec.flat_dim(),
        spec.num_actions(),
        cfg,
        true,
        cfg.train.seed,
    )
    .map_err(BaselineError::Update)?;
    Ok((spec, task, ppo))
}

fn append(into: &mut UpperBatch, s: UpperBatch) {
    into.obs.extend(s.obs);
    into.obs_next.extend(s.obs_next);
    into.actions.extend(s.actions);
    into.rewards.extend(s.rewards);
    into.terminated.extend(s.terminated);
    into.truncated.extend(s.truncated);
    into.stream_end.extend(s.stream_end);
}

fn one_hot(spec: &EnvSpec, obs: &[u8], out: &mut [f32]) {
    let (v, d) = (spec.num_vars(), spec.flat_dim());
    for k in 0..obs.len() / v {
        spec.one_hot_into(&obs[k * v..(k + 1) * v], &mut out[k * d..(k + 1) * d]);
    }
}

fn act(
    ppo: &UpperLearner,
    flat: &[f32],
    e: usize,
    mask: &[bool],
    rng: &mut ChaCha8Rng,
) -> Result<Vec<u32>, BaselineError> {
    let logits = Tensor::from_slice(flat, (e, flat.len() / e), &Device::Cpu)
        .and_then(|x| ppo.net().logits(&x))
        .and_then(|l| l.to_vec2::<f32>())
        .map_err(BaselineError::Forward)?;
    Ok(logits
        .iter()
        .map(|row| sample_masked(row, mask, false, rng) as u32)
        .collect())
}

/// Write the policy as a checkpoint of the run, in the checkpoint layout every run dir uses.
fn save_policy(
    ppo: &UpperLearner,
    run: &RunDir,
    cfg: &SkildConfig,
    env_steps: u64,
    updates: u64,
) -> Result<(), BaselineError> {
    let staged = run.root().join(".policy-stage.safetensors");
    ppo.save(&staged)
        .map_err(|error| BaselineError::PolicyFile {
            action: "saving",
            path: staged.clone(),
            error,
        })?;
    let state = TrainingState {
        env_step: env_steps,
        counters: [("ppo_updates".to_string(), updates)].into(),
    };
    let source = staged.clone();
    let policy = Extra::streamed(POLICY_FILE, move |w| {
        std::io::copy(&mut std::fs::File::open(&source)?, w).map(|_| ())
    });
    run.checkpoints().save(&state, vec![policy], cfg)?;
    std::fs::remove_file(&staged).ok();
    Ok(())
}

/// Test episodes (sampling policy, seed + 10000): success at any step of the task.
fn test(
    cfg: &SkildConfig,
    spec: &EnvSpec,
    ppo: &UpperLearner,
    mask: &[bool],
    task: usize,
    out: &mut MetricsWriter,
    step: u64,
) -> Result<f64, BaselineError> {
    let e = cfg.env.test_episodes.max(1);
    let mut envs = AnyVecEnv::new(&cfg.env.id, e, cfg.train.seed + EVAL_SEED_OFFSET)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.train.seed + EVAL_SEED_OFFSET);
    let (successes, ret) = play_round(spec, ppo, mask, task, &mut envs, &mut rng, |_, _| {})?;
    let rate = successes as f64 / e as f64;
    out.scalars(
        step,
        &[
            (metrics::TEST_SUCCESS, rate),
            (metrics::TEST_EPISODIC_RETURN, ret / e as f64),
        ],
    )?;
    Ok(rate)
}

/// Every env of `envs` plays one episode (the horizon) with the sampling policy: the episodes
/// that reached the task's success at any step, and the summed task return. `on_step` sees
/// the envs and the actions after every step.
fn play_round(
    spec: &EnvSpec,
    ppo: &UpperLearner,
    mask: &[bool],
    task: usize,
    envs: &mut AnyVecEnv,
    rng: &mut ChaCha8Rng,
    mut on_step: impl FnMut(&AnyVecEnv, &[u32]),
) -> Result<(usize, f64), BaselineError> {
    let e = envs.batch();
    let mut flat = vec![0f32; e * spec.flat_dim()];
    let t = spec.tasks.len();
    let mut success = vec![false; e];
    let mut ret = 0f64;
    for _ in 0..spec.horizon {
        one_hot(spec, envs.obs(), &mut flat);
        let actions = act(ppo, &flat, e, mask, rng)?;
        envs.step(&actions)?;
        for (k, ok) in success.iter_mut().enumerate() {
            *ok |= envs.success()[k * t + task];
            ret += envs.rewards()[k * t + task] as f64;
        }
        on_step(envs, &actions);
    }
    Ok((success.iter().filter(|s| **s).count(), ret))
}

/// `skild eval task` on a baseline run dir (`cfg` is its `config.toml`): `episodes` episodes
/// of its saved policy, in rounds of `env.num_envs` envs seeded as
/// [`crate::evaluation::run_episodes`] seeds its rounds, so a baseline and a SkiLD task policy
/// meet the same start states. `seed` defaults to the run's seed + 10000. There are no
/// skills, so the result has no reached rows.
pub fn evaluate_baseline(
    cfg: &SkildConfig,
    checkpoint: &Path,
    episodes: usize,
    seed: Option<u64>,
    mut on_step: impl FnMut(&AnyVecEnv, &[u32]),
) -> Result<TestResult, BaselineError> {
    let (spec, task, mut ppo) = fresh_policy(cfg)?;
    let path = checkpoint.join(POLICY_FILE);
    ppo.load(&path).map_err(|error| BaselineError::PolicyFile {
        action: "loading",
        path,
        error,
    })?;
    let mask = vec![true; spec.num_actions()];
    let seed = seed.unwrap_or(cfg.train.seed + EVAL_SEED_OFFSET);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut done, mut successes, mut ret) = (0usize, 0usize, 0f64);
    let mut round = 0u64;
    while done < episodes {
        let e = (episodes - done).min(cfg.env.num_envs.max(1));
        let mut envs = AnyVecEnv::new(&cfg.env.id, e, round_seed(seed, round))?;
        let (s, r) = play_round(spec, &ppo, &mask, task, &mut envs, &mut rng, &mut on_step)?;
        (done, successes, ret, round) = (done + e, successes + s, ret + r, round + 1);
    }
    let n = done.max(1) as f64;
    Ok(TestResult {
        episodes: done,
        success: successes as f64 / n,
        mean_return: ret / n,
        ..TestResult::default()
    })
}
