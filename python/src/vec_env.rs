//! [`NativeVecEnv`]: an `AnyVecEnv` stepped from Python. Actions come in as an int64 numpy
//! array; observations (flat one-hot, float32), rewards, flags and ground-truth graphs go out
//! as numpy arrays built from Rust buffers without a copy. Stepping and encoding run with the
//! GIL released.

use crate::errors::{env_error, value_error};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1};
use pyo3::prelude::*;
use skild_envs::vec_env::{one_hot_batch, AnyVecEnv};
use skild_envs::EnvSpec;

/// The spec of an env as JSON: what the Python side builds its spaces and factor layout from.
pub fn spec_to_json(spec: &EnvSpec) -> serde_json::Value {
    let factors: Vec<_> = (0..spec.num_factors())
        .map(|i| {
            let f = spec.factors[i];
            let flat = spec.flat_range(i);
            serde_json::json!({
                "name": f.name,
                "nvec": f.nvec,
                "flat_start": flat.start,
                "flat_stop": flat.end,
            })
        })
        .collect();
    serde_json::json!({
        "id": spec.id,
        "factors": factors,
        "action_names": spec.action_names,
        "tasks": spec.tasks,
        "horizon": spec.horizon,
        "flat_dim": spec.flat_dim(),
        "num_vars": spec.num_vars(),
    })
}

/// What one step hands back to Python, before it becomes numpy arrays.
struct StepOut {
    obs: Array2<f32>,
    final_obs: Option<Array2<f32>>,
    reward: Array1<f32>,
    terminated: Array1<bool>,
    truncated: Array1<bool>,
    task_rewards: Array2<f32>,
    task_success: Array2<bool>,
    graph: Array3<bool>,
}

/// Numpy arrays of one step: `(obs, reward, terminated, truncated, task_rewards, task_success,
/// graph, final_obs)`.
type StepArrays<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<bool>>,
    Bound<'py, PyArray3<bool>>,
    Option<Bound<'py, PyArray2<f32>>>,
);

/// A batch of one env type. `next_step` chooses gymnasium's next-step autoreset (an env whose
/// episode ended is reset by the following `step`, which ignores its action) over same-step
/// autoreset (the reset observation comes back at once, the terminal one in `final_obs`).
#[pyclass(module = "skild_envs._native")]
pub struct NativeVecEnv {
    envs: AnyVecEnv,
    task: usize,
    next_step: bool,
    /// Envs whose episode ended at the last step (next-step autoreset skips their next step).
    ended: Vec<bool>,
    actions: Vec<u32>,
}

#[pymethods]
impl NativeVecEnv {
    /// `num_envs` envs of `env_id`, seeded with `seed`; `task` names the task whose reward is
    /// `reward` (every task's reward is in `task_rewards`).
    #[new]
    #[pyo3(signature = (env_id, num_envs, seed, task=None, next_step=true))]
    fn new(
        env_id: &str,
        num_envs: usize,
        seed: u64,
        task: Option<&str>,
        next_step: bool,
    ) -> PyResult<Self> {
        let spec = skild_envs::spec_of(env_id).map_err(env_error)?;
        if num_envs == 0 {
            return Err(value_error(format!(
                "{env_id}: num_envs must be at least 1, got 0"
            )));
        }
        let task = match task {
            None => 0,
            Some(t) => spec.task_index(t).ok_or_else(|| {
                env_error(skild_envs::EnvError::UnknownTask {
                    env: spec.id,
                    task: t.to_string(),
                    known: spec.tasks.to_vec(),
                })
            })?,
        };
        Ok(NativeVecEnv {
            envs: AnyVecEnv::new(env_id, num_envs, seed).map_err(env_error)?,
            task,
            next_step,
            ended: vec![false; num_envs],
            actions: vec![0; num_envs],
        })
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.batch()
    }

    /// Restart every env from seed stream `seed`; returns the first observations `(B, D)`.
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> Bound<'py, PyArray2<f32>> {
        let obs = py.detach(|| {
            self.envs.reset_all(seed);
            self.ended.fill(false);
            self.flat(self.envs.obs())
        });
        obs.into_pyarray(py)
    }

    /// Where the next step starts, `(B, D)`.
    fn observation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        self.flat(self.envs.obs()).into_pyarray(py)
    }

    /// Restore env `k` to a state in the trace `initial_state` form (JSON text).
    fn set_state(&mut self, k: usize, state_json: &str) -> PyResult<()> {
        self.check_index(k)?;
        let state: serde_json::Value = serde_json::from_str(state_json).map_err(|e| {
            value_error(format!("{}: state of env {k} is not JSON: {e}", self.id()))
        })?;
        self.envs.set_state(k, &state).map_err(env_error)?;
        self.ended[k] = false;
        Ok(())
    }

    /// Results to use, in order, for the random draws of env `k`'s next step (trace replay).
    fn force_draws(&mut self, k: usize, results: Vec<u8>) -> PyResult<()> {
        self.check_index(k)?;
        self.envs.force_draws(k, &results);
        Ok(())
    }

    /// Step every env with `actions` (int64, shape `(B,)`).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<StepArrays<'py>> {
        let actions = actions.as_slice().map_err(|_| {
            value_error(format!("{}: actions must be a contiguous array", self.id()))
        })?;
        self.check_actions(actions)?;
        for (a, &given) in self.actions.iter_mut().zip(actions) {
            *a = given as u32;
        }
        let out = py.detach(|| self.step_batch()).map_err(env_error)?;
        Ok((
            out.obs.into_pyarray(py),
            out.reward.into_pyarray(py),
            out.terminated.into_pyarray(py),
            out.truncated.into_pyarray(py),
            out.task_rewards.into_pyarray(py),
            out.task_success.into_pyarray(py),
            out.graph.into_pyarray(py),
            out.final_obs.map(|o| o.into_pyarray(py)),
        ))
    }
}

impl NativeVecEnv {
    fn id(&self) -> &'static str {
        self.envs.spec().id
    }

    fn check_index(&self, k: usize) -> PyResult<()> {
        if k < self.envs.batch() {
            return Ok(());
        }
        Err(value_error(format!(
            "{}: env index must be in 0..{}, got {k}",
            self.id(),
            self.envs.batch()
        )))
    }

    /// One action per env, each in `0..A`.
    fn check_actions(&self, actions: &[i64]) -> PyResult<()> {
        let (b, a) = (self.envs.batch(), self.envs.spec().num_actions());
        if actions.len() != b {
            return Err(value_error(format!(
                "{}: actions must have shape ({b},), one per env, got ({},)",
                self.id(),
                actions.len()
            )));
        }
        if let Some((k, bad)) = actions
            .iter()
            .enumerate()
            .find(|(_, &x)| x < 0 || x >= a as i64)
        {
            return Err(value_error(format!(
                "{}: actions must be in 0..{a}, got {bad} for env {k}",
                self.id()
            )));
        }
        Ok(())
    }

    /// Step the batch (GIL released) and fill every output buffer.
    fn step_batch(&mut self) -> Result<StepOut, skild_envs::EnvError> {
        if self.next_step {
            self.envs.step_masked(&self.actions, &self.ended)?;
        } else {
            self.envs.step(&self.actions)?;
        }
        let spec = self.envs.spec();
        let (b, n, t) = (self.envs.batch(), spec.num_factors(), spec.tasks.len());
        let done: Vec<bool> = (0..b).map(|k| self.envs.done(k)).collect();
        let (obs, final_obs) = if self.next_step {
            self.ended.copy_from_slice(&done);
            (self.flat(self.envs.next_obs()), None)
        } else {
            let finals = done
                .iter()
                .any(|&d| d)
                .then(|| self.flat(self.envs.next_obs()));
            (self.flat(self.envs.obs()), finals)
        };
        let task_rewards = self.envs.rewards().to_vec();
        let reward: Vec<f32> = task_rewards.chunks_exact(t).map(|r| r[self.task]).collect();
        let mut graph = Vec::with_capacity(b * n * (n + 1));
        for g in self.envs.graphs() {
            for i in 0..n {
                let bits = g.row(i);
                graph.extend((0..=n).map(|j| bits >> j & 1 == 1));
            }
        }
        let shape =
            |v: Vec<_>, cols: usize| Array2::from_shape_vec((b, cols), v).expect("b × cols");
        Ok(StepOut {
            obs,
            final_obs,
            reward: Array1::from_vec(reward),
            terminated: Array1::from_vec(self.envs.terminated().to_vec()),
            truncated: Array1::from_vec(self.envs.truncated().to_vec()),
            task_rewards: shape(task_rewards, t),
            task_success: Array2::from_shape_vec((b, t), self.envs.success().to_vec())
                .expect("b × tasks"),
            graph: Array3::from_shape_vec((b, n, n + 1), graph).expect("b × N × (N+1)"),
        })
    }

    /// Flat one-hot encoding `(B, D)` of compact observations `(B, V)`.
    fn flat(&self, vars: &[u8]) -> Array2<f32> {
        let spec = self.envs.spec();
        let (b, d) = (self.envs.batch(), spec.flat_dim());
        let mut out = vec![0f32; b * d];
        one_hot_batch(spec, vars, &mut out);
        Array2::from_shape_vec((b, d), out).expect("b × D")
    }
}
