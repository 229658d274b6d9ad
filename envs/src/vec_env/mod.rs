//! B envs stepped together into flat structure-of-arrays buffers: what an actor steps
//! (`shared/design.md`: "VecEnv.step(actions) → batch of transitions"; episodes end only by
//! truncation, `shared/spec/envs.md` §0.1).
//!
//! # Observations around an episode end
//! After [`VecEnv::step`]:
//! - [`VecEnv::prev_obs`] `(batch, vars)`: where the step started (s of the transition),
//! - [`VecEnv::next_obs`] `(batch, vars)`: what the step produced (s′), which for an env whose
//!   episode just ended (see [`VecEnv::done`]) is the *terminal* observation,
//! - [`VecEnv::obs`] `(batch, vars)`: where the next step starts: s′, or for a finished env the
//!   first observation of its new episode (it was reset inside `step`).
//!
//! So a transition is always `(prev_obs, action, next_obs, rewards, graphs)`, and nothing is lost
//! at an auto-reset. Observations are compact (one `u8` per variable, [`FactoredEnv::observe`]);
//! [`one_hot_batch`] turns them into the reference's flat one-hot vectors.
//!
//! Stepping allocates nothing: every buffer is sized at construction.

mod any;

pub use any::AnyVecEnv;

use crate::env::{EnvError, FactoredEnv, MAX_TASKS};
use crate::graph::Graph;
use crate::spec::EnvSpec;

/// An episode that ended during the last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinishedEpisode {
    /// Index of the env in the batch.
    pub env: usize,
    /// Sum of rewards per task (first `spec.tasks.len()` entries used).
    pub returns: [f32; MAX_TASKS],
    /// Steps in the episode.
    pub length: u32,
    /// Per task (first `spec.tasks.len()` entries used): did its `success` hold at any step of
    /// the episode (spec §6.1)? Runs on a task other than the env's first read their entry.
    pub success: [bool; MAX_TASKS],
}

/// B copies of one env type with flat per-batch buffers.
#[derive(Debug, Clone)]
pub struct VecEnv<E: FactoredEnv + Clone> {
    envs: Vec<E>,
    spec: &'static EnvSpec,
    seed: u64,
    /// Episodes started so far per env (the reset seed stream index).
    episodes: Vec<u64>,
    num_vars: usize,
    num_tasks: usize,
    /// (batch, vars)
    obs: Vec<u8>,
    /// (batch, vars)
    prev_obs: Vec<u8>,
    /// (batch, vars)
    next_obs: Vec<u8>,
    /// (batch, tasks)
    rewards: Vec<f32>,
    /// (batch, tasks)
    success: Vec<bool>,
    /// (batch)
    terminated: Vec<bool>,
    /// (batch)
    truncated: Vec<bool>,
    /// (batch)
    graphs: Vec<Graph>,
    /// (batch, tasks): returns of the running episodes.
    running_returns: Vec<f32>,
    /// (batch, tasks): has the task succeeded at some step of the running episode?
    running_success: Vec<bool>,
    /// Episodes that ended in the last step (capacity batch).
    finished: Vec<FinishedEpisode>,
}

/// Reset seed of env `k`'s `n`-th episode: a SplitMix64 hash of (seed, k, n), so every env has
/// its own stream and the batch is deterministic given `seed`.
pub fn episode_seed(seed: u64, env: usize, episode: u64) -> u64 {
    fn mix(mut z: u64) -> u64 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    mix(mix(seed.wrapping_add(env as u64)) ^ episode)
}

impl<E: FactoredEnv + Clone> VecEnv<E> {
    /// `batch` clones of `prototype`, env k reset with [`episode_seed`]`(seed, k, 0)`.
    pub fn new(prototype: E, batch: usize, seed: u64) -> Self {
        let spec = prototype.spec();
        let (v, t) = (spec.num_vars(), spec.tasks.len());
        let mut venv = VecEnv {
            envs: vec![prototype; batch],
            spec,
            seed,
            episodes: vec![0; batch],
            num_vars: v,
            num_tasks: t,
            obs: vec![0; batch * v],
            prev_obs: vec![0; batch * v],
            next_obs: vec![0; batch * v],
            rewards: vec![0.0; batch * t],
            success: vec![false; batch * t],
            terminated: vec![false; batch],
            truncated: vec![false; batch],
            graphs: vec![Graph::identity(spec.num_factors()); batch],
            running_returns: vec![0.0; batch * t],
            running_success: vec![false; batch * t],
            finished: Vec::with_capacity(batch),
        };
        venv.reset_all(seed);
        venv
    }

    /// Restart every env with a new seed stream; clears all per-step buffers.
    pub fn reset_all(&mut self, seed: u64) {
        self.seed = seed;
        for k in 0..self.envs.len() {
            self.episodes[k] = 0;
            self.reset_env(k);
        }
        self.prev_obs.copy_from_slice(&self.obs);
        self.next_obs.copy_from_slice(&self.obs);
        self.rewards.fill(0.0);
        self.success.fill(false);
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.graphs.fill(Graph::identity(self.spec.num_factors()));
        self.finished.clear();
    }

    /// Reset seed of the episode env k is running now (what `record::record_episode` needs).
    pub fn current_episode_seed(&self, k: usize) -> u64 {
        episode_seed(self.seed, k, self.episodes[k].saturating_sub(1))
    }

    /// Episodes started so far per env (index of each env's next reset seed).
    pub fn episodes_started(&self) -> &[u64] {
        &self.episodes
    }

    /// Restart every env as if it had already started `episodes[k]` episodes of seed stream
    /// `seed`: env k resets with [`episode_seed`]`(seed, k, episodes[k])`. Resuming a run that
    /// stopped at an episode boundary this way continues the very same episode sequence.
    pub fn restart_at(&mut self, seed: u64, episodes: &[u64]) {
        assert_eq!(episodes.len(), self.envs.len(), "one episode count per env");
        self.reset_all(seed);
        self.episodes.copy_from_slice(episodes);
        for k in 0..self.envs.len() {
            self.reset_env(k);
        }
        self.prev_obs.copy_from_slice(&self.obs);
        self.next_obs.copy_from_slice(&self.obs);
    }

    /// Reset env k with its next seed and observe into `obs`.
    fn reset_env(&mut self, k: usize) {
        self.envs[k].reset(episode_seed(self.seed, k, self.episodes[k]));
        self.episodes[k] += 1;
        self.running_returns[k * self.num_tasks..(k + 1) * self.num_tasks].fill(0.0);
        self.running_success[k * self.num_tasks..(k + 1) * self.num_tasks].fill(false);
        let v = self.num_vars;
        self.envs[k].observe(&mut self.obs[k * v..(k + 1) * v]);
    }

    /// Step every env with its action (`actions.len() == batch`); finished envs are reset
    /// (see the module doc for which buffer holds what). An invalid action id is an error and
    /// then no env has been stepped.
    pub fn step(&mut self, actions: &[u32]) -> Result<(), EnvError> {
        self.step_inner(actions, None)
    }

    /// [`VecEnv::step`] for the envs whose `skip[k]` is false. A skipped env is not stepped:
    /// its observation stays, its rewards and flags are zero and its graph the identity (what
    /// gymnasium's next-step autoreset reports for an env that has just been reset).
    pub fn step_masked(&mut self, actions: &[u32], skip: &[bool]) -> Result<(), EnvError> {
        assert_eq!(skip.len(), self.envs.len(), "one skip flag per env");
        self.step_inner(actions, Some(skip))
    }

    fn step_inner(&mut self, actions: &[u32], skip: Option<&[bool]>) -> Result<(), EnvError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per env");
        let num_actions = self.spec.num_actions();
        if let Some(&a) = actions.iter().find(|&&a| a as usize >= num_actions) {
            return Err(EnvError::InvalidAction {
                env: self.spec.id,
                action: a as usize,
                num_actions,
            });
        }
        std::mem::swap(&mut self.obs, &mut self.prev_obs);
        self.finished.clear();
        let (v, t) = (self.num_vars, self.num_tasks);
        for (k, &action) in actions.iter().enumerate() {
            if skip.is_some_and(|skip| skip[k]) {
                self.skip_env(k);
                continue;
            }
            // Borrow the result instead of moving it out with `?` (saves a 200-byte copy).
            let result = self.envs[k].step(action as usize);
            let info = match &result {
                Ok(info) => info,
                Err(e) => return Err(e.clone()),
            };
            self.envs[k].observe(&mut self.next_obs[k * v..(k + 1) * v]);
            for (j, task) in info.tasks[..t].iter().enumerate() {
                self.rewards[k * t + j] = task.reward;
                self.success[k * t + j] = task.success;
                self.running_returns[k * t + j] += task.reward;
                self.running_success[k * t + j] |= task.success;
            }
            self.terminated[k] = info.terminated;
            self.truncated[k] = info.truncated;
            self.graphs[k] = info.graph;
            if info.terminated || info.truncated {
                let mut returns = [0.0; MAX_TASKS];
                returns[..t].copy_from_slice(&self.running_returns[k * t..(k + 1) * t]);
                let mut success = [false; MAX_TASKS];
                success[..t].copy_from_slice(&self.running_success[k * t..(k + 1) * t]);
                let length = self.envs[k].step_count();
                self.finished.push(FinishedEpisode {
                    env: k,
                    returns,
                    length,
                    success,
                });
            }
        }
        // One bulk copy s' → obs, then the reset observations of finished envs on top.
        self.obs.copy_from_slice(&self.next_obs);
        for i in 0..self.finished.len() {
            self.reset_env(self.finished[i].env);
        }
        Ok(())
    }

    /// A step of env k that leaves it where it is (see [`VecEnv::step_masked`]).
    fn skip_env(&mut self, k: usize) {
        let (v, t) = (self.num_vars, self.num_tasks);
        self.next_obs[k * v..(k + 1) * v].copy_from_slice(&self.prev_obs[k * v..(k + 1) * v]);
        self.rewards[k * t..(k + 1) * t].fill(0.0);
        self.success[k * t..(k + 1) * t].fill(false);
        self.terminated[k] = false;
        self.truncated[k] = false;
        self.graphs[k] = Graph::identity(self.spec.num_factors());
    }

    /// Restore env k to `state` (a trace's `initial_state`, [`FactoredEnv::get_state`]): its
    /// observation buffers hold the restored state and its running episode starts there.
    pub fn set_state(&mut self, k: usize, state: &serde_json::Value) -> Result<(), EnvError> {
        self.envs[k].set_state(state)?;
        let (v, t) = (self.num_vars, self.num_tasks);
        self.envs[k].observe(&mut self.obs[k * v..(k + 1) * v]);
        let row = k * v..(k + 1) * v;
        self.prev_obs[row.clone()].copy_from_slice(&self.obs[row.clone()]);
        self.next_obs[row.clone()].copy_from_slice(&self.obs[row]);
        self.running_returns[k * t..(k + 1) * t].fill(0.0);
        self.running_success[k * t..(k + 1) * t].fill(false);
        Ok(())
    }

    /// Results to use, in order, for the random draws of env k's next step (trace replay).
    pub fn force_draws(&mut self, k: usize, results: &[u8]) {
        self.envs[k].force_draws(results);
    }

    /// Static spec of the env type.
    pub fn spec(&self) -> &'static EnvSpec {
        self.spec
    }

    /// Number of envs B.
    pub fn batch(&self) -> usize {
        self.envs.len()
    }

    /// `(batch, vars)`: where the next step starts (reset observation for envs that just finished).
    pub fn obs(&self) -> &[u8] {
        &self.obs
    }

    /// `(batch, vars)`: where the last step started.
    pub fn prev_obs(&self) -> &[u8] {
        &self.prev_obs
    }

    /// `(batch, vars)`: what the last step produced (terminal observation for finished envs).
    pub fn next_obs(&self) -> &[u8] {
        &self.next_obs
    }

    /// `(batch, tasks)`: rewards of the last step.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// `(batch, tasks)`: `info["success"]` of the last step.
    pub fn success(&self) -> &[bool] {
        &self.success
    }

    /// `(batch)`: terminated flags of the last step (always false in these envs).
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// `(batch)`: truncated flags of the last step.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Did env k's episode end in the last step (terminated or truncated)?
    pub fn done(&self, k: usize) -> bool {
        self.terminated[k] || self.truncated[k]
    }

    /// `(batch)`: ground-truth factor graphs of the last step.
    pub fn graphs(&self) -> &[Graph] {
        &self.graphs
    }

    /// Episodes that ended in the last step, in env order.
    pub fn finished_episodes(&self) -> &[FinishedEpisode] {
        &self.finished
    }

    /// The envs themselves (e.g. to render one).
    pub fn envs(&self) -> &[E] {
        &self.envs
    }
}

/// Flat one-hot encoding of a batch of compact observations: `vars` `(batch, V)` → `out`
/// `(batch, D)` (gymnasium `flatten`, [`EnvSpec::one_hot_into`] per row).
pub fn one_hot_batch(spec: &EnvSpec, vars: &[u8], out: &mut [f32]) {
    let (v, d) = (spec.num_vars(), spec.flat_dim());
    assert_eq!(
        vars.len() * d,
        out.len() * v,
        "vars (batch, {v}) and out (batch, {d}) disagree on batch"
    );
    for (row, o) in vars.chunks_exact(v).zip(out.chunks_exact_mut(d)) {
        spec.one_hot_into(row, o);
    }
}
