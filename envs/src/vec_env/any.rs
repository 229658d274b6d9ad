//! [`AnyVecEnv`]: a [`VecEnv`] of any of the project's envs, chosen by env id at run time
//! (CLI `--env`, configs), with static dispatch inside each arm.

use super::{FinishedEpisode, VecEnv};
use crate::env::{EnvError, FactoredEnv};
use crate::graph::Graph;
use crate::minecraft2d::Minecraft2d;
use crate::mini_behavior::{CleaningCar, InstallingPrinter, Thawing};
use crate::registry::ENV_IDS;
use crate::render::RenderGrid;
use crate::spec::EnvSpec;

/// A batch of one env type, by id.
#[derive(Debug, Clone)]
pub enum AnyVecEnv {
    /// `installing_printer`.
    InstallingPrinter(VecEnv<InstallingPrinter>),
    /// `thawing`.
    Thawing(VecEnv<Thawing>),
    /// `cleaning_car`.
    CleaningCar(VecEnv<CleaningCar>),
    /// `minecraft2d`.
    Minecraft2d(VecEnv<Minecraft2d>),
}

/// Run `$body` with `$v` bound to the inner [`VecEnv`], whatever its env type.
macro_rules! each {
    ($self:expr, $v:ident => $body:expr) => {
        match $self {
            AnyVecEnv::InstallingPrinter($v) => $body,
            AnyVecEnv::Thawing($v) => $body,
            AnyVecEnv::CleaningCar($v) => $body,
            AnyVecEnv::Minecraft2d($v) => $body,
        }
    };
}

impl AnyVecEnv {
    /// `batch` envs of type `id`, seeded as [`VecEnv::new`] does.
    pub fn new(id: &str, batch: usize, seed: u64) -> Result<Self, EnvError> {
        Ok(match id {
            "installing_printer" => {
                AnyVecEnv::InstallingPrinter(VecEnv::new(InstallingPrinter::new(seed), batch, seed))
            }
            "thawing" => AnyVecEnv::Thawing(VecEnv::new(Thawing::new(seed), batch, seed)),
            "cleaning_car" => {
                AnyVecEnv::CleaningCar(VecEnv::new(CleaningCar::new(seed), batch, seed))
            }
            "minecraft2d" => {
                AnyVecEnv::Minecraft2d(VecEnv::new(Minecraft2d::new(seed), batch, seed))
            }
            _ => {
                return Err(EnvError::UnknownEnv {
                    name: id.to_string(),
                    known: ENV_IDS.to_vec(),
                })
            }
        })
    }

    /// See [`VecEnv::step`].
    pub fn step(&mut self, actions: &[u32]) -> Result<(), EnvError> {
        each!(self, v => v.step(actions))
    }

    /// See [`VecEnv::step_masked`].
    pub fn step_masked(&mut self, actions: &[u32], skip: &[bool]) -> Result<(), EnvError> {
        each!(self, v => v.step_masked(actions, skip))
    }

    /// See [`VecEnv::set_state`].
    pub fn set_state(&mut self, k: usize, state: &serde_json::Value) -> Result<(), EnvError> {
        each!(self, v => v.set_state(k, state))
    }

    /// See [`VecEnv::force_draws`].
    pub fn force_draws(&mut self, k: usize, results: &[u8]) {
        each!(self, v => v.force_draws(k, results))
    }

    /// See [`VecEnv::current_episode_seed`].
    pub fn current_episode_seed(&self, k: usize) -> u64 {
        each!(self, v => v.current_episode_seed(k))
    }

    /// See [`VecEnv::episodes_started`].
    pub fn episodes_started(&self) -> &[u64] {
        each!(self, v => v.episodes_started())
    }

    /// See [`VecEnv::restart_at`].
    pub fn restart_at(&mut self, seed: u64, episodes: &[u64]) {
        each!(self, v => v.restart_at(seed, episodes))
    }

    /// See [`VecEnv::reset_all`].
    pub fn reset_all(&mut self, seed: u64) {
        each!(self, v => v.reset_all(seed))
    }

    /// Static spec of the env type.
    pub fn spec(&self) -> &'static EnvSpec {
        each!(self, v => v.spec())
    }

    /// Number of envs B.
    pub fn batch(&self) -> usize {
        each!(self, v => v.batch())
    }

    /// `(batch, vars)`: where the next step starts.
    pub fn obs(&self) -> &[u8] {
        each!(self, v => v.obs())
    }

    /// `(batch, vars)`: where the last step started.
    pub fn prev_obs(&self) -> &[u8] {
        each!(self, v => v.prev_obs())
    }

    /// `(batch, vars)`: what the last step produced (terminal observation for finished envs).
    pub fn next_obs(&self) -> &[u8] {
        each!(self, v => v.next_obs())
    }

    /// `(batch, tasks)`: rewards of the last step.
    pub fn rewards(&self) -> &[f32] {
        each!(self, v => v.rewards())
    }

    /// `(batch, tasks)`: success flags of the last step.
    pub fn success(&self) -> &[bool] {
        each!(self, v => v.success())
    }

    /// `(batch)`: terminated flags of the last step.
    pub fn terminated(&self) -> &[bool] {
        each!(self, v => v.terminated())
    }

    /// `(batch)`: truncated flags of the last step.
    pub fn truncated(&self) -> &[bool] {
        each!(self, v => v.truncated())
    }

    /// Did env k's episode end in the last step?
    pub fn done(&self, k: usize) -> bool {
        each!(self, v => v.done(k))
    }

    /// `(batch)`: ground-truth factor graphs of the last step.
    pub fn graphs(&self) -> &[Graph] {
        each!(self, v => v.graphs())
    }

    /// Episodes that ended in the last step.
    pub fn finished_episodes(&self) -> &[FinishedEpisode] {
        each!(self, v => v.finished_episodes())
    }

    /// Picture of env k's current state.
    pub fn render(&self, k: usize) -> RenderGrid {
        each!(self, v => v.envs()[k].render())
    }

    /// Full state of env k (trace `initial_state` JSON form).
    pub fn get_state(&self, k: usize) -> serde_json::Value {
        each!(self, v => v.envs()[k].get_state())
    }
}
