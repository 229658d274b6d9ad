//! [`NativeSkills`]: the frozen skill networks of a released set (`models/NAME`, loaded with
//! `skild_learner::skill_set::SkillSet`), acting greedily on a batch with the actor's own
//! `ActingPolicies::lower_actions`, exactly as `skild eval` acts. A skill is the row
//! (factor, parents), its diversity index z and the reached counter of its execution so far.

use crate::errors::value_error;
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use skild_actor::ActingPolicies;
use skild_core::algo::goal::SkillGoal;
use skild_core::config::SkildConfig;
use skild_core::transition::TransitionBatch;
use skild_core::weights::WeightsBundle;
use skild_envs::{EnvSpec, GraphRow};
use skild_learner::evaluation::graph_visitation;
use skild_learner::skill_set::SkillSet;
use std::path::Path;

/// Columns of a skill row: factor, parents, z, counter.
const SKILL_COLUMNS: usize = 4;

/// The skill networks of one released set.
#[pyclass(module = "skild_envs._native")]
pub struct NativeSkills {
    spec: &'static EnvSpec,
    cfg: SkildConfig,
    bundle: WeightsBundle,
    policies: ActingPolicies,
}

#[pymethods]
impl NativeSkills {
    /// Load the set in folder `path`.
    #[new]
    fn new(path: &str) -> PyResult<Self> {
        let set = SkillSet::load(Path::new(path)).map_err(|e| value_error(e.to_string()))?;
        let spec = skild_envs::spec_of(&set.config.env.id)
            .map_err(|e| value_error(format!("skill set {path}: {e}")))?;
        if set.config.train.method.is_flat() {
            return Err(value_error(format!(
                "skill set {path}: method {} has no skills",
                set.config.train.method.name()
            )));
        }
        // Acting needs no graphs, so no dynamics model (learned-graph sets act the same).
        let mut policies = ActingPolicies::new(spec, &set.config, false)
            .map_err(|e| value_error(format!("skill set {path}: {e}")))?;
        // Greedy acting uses the mean weights: the noise seed does not matter.
        policies
            .load(&set.weights, 0)
            .map_err(|e| value_error(format!("skill set {path}: {e}")))?;
        Ok(NativeSkills {
            spec,
            cfg: set.config,
            bundle: set.weights,
            policies,
        })
    }

    /// Env id the skills act in.
    #[getter]
    fn env_id(&self) -> &'static str {
        self.spec.id
    }

    /// `train.method` of the set.
    #[getter]
    fn method(&self) -> &'static str {
        self.cfg.train.method.name()
    }

    /// Number of skill networks (a factor index is below it).
    #[getter]
    fn num_factor_nets(&self) -> usize {
        self.cfg.train.method.skill_nets(self.spec.num_factors())
    }

    /// K, the values z takes.
    #[getter]
    fn num_z(&self) -> usize {
        self.cfg.skill_classes()
    }

    /// The graph history `(H, 2)`: each row's (factor, parents).
    fn history<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let rows = self.policies.history();
        let flat: Vec<i64> = rows
            .iter()
            .flat_map(|r| [i64::from(r.factor), i64::from(r.parents)])
            .collect();
        Array2::from_shape_vec((rows.len(), 2), flat)
            .expect("H × 2")
            .into_pyarray(py)
    }

    /// The history rows as text (`agent, rag, action -> rag`).
    fn history_text(&self) -> Vec<String> {
        let names = self.spec.factor_names();
        self.policies
            .history()
            .iter()
            .map(|r| r.to_text(&names))
            .collect()
    }

    /// Greedy primitive actions `(B,)` for flat observations `obs` `(B, D)` and skills
    /// `skill` `(B, 4)` int64: factor, parents, z, counter.
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        skill: PyReadonlyArray2<'py, i64>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let (b, d) = obs.as_array().dim();
        if d != self.spec.flat_dim() {
            return Err(self.err(format!(
                "obs must have shape (B, {}), got ({b}, {d})",
                self.spec.flat_dim()
            )));
        }
        if skill.as_array().dim() != (b, SKILL_COLUMNS) {
            let (r, c) = skill.as_array().dim();
            return Err(self.err(format!(
                "skill must have shape ({b}, {SKILL_COLUMNS}) (factor, parents, z, counter), got ({r}, {c})"
            )));
        }
        let vars = self.compact(&obs.as_array().iter().copied().collect::<Vec<_>>(), b)?;
        let (goals, counters) =
            self.goals(&skill.as_array().iter().copied().collect::<Vec<_>>())?;
        let mut out = vec![0u32; b];
        py.detach(|| {
            self.policies
                .lower_actions(&vars, &goals, &counters, false, &mut out)
        })
        .map_err(|e| self.err(e.to_string()))?;
        Ok(Array1::from_iter(out.into_iter().map(i64::from)).into_pyarray(py))
    }

    /// The episodes of `skild eval graphs --checkpoint SET --episodes N --seed S`, played by the
    /// very same evaluation code: a dict of arrays over every step of every episode (in the order
    /// `--record` writes episodes): `obs` `(S, D)`, `skill` `(S, 4)`, `action` `(S,)`,
    /// `episode` `(S,)`, `step` `(S,)`.
    fn eval_graphs_episodes<'py>(
        &self,
        py: Python<'py>,
        episodes: usize,
        seed: u64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let mut played = Played::default();
        py.detach(|| {
            graph_visitation(
                &self.cfg,
                &self.bundle,
                episodes,
                seed,
                false,
                |actor, batch| played.see(self.spec, actor.num_envs(), batch),
            )
        })
        .map_err(|e| self.err(e.to_string()))?;
        let (s, d) = (played.action.len(), self.spec.flat_dim());
        let out = PyDict::new(py);
        let obs = Array2::from_shape_vec((s, d), played.obs).expect("S × D");
        out.set_item("obs", obs.into_pyarray(py))?;
        let skill = Array2::from_shape_vec((s, SKILL_COLUMNS), played.skill).expect("S × 4");
        out.set_item("skill", skill.into_pyarray(py))?;
        out.set_item("action", Array1::from_vec(played.action).into_pyarray(py))?;
        out.set_item("episode", Array1::from_vec(played.episode).into_pyarray(py))?;
        out.set_item("step", Array1::from_vec(played.step).into_pyarray(py))?;
        Ok(out)
    }
}

/// Every step of an evaluation's episodes, flat, in the order `--record` writes episodes (round
/// by round, env slot order within a round).
#[derive(Default)]
struct Played {
    obs: Vec<f32>,
    skill: Vec<i64>,
    action: Vec<i64>,
    episode: Vec<i64>,
    step: Vec<i64>,
    /// Index of the current round's first episode, and that round's env count.
    round_start: i64,
    round_envs: i64,
}

impl Played {
    fn see(&mut self, spec: &EnvSpec, num_envs: usize, batch: &TransitionBatch) {
        let d = spec.flat_dim();
        for view in batch.iter() {
            let rec = view.record();
            if rec.step == 0 && rec.env == 0 {
                self.round_start += self.round_envs;
                self.round_envs = num_envs as i64;
            }
            let at = self.obs.len();
            self.obs.resize(at + d, 0.0);
            spec.one_hot_into(rec.obs, &mut self.obs[at..]);
            self.skill.extend([
                i64::from(rec.skill.factor),
                i64::from(rec.skill.parents),
                i64::from(rec.skill.z),
                i64::from(rec.counter_before),
            ]);
            self.action.push(i64::from(rec.action));
            self.episode.push(self.round_start + i64::from(rec.env));
            self.step.push(i64::from(rec.step));
        }
    }
}

impl NativeSkills {
    fn err(&self, msg: String) -> PyErr {
        value_error(format!("skills for {}: {msg}", self.spec.id))
    }

    /// Compact observations `(B, V)` of flat one-hot rows; a row that is not one-hot in every
    /// variable's block is refused, naming the row and the variable.
    fn compact(&self, flat: &[f32], b: usize) -> PyResult<Vec<u8>> {
        let (d, v) = (self.spec.flat_dim(), self.spec.num_vars());
        let cards = self.spec.var_cardinalities();
        let mut vars = vec![0u8; b * v];
        for k in 0..b {
            let row = &flat[k * d..(k + 1) * d];
            let mut offset = 0;
            for (j, &n) in cards.iter().enumerate() {
                let block = &row[offset..offset + n as usize];
                let ones: Vec<usize> = (0..block.len()).filter(|&x| block[x] == 1.0).collect();
                let zeros = block.iter().filter(|&&x| x == 0.0).count();
                if ones.len() != 1 || zeros != block.len() - 1 {
                    return Err(self.err(format!(
                        "obs row {k} is not one-hot in variable {j} (flat columns {offset}..{}): {block:?}",
                        offset + n as usize
                    )));
                }
                vars[k * v + j] = ones[0] as u8;
                offset += n as usize;
            }
        }
        Ok(vars)
    }

    /// Goals and counters of skill rows (factor, parents, z, counter), each checked.
    fn goals(&self, rows: &[i64]) -> PyResult<(Vec<SkillGoal>, Vec<u8>)> {
        let nets = self.cfg.train.method.skill_nets(self.spec.num_factors()) as i64;
        let parents_max = 1i64 << (self.spec.num_factors() + 1);
        let k_max = self.cfg.skill_classes() as i64;
        let mut goals = Vec::with_capacity(rows.len() / SKILL_COLUMNS);
        let mut counters = Vec::with_capacity(rows.len() / SKILL_COLUMNS);
        for (k, r) in rows.chunks_exact(SKILL_COLUMNS).enumerate() {
            let check = |what: &str, value: i64, max: i64| {
                if (0..max).contains(&value) {
                    Ok(())
                } else {
                    Err(self.err(format!(
                        "skill row {k}: {what} must be in 0..{max}, got {value}"
                    )))
                }
            };
            check("factor", r[0], nets)?;
            check("parents", r[1], parents_max)?;
            check("z", r[2], k_max)?;
            check("counter", r[3], 2)?;
            goals.push(SkillGoal {
                row: GraphRow {
                    factor: r[0] as u8,
                    parents: r[1] as u32,
                },
                z: r[2] as usize,
            });
            // As the actor: a method whose nets do not see the reached counter (COInS) gets 0.
            counters.push(if self.cfg.train.method.spec().counter_in_goal() {
                r[3] as u8
            } else {
                0
            });
        }
        Ok((goals, counters))
    }
}
