//! The dynamics model measured against the env's ground truth (spec §6.3's inferred graphs, on
//! random play): a held-out set of random-play transitions with their true graphs, the
//! precision / recall of the graphs pCMI infers for them at one or several edge thresholds, and
//! the per-transition CSV of `skild dynamics eval --dump-csv`.

use std::io::Write;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skild_envs::vec_env::AnyVecEnv;
use skild_envs::{EnvError, EnvSpec, Graph};

use super::pcmi::GraphThresholds;
use super::{DynamicsBatch, DynamicsError, DynamicsTrainer, GraphInference};
use crate::graph_eval::GraphAccuracy;

/// Envs stepped side by side while a set is collected.
const COLLECT_ENVS: usize = 16;

/// Errors of an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvaluationError {
    #[error("random play: {0}")]
    Env(#[from] EnvError),
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Random-play transitions with their ground-truth graphs (compact `u8` observations).
#[derive(Debug, Clone)]
pub struct RandomPlaySet {
    num_vars: usize,
    /// Observations, `(len, V)` row-major.
    pub obs: Vec<u8>,
    /// Actions, `(len,)`.
    pub actions: Vec<u8>,
    /// Next observations, `(len, V)` row-major.
    pub next_obs: Vec<u8>,
    /// Ground-truth graphs, `(len,)`.
    pub graphs: Vec<Graph>,
}

impl RandomPlaySet {
    /// Collect `n` transitions of env `spec_id` with uniformly random actions (16 envs seeded
    /// from `seed`; actions from their own stream of `seed`).
    pub fn collect(spec_id: &str, n: usize, seed: u64) -> Result<Self, EvaluationError> {
        let mut env = AnyVecEnv::new(spec_id, COLLECT_ENVS, seed)?;
        let v = env.spec().num_vars();
        let mut set = RandomPlaySet {
            num_vars: v,
            obs: Vec::with_capacity(n * v),
            actions: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * v),
            graphs: Vec::with_capacity(n),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = env.spec().num_actions() as u32;
        let mut actions = vec![0u32; env.batch()];
        while set.len() < n {
            for x in actions.iter_mut() {
                *x = rng.random_range(0..a);
            }
            env.step(&actions)?;
            for (k, &action) in actions.iter().enumerate().take(n - set.len()) {
                set.obs
                    .extend_from_slice(&env.prev_obs()[k * v..(k + 1) * v]);
                set.actions.push(action as u8);
                set.next_obs
                    .extend_from_slice(&env.next_obs()[k * v..(k + 1) * v]);
                set.graphs.push(env.graphs()[k]);
            }
        }
        Ok(set)
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True when the set holds no transition.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Observation `k`, length V.
    pub fn obs_of(&self, k: usize) -> &[u8] {
        &self.obs[k * self.num_vars..(k + 1) * self.num_vars]
    }

    /// Next observation `k`, length V.
    pub fn next_obs_of(&self, k: usize) -> &[u8] {
        &self.next_obs[k * self.num_vars..(k + 1) * self.num_vars]
    }

    /// Transitions `range` as a dynamics batch.
    fn batch(&self, range: std::ops::Range<usize>) -> DynamicsBatch<'_> {
        let v = self.num_vars;
        DynamicsBatch {
            obs: &self.obs[range.start * v..range.end * v],
            actions: &self.actions[range.clone()],
            next_obs: &self.next_obs[range.start * v..range.end * v],
        }
    }
}

/// Transitions per inference call.
const EVAL_CHUNK: usize = 512;

/// The graph accuracy of `trainer` on `data` at its own thresholds.
pub fn evaluate(
    trainer: &DynamicsTrainer,
    data: &RandomPlaySet,
    spec: &EnvSpec,
) -> Result<GraphAccuracy, EvaluationError> {
    let configured = [trainer.thresholds()];
    Ok(evaluate_at(trainer, data, spec, &configured, |_, _, _| Ok(()))?.remove(0))
}

/// [`evaluate`] at several thresholds from one inference pass over `data`; `each(k, inference,
/// s)` sees every transition `k` of `data` with its inference (row `s` of `inference`). A row
/// whose factor did not change counts by the reference rule (self-only), so its true edges count
/// as misses only where the factor changed.
pub fn evaluate_at(
    trainer: &DynamicsTrainer,
    data: &RandomPlaySet,
    spec: &EnvSpec,
    thresholds: &[GraphThresholds],
    mut each: impl FnMut(usize, &GraphInference, usize) -> Result<(), EvaluationError>,
) -> Result<Vec<GraphAccuracy>, EvaluationError> {
    let n = spec.num_factors();
    let mut accs = vec![GraphAccuracy::new(n); thresholds.len()];
    for start in (0..data.len()).step_by(EVAL_CHUNK) {
        let end = (start + EVAL_CHUNK).min(data.len());
        let inference = trainer.infer(&data.batch(start..end))?;
        for (s, k) in (start..end).enumerate() {
            each(k, &inference, s)?;
            for (acc, &th) in accs.iter_mut().zip(thresholds) {
                let g = inference.graph_at(s, th);
                acc.add_with_change(&g, &data.graphs[k], |i| inference.changed[s * n + i]);
            }
        }
    }
    Ok(accs)
}

/// The per-transition CSV of an evaluation: observations, true and inferred graph rows, every
/// factor pCMI and every variable's unmasked NLL.
pub struct TransitionDump {
    out: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
    spec: &'static EnvSpec,
}

impl TransitionDump {
    /// Create `path` and write the header.
    pub fn create(path: &Path, spec: &'static EnvSpec) -> Result<Self, EvaluationError> {
        let file = std::fs::File::create(path).map_err(|source| EvaluationError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut dump = TransitionDump {
            out: std::io::BufWriter::new(file),
            path: path.to_path_buf(),
            spec,
        };
        let mut head = vec!["transition".to_string(), "action".to_string()];
        for when in ["obs", "next"] {
            for f in spec.factors {
                head.extend((0..f.nvec.len()).map(|v| format!("{when}_{}_{v}", f.name)));
            }
        }
        let names = spec.factor_names();
        for kind in ["gt", "inferred"] {
            head.extend(names.iter().map(|n| format!("{kind}_{n}")));
        }
        let parents: Vec<&str> = names.iter().copied().chain(["action"]).collect();
        for child in &names {
            head.extend(parents.iter().map(|p| format!("cmi_{p}_to_{child}")));
        }
        for f in spec.factors {
            head.extend((0..f.nvec.len()).map(|v| format!("nll_{}_{v}", f.name)));
        }
        dump.line(&head)?;
        Ok(dump)
    }

    /// Write transition `k` of `data` with row `s` of its inference (graph at `thresholds`).
    pub fn write(
        &mut self,
        data: &RandomPlaySet,
        k: usize,
        inf: &GraphInference,
        s: usize,
        thresholds: GraphThresholds,
    ) -> Result<(), EvaluationError> {
        let (n, v) = (self.spec.num_factors(), self.spec.num_vars());
        let mut row = vec![k.to_string(), data.actions[k].to_string()];
        for vars in [data.obs_of(k), data.next_obs_of(k)] {
            row.extend(vars.iter().map(u8::to_string));
        }
        for g in [&data.graphs[k], &inf.graph_at(s, thresholds)] {
            row.extend((0..n).map(|i| g.row(i).to_string()));
        }
        let t = n + 1;
        let cmi = &inf.cmi[s * n * t..(s + 1) * n * t];
        row.extend(cmi.iter().map(|c| format!("{c:.5}")));
        let nll = &inf.nll_full[s * v..(s + 1) * v];
        row.extend(nll.iter().map(|e| format!("{e:.5}")));
        self.line(&row)
    }

    /// Flush the file.
    pub fn finish(mut self) -> Result<(), EvaluationError> {
        self.out.flush().map_err(|source| EvaluationError::Io {
            path: self.path.clone(),
            source,
        })
    }

    fn line(&mut self, fields: &[String]) -> Result<(), EvaluationError> {
        writeln!(self.out, "{}", fields.join(",")).map_err(|source| EvaluationError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::DynamicsConfig;

    #[test]
    fn a_collected_set_holds_the_envs_transitions_and_an_evaluation_counts_every_one() {
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        let data = RandomPlaySet::collect(spec.id, 40, 3).unwrap();
        assert_eq!(data.len(), 40);
        assert_eq!(data.obs.len(), 40 * spec.num_vars());
        // The same seed gives the same set.
        let again = RandomPlaySet::collect(spec.id, 40, 3).unwrap();
        assert_eq!(
            (data.obs.clone(), data.actions.clone()),
            (again.obs, again.actions)
        );
        let trainer =
            DynamicsTrainer::from_spec(spec, DynamicsConfig::tiny_for_tests(), 1).unwrap();
        let mut seen = Vec::new();
        let th = [trainer.thresholds(), trainer.thresholds()];
        let accs = evaluate_at(&trainer, &data, spec, &th, |k, _, _| {
            seen.push(k);
            Ok(())
        })
        .unwrap();
        assert_eq!(seen, (0..40).collect::<Vec<_>>());
        assert_eq!(accs.len(), 2);
        assert_eq!(accs[0], evaluate(&trainer, &data, spec).unwrap());
        let path = std::env::temp_dir().join(format!("skild-dump-{}.csv", std::process::id()));
        let mut dump = TransitionDump::create(&path, spec).unwrap();
        let inf = trainer.infer(&data.batch(0..2)).unwrap();
        dump.write(&data, 0, &inf, 0, th[0]).unwrap();
        dump.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(
            lines[0].split(',').count(),
            lines[1].split(',').count(),
            "header and row have the same columns"
        );
        std::fs::remove_file(&path).ok();
    }
}
