//! Evaluation with a separate actor that writes nothing back (spec §6): the per-interval test
//! (§6.1: success of the task at any step, return, fraction of skills that reached their row)
//! and the graph-visitation table with random skills (§6.3: per non-trivial sub-graph, the
//! percentage of episodes in which it was induced at least once — by the learned graphs and by
//! the ground truth).

use skild_actor::{ActorSettings, CollectMode, RolloutError, SkillActor};
use skild_core::config::SkildConfig;
use skild_core::transition::TransitionBatch;
use skild_core::weights::WeightsBundle;
use skild_envs::{EnvSpec, Graph, GraphRow};
use std::collections::BTreeMap;

/// Seed offset of evaluation envs (the reference's test envs use seed + 10000).
pub const EVAL_SEED_OFFSET: u64 = 10_000;

/// Outcome of a batch of evaluation episodes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TestResult {
    /// Episodes run.
    pub episodes: usize,
    /// Fraction with the task's success at any step.
    pub success: f64,
    /// Mean return of the task.
    pub mean_return: f64,
    /// Fraction of skill executions that reached their desired row.
    pub reached_graph: f64,
    /// Per desired row: (executions that reached it, executions).
    pub reached_by_row: BTreeMap<GraphRow, (usize, usize)>,
}

/// Env seed of an evaluation's round `round` (of up to `env.num_envs` episodes), shared by the
/// SkiLD and the baseline evaluations so both meet the same start states.
pub fn round_seed(seed: u64, round: u64) -> u64 {
    seed.wrapping_add(round * 7919)
}

/// Run `episodes` full episodes (in rounds of up to `cfg.env.num_envs` envs) with the policies
/// of `bundle` in eval mode; `mode` Policy = π picks skills, RandomUpper = random skills.
/// `on_step` sees every vector step's batch (graphs, recordings).
pub fn run_episodes(
    cfg: &SkildConfig,
    bundle: &WeightsBundle,
    episodes: usize,
    task_index: usize,
    mode: CollectMode,
    seed: u64,
    mut on_step: impl FnMut(&SkillActor, &TransitionBatch),
) -> Result<TestResult, RolloutError> {
    let mut result = TestResult::default();
    let (mut success, mut ret, mut skills, mut reached) = (0usize, 0f64, 0usize, 0usize);
    let mut round = 0u64;
    while result.episodes < episodes {
        let e = (episodes - result.episodes).min(cfg.env.num_envs.max(1));
        let mut actor = SkillActor::new(
            cfg,
            ActorSettings {
                actor_id: 1_000_000 + round as u32,
                num_envs: e,
                seed: round_seed(seed, round),
            },
        )?;
        actor.load_weights(bundle)?;
        let t = actor.spec().tasks.len();
        let horizon = actor.spec().horizon as usize;
        let mut any_success = vec![false; e];
        let mut returns = vec![0f64; e];
        for _ in 0..horizon {
            let mut batch = actor.new_batch();
            let report = actor.step(mode, true, &mut batch)?;
            for (k, view) in batch.iter().enumerate() {
                let rec = view.record();
                any_success[k] |= rec.task_success >> task_index & 1 == 1;
                returns[k] += rec.rewards[task_index.min(t - 1)] as f64;
            }
            for s in &report.skills_ended {
                skills += 1;
                reached += usize::from(s.reached_once);
                let entry = result.reached_by_row.entry(s.row).or_default();
                entry.0 += usize::from(s.reached_once);
                entry.1 += 1;
            }
            on_step(&actor, &batch);
        }
        success += any_success.iter().filter(|s| **s).count();
        ret += returns.iter().sum::<f64>();
        result.episodes += e;
        round += 1;
    }
    let n = result.episodes.max(1) as f64;
    result.success = success as f64 / n;
    result.mean_return = ret / n;
    result.reached_graph = if skills == 0 {
        0.0
    } else {
        reached as f64 / skills as f64
    };
    Ok(result)
}

/// Per non-trivial sub-graph: episodes in which it was induced at least once.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Visitation {
    /// Episodes rolled out.
    pub episodes: usize,
    /// Row → episodes (learned graphs; empty with ground-truth runs).
    pub learned: BTreeMap<GraphRow, usize>,
    /// Row → episodes (ground-truth graphs).
    pub ground_truth: BTreeMap<GraphRow, usize>,
}

impl Visitation {
    /// The table as text: `percent  row` lines, most visited first, for both graph sources.
    pub fn report(&self, spec: &EnvSpec) -> String {
        let names = spec.factor_names();
        let mut out = String::new();
        for (title, map) in [
            ("induced (learned graphs)", &self.learned),
            ("induced (ground-truth graphs)", &self.ground_truth),
        ] {
            if map.is_empty() {
                continue;
            }
            out += &format!("{title}, % of {} episodes:\n", self.episodes);
            let mut rows: Vec<(&GraphRow, &usize)> = map.iter().collect();
            rows.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
            for (row, count) in rows {
                out += &format!(
                    "  {:6.1}%  {}\n",
                    100.0 * *count as f64 / self.episodes.max(1) as f64,
                    row.to_text(&names)
                );
            }
        }
        out
    }
}

/// Roll out `episodes` episodes with random skills (uniform over the history, z uniform) and
/// count the sub-graphs induced (spec §6.3). The skill networks act (`random_actions` false),
/// or uniformly random actions do, for the same kind of skills (the baseline a skill must
/// beat). `on_step` also sees every vector step.
pub fn graph_visitation(
    cfg: &SkildConfig,
    bundle: &WeightsBundle,
    episodes: usize,
    seed: u64,
    random_actions: bool,
    mut on_step: impl FnMut(&SkillActor, &TransitionBatch),
) -> Result<(Visitation, TestResult), RolloutError> {
    let mut vis = Visitation::default();
    // Per env slot of the current round: rows seen this episode.
    let mut seen_learned: Vec<std::collections::BTreeSet<GraphRow>> = Vec::new();
    let mut seen_true: Vec<std::collections::BTreeSet<GraphRow>> = Vec::new();
    let learned = cfg.train.graphs == skild_core::config::GraphSource::Learned;
    let result = run_episodes(
        cfg,
        bundle,
        episodes,
        0,
        if random_actions {
            CollectMode::RandomAll
        } else {
            CollectMode::RandomUpper
        },
        seed,
        |actor, batch| {
            let e = actor.num_envs();
            // Every round ends at its episodes' ends, so the sets are empty when e changes.
            if seen_true.len() != e {
                seen_learned = vec![Default::default(); e];
                seen_true = vec![Default::default(); e];
            }
            for (k, view) in batch.iter().enumerate() {
                let add = |set: &mut std::collections::BTreeSet<GraphRow>, g: &Graph| {
                    for i in 0..g.num_factors() {
                        let row = g.graph_row(i);
                        if row.is_nontrivial() {
                            set.insert(row);
                        }
                    }
                };
                if learned {
                    add(&mut seen_learned[k], &view.graph());
                }
                add(&mut seen_true[k], &view.true_graph());
                if view.record().flags.truncated || view.record().flags.terminated {
                    for row in std::mem::take(&mut seen_learned[k]) {
                        *vis.learned.entry(row).or_default() += 1;
                    }
                    for row in std::mem::take(&mut seen_true[k]) {
                        *vis.ground_truth.entry(row).or_default() += 1;
                    }
                }
            }
            on_step(actor, batch);
        },
    )?;
    vis.episodes = result.episodes;
    Ok((vis, result))
}
