//! Lower-policy side of the replay (spec §4A.2, §3.4, §3.3, §2.6): PER batches for factor
//! policy i with HER relabelling, n-step windows inside the stream and, for every window step,
//! what the lower reward needs; plus the PSER + graph-count priority update.
//!
//! HER and the n-step windows run through [`crate::algo::her::relabel`] and
//! [`crate::algo::nstep::nstep_windows`] on a [`LocalSegments`] copy of the sampled
//! neighbourhoods (HER horizon back and forward), then are mapped back to global slots.

use super::dynamics::push_bounded;
use super::error::{check_len, ReplayError};
use super::segments::LocalSegments;
use super::store::{graph_at, make_rings, LowerReplay, SampledSlots};
use crate::algo::goal::SkillGoal;
use crate::algo::her::{relabel, HerConfig, HerRelabelling, HerSlots, RelabelledGroup};
use crate::algo::nstep::{discounted_sum, nstep_windows, NstepWindow};
use crate::algo::pser::{graph_count_weight, PserState, TD_MEAN_WINDOW};
use crate::methods::Relabel;
use crate::replay::ring::Rings;
use crate::replay::running_window::RunningWindow;
use crate::transition::TransitionFlags;
use rand::Rng;
use skild_envs::GraphRow;
use std::collections::HashMap;

/// One step of an n-step window, with everything the lower reward and the C51 target need.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyStep {
    /// Global slot.
    pub slot: usize,
    /// Compact s (V values).
    pub obs: Vec<u8>,
    /// Compact s' (V values); s'^i is `spec.var_range(i)` of it.
    pub next_obs: Vec<u8>,
    /// Primitive action.
    pub action: u16,
    /// Desired goal (i, p, z) after HER (factor = the policy's factor when relabelled).
    pub desired: SkillGoal,
    /// Was the desired goal replaced by HER?
    pub relabelled: bool,
    /// Stored skill factor (option choice) of the step.
    pub skill_factor: u8,
    /// Achieved row: current graph row of the policy's factor at this step.
    pub achieved_parents: u32,
    /// Sub-graph index c^i used for counts (HER may replace it by the goal's, temporarily).
    pub count_index: u32,
    /// Reached counter of s (network input).
    pub counter_before: f32,
    /// Sticky reached counter of s' after HER's recomputation (reward's give_t, target input).
    pub counter_after: f32,
    /// Env terminated at this step (stops the bootstrap).
    pub terminated: bool,
    /// A skill segment ends here (lower done, or the stream's unfinished newest row).
    pub segment_end: bool,
}

/// A batch for factor policy i.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyBatch {
    /// The policy's factor i.
    pub factor: usize,
    /// Sampled slots (pass back to [`LowerReplay::update_policy_priorities`]).
    pub sampled: SampledSlots,
    /// IS weights (batch,): (min_batch p^α / p^α)^β.
    pub weights: Vec<f32>,
    /// Index into `steps` of each sampled slot, (batch,).
    pub sample_steps: Vec<usize>,
    /// Distinct steps of all windows.
    pub steps: Vec<PolicyStep>,
    /// n-step window of each sample, (batch,): chains are indices into `steps`; the reward
    /// sums are 0 here — call [`PolicyBatch::nstep_returns`] with the step rewards.
    pub windows: Vec<NstepWindow>,
    /// HER's outcome on global slots (groups, overrides, priority raises already applied).
    pub her: HerRelabelling,
    gamma: f64,
}

impl PolicyBatch {
    /// n-step windows with the rewards of the steps, `step_rewards` (steps,): Σ_{k<m} γ^k r,
    /// bootstrap through truncation, none after termination (chains index `steps`).
    pub fn nstep_returns(&self, step_rewards: &[f32]) -> Result<Vec<NstepWindow>, ReplayError> {
        check_len("step_rewards", step_rewards.len(), self.steps.len())?;
        Ok(self
            .windows
            .iter()
            .map(|w| {
                let rewards = w.chain[..w.rewards_used].iter().map(|&s| step_rewards[s]);
                NstepWindow {
                    reward_sum: discounted_sum(rewards, self.gamma),
                    ..w.clone()
                }
            })
            .collect())
    }
}

/// The sampled slots' neighbourhoods (HER horizon back and forward) copied out of the replay:
/// what relabelling and the n-step windows run on, in local slots.
struct Neighbourhood {
    local: LocalSegments,
    /// Local slot of each sample.
    samples: Vec<usize>,
    graphs: Vec<skild_envs::Graph>,
    option_choice: Vec<usize>,
    /// Stored desired goal of each local slot.
    desired: Vec<SkillGoal>,
}

impl Neighbourhood {
    fn her_slots<'a>(&'a self, rings: &'a Rings<'a>) -> HerSlots<'a> {
        HerSlots {
            rings,
            graphs: &self.graphs,
            option_choice: &self.option_choice,
            desired: &self.desired,
        }
    }
}

/// What relabelling decided for one batch, in local slots.
struct Relabelled {
    /// HER's groups and overrides (graph and factor-only relabelling).
    her: HerRelabelling,
    /// COInS: one hindsight goal per sample, carried by its whole window (`None`: stored goal).
    sample_goals: Vec<Option<SkillGoal>>,
    /// Clean form: the Q input's counter (before the step) of relabelled window steps.
    counter_before: HashMap<usize, f32>,
}

impl Relabelled {
    /// Every sample keeps its stored goal.
    fn none(samples: usize) -> Self {
        Relabelled {
            her: HerRelabelling::default(),
            sample_goals: vec![None; samples],
            counter_before: HashMap::new(),
        }
    }
}

/// The steps of a batch's n-step windows and where each sample's window starts.
struct WindowSteps {
    steps: Vec<PolicyStep>,
    windows: Vec<NstepWindow>,
    sample_steps: Vec<usize>,
}

impl LowerReplay {
    /// Sample `batch` slots for factor policy `i` (P ∝ prio_i^0.4), relabel them by the
    /// method's [`Relabel`] mode, and build the n-step windows. HER's priority raises are
    /// written into tree i.
    pub fn sample_policy<R: Rng + ?Sized>(
        &mut self,
        i: usize,
        batch: usize,
        rng: &mut R,
    ) -> Result<PolicyBatch, ReplayError> {
        let n = self.num_factors();
        if i >= n {
            return Err(ReplayError::FactorOutOfRange {
                factor: i,
                num_factors: n,
            });
        }
        let slots = self.filled_only(self.policy_trees[i].sample(batch, rng));
        if slots.is_empty() && batch > 0 {
            return Err(ReplayError::Empty {
                what: "a policy batch",
            });
        }
        let weights = self.policy_trees[i].is_weights(&slots);
        self.refresh_valid();
        let nb = self.neighbourhood(&slots);
        let mut draw = || rng.random::<f64>();
        let relabelled = match self.settings.relabel {
            Relabel::Off => Relabelled::none(nb.samples.len()),
            Relabel::Graph => self.relabel_graphs(&nb, i, &mut draw),
            Relabel::FactorOnly => self.relabel_factor_only(&nb, i, &mut draw),
            Relabel::Goal => self.relabel_goals(&nb, i, &mut draw),
        };
        let WindowSteps {
            steps,
            windows,
            sample_steps,
        } = self.window_steps(&nb, i, &relabelled);
        let her = her_to_global(&relabelled.her, &nb.local);
        let (raise_slots, raise_prios): (Vec<usize>, Vec<f64>) =
            her.priority_updates.iter().copied().unzip();
        self.policy_trees[i].update(&raise_slots, &raise_prios);
        Ok(PolicyBatch {
            factor: i,
            sampled: self.stamp(slots),
            weights,
            sample_steps,
            steps,
            windows,
            her,
            gamma: self.settings.gamma,
        })
    }

    /// Copy the neighbourhoods of `slots` (HER horizon back, horizon or n forward).
    fn neighbourhood(&self, slots: &[usize]) -> Neighbourhood {
        let n = self.num_factors();
        let her = self.settings.her;
        let forward = her.horizon.max(self.settings.n_step);
        let local = LocalSegments::around(&self.rings(), slots, her.horizon, forward);
        let samples = slots
            .iter()
            .map(|&s| local.local(s).expect("samples are copied"))
            .collect();
        let pad = SkillGoal {
            row: GraphRow {
                factor: 0,
                parents: 0,
            },
            z: 0,
        };
        Neighbourhood {
            graphs: local.gather(skild_envs::Graph::empty(n), |g| {
                graph_at(&self.cols.graph, n, g)
            }),
            option_choice: local.gather(0, |g| self.cols.skill_factor[g] as usize),
            desired: local.gather(pad, |g| self.stored_goal(g)),
            samples,
            local,
        }
    }

    /// SkiLD's HER (spec §3.4): executions relabelled to graphs they induced, PSER-aware, and
    /// in the clean form the relabelled windows' counters recomputed for their new goal.
    fn relabel_graphs(
        &self,
        nb: &Neighbourhood,
        i: usize,
        draw: &mut dyn FnMut() -> f64,
    ) -> Relabelled {
        let rings = nb.local.rings();
        let pser_local = (self.pser[i].mean() != 0.0).then(|| {
            // HER reads only e and μ_i of the PSER state.
            let mut td_mean = RunningWindow::new(2, 1);
            td_mean.mean[0] = self.pser[i].mean();
            PserState {
                td_error: nb.local.gather(0.0, |g| self.pser[i].td_error[g]),
                td_mean,
            }
        });
        let mut her = self.her(nb, i, pser_local.as_ref(), &self.settings.her, draw);
        let mut counter_before = HashMap::new();
        // Clean form: the whole relabelled window gets counters for its new goal, the Q
        // input's counter (before the step) included.
        if self.settings.her_recompute_all_counters {
            for (s, before, after) in window_counters(&her, &rings, &nb.graphs, i) {
                her.counter_overrides.push((s, after));
                counter_before.insert(s, before);
            }
        }
        Relabelled {
            her,
            counter_before,
            ..Relabelled::none(nb.samples.len())
        }
    }

    /// HER ([`relabel`]) of factor `i`'s samples in the neighbourhood.
    fn her(
        &self,
        nb: &Neighbourhood,
        i: usize,
        pser: Option<&PserState>,
        cfg: &HerConfig,
        draw: &mut dyn FnMut() -> f64,
    ) -> HerRelabelling {
        let rings = nb.local.rings();
        relabel(
            &nb.her_slots(&rings),
            &nb.samples,
            i,
            &self.valid,
            pser,
            cfg,
            draw,
        )
    }

    /// Without graphs: no coin; only other factors' skills are relabelled, to (i, no parents, z).
    fn relabel_factor_only(
        &self,
        nb: &Neighbourhood,
        i: usize,
        draw: &mut dyn FnMut() -> f64,
    ) -> Relabelled {
        let factor_only = HerConfig {
            future_k: 1.0,
            ..self.settings.her
        };
        let mut her = self.her(nb, i, None, &factor_only, draw);
        for group in &mut her.groups {
            group.goal.row.parents = 0;
        }
        Relabelled {
            her,
            ..Relabelled::none(nb.samples.len())
        }
    }

    /// COInS: one hindsight goal per sample, carried by its whole window.
    fn relabel_goals(
        &self,
        nb: &Neighbourhood,
        i: usize,
        mut draw: &mut dyn FnMut() -> f64,
    ) -> Relabelled {
        let rings = nb.local.rings();
        let her = self.settings.her;
        let sample_goals = nb
            .samples
            .iter()
            .map(|&l| self.hindsight_goal(&rings, &nb.local, l, nb.desired[l], i, her, &mut draw))
            .collect();
        Relabelled {
            sample_goals,
            ..Relabelled::none(0)
        }
    }

    /// The n-step windows of the samples and their distinct steps, with the relabelled goals
    /// and counters.
    fn window_steps(&self, nb: &Neighbourhood, i: usize, relabelled: &Relabelled) -> WindowSteps {
        let n = self.num_factors();
        let rings = nb.local.rings();
        // Temporary overrides for this batch (later writes win, as sequential rewriting).
        let her = &relabelled.her;
        let goal_of: HashMap<usize, SkillGoal> = her.goal_overrides().collect();
        let counter_of: HashMap<usize, f32> = her.counter_overrides.iter().copied().collect();
        let count_idx_of: HashMap<usize, u32> = her.count_idx_overrides.iter().copied().collect();
        let terminated_local = nb.local.gather(false, |g| self.flags(g).terminated);
        let windows_local = nstep_windows(
            &rings,
            &vec![0.0; nb.local.num_slots()],
            &terminated_local,
            &nb.samples,
            self.settings.n_step,
            self.settings.gamma,
        );
        // COInS's nets do not see the reached counter (crate::coins).
        let no_counter = self.settings.relabel == Relabel::Goal;
        let sample_goals = &relabelled.sample_goals;

        // A step is shared by the windows that reach it with the same goal (a COInS window
        // with its own hindsight goal gets its own copies).
        let mut step_of: HashMap<(usize, Option<SkillGoal>), usize> = HashMap::new();
        let mut steps = Vec::new();
        for (w, &own_goal) in windows_local.iter().zip(sample_goals) {
            for &l in &w.chain {
                if step_of.contains_key(&(l, own_goal)) {
                    continue;
                }
                let g = nb.local.global(l).expect("chains stay on copied slots");
                step_of.insert((l, own_goal), steps.len());
                let flags: TransitionFlags = self.flags(g);
                let c_i = self.cols.graph[g * n + i];
                let desired = nb.desired[l];
                steps.push(PolicyStep {
                    slot: g,
                    obs: self.obs(g).to_vec(),
                    next_obs: self.next_obs(g).to_vec(),
                    action: self.cols.action[g],
                    desired: own_goal.unwrap_or(goal_of.get(&l).copied().unwrap_or(desired)),
                    relabelled: own_goal.is_some() || goal_of.contains_key(&l),
                    skill_factor: self.cols.skill_factor[g],
                    achieved_parents: c_i,
                    count_index: count_idx_of.get(&l).copied().unwrap_or(c_i),
                    counter_before: if no_counter {
                        0.0
                    } else {
                        relabelled
                            .counter_before
                            .get(&l)
                            .copied()
                            .unwrap_or(self.cols.counter_before[g] as f32)
                    },
                    counter_after: if no_counter {
                        0.0
                    } else {
                        counter_of
                            .get(&l)
                            .copied()
                            .unwrap_or(self.cols.counter_after[g] as f32)
                    },
                    terminated: flags.terminated,
                    segment_end: rings.is_segment_end(l),
                });
            }
        }
        let windows = windows_local
            .into_iter()
            .zip(sample_goals)
            .map(|(mut w, &own_goal)| {
                w.chain
                    .iter_mut()
                    .for_each(|l| *l = step_of[&(*l, own_goal)]);
                w
            })
            .collect();
        let sample_steps = nb
            .samples
            .iter()
            .zip(sample_goals)
            .map(|(&l, &own_goal)| step_of[&(l, own_goal)])
            .collect();
        WindowSteps {
            steps,
            windows,
            sample_steps,
        }
    }

    /// Priority update of tree i after a learn step with per-sample CE `td_errors`, (batch,):
    /// PSER decay over the segment's previous steps and the graph-count weight (§2.6).
    /// Slots overwritten since sampling are skipped.
    pub fn update_policy_priorities(
        &mut self,
        i: usize,
        sampled: &SampledSlots,
        td_errors: &[f32],
    ) -> Result<(), ReplayError> {
        let n = self.num_factors();
        if i >= n {
            return Err(ReplayError::FactorOutOfRange {
                factor: i,
                num_factors: n,
            });
        }
        check_len("td_errors", td_errors.len(), sampled.len())?;
        let (slots, td): (Vec<usize>, Vec<f32>) = (0..sampled.len())
            .filter(|&k| self.is_current(sampled, k))
            .map(|k| (sampled.slots[k], td_errors[k]))
            .unzip();
        if slots.is_empty() {
            return Ok(());
        }
        let cfg = self.settings.pser;
        // The batch mean PserState::update adds to μ_i's window, kept to rebuild it on load.
        let rho = cfg.max_prev_decay as f32;
        let mean = slots
            .iter()
            .zip(&td)
            .map(|(&s, d)| d.abs().max(rho * self.pser[i].td_error[s]) as f64)
            .sum::<f64>()
            / slots.len() as f64;
        push_bounded(&mut self.pser_mean_log[i], mean, TD_MEAN_WINDOW);
        let rings = make_rings(self.sub_size, &self.fills, &self.cols.done);
        let (counts, graph) = (&self.counts, &self.cols.graph);
        let weight = |s: usize| {
            graph_count_weight(
                counts.valid_count(i, graph[s * n + i]).max(0) as u64,
                cfg.graph_count_power,
            )
        };
        let writes = self.pser[i].update(&rings, &slots, &td, &cfg, weight);
        let (w_slots, w_prios): (Vec<usize>, Vec<f64>) = writes.into_iter().unzip();
        self.policy_trees[i].update(&w_slots, &w_prios);
        Ok(())
    }

    /// COInS's hindsight goal of the sample at local slot `l` for factor `i`'s net (`None`:
    /// it keeps its stored goal): a transition of i's own skill is relabelled with probability
    /// 1 − 1/future_k, another factor's always; the goal is a value i reaches at a uniformly
    /// drawn step from `l` to the end of its execution (at most the HER horizon)
    /// ([`crate::coins::hindsight_z`]).
    #[allow(clippy::too_many_arguments)]
    fn hindsight_goal(
        &self,
        rings: &crate::replay::ring::Rings,
        local: &LocalSegments,
        l: usize,
        stored: SkillGoal,
        i: usize,
        her: HerConfig,
        draw: &mut impl FnMut() -> f64,
    ) -> Option<SkillGoal> {
        let own = stored.row.factor as usize == i;
        if own {
            let p = if her.future_k > 1.0 {
                1.0 - 1.0 / her.future_k
            } else {
                0.0
            };
            if draw() >= p {
                return None;
            }
        }
        let mut future = vec![l];
        let mut cur = l;
        while future.len() < her.horizon.max(1) && !rings.is_segment_end(cur) {
            cur = rings.next(cur);
            future.push(cur);
        }
        let pick = ((draw() * future.len() as f64) as usize).min(future.len() - 1);
        let global = |s: usize| local.global(s).expect("HER stays on copied slots");
        let z = crate::coins::hindsight_z(
            self.spec,
            i,
            own.then_some(stored.z),
            self.obs(global(l)),
            self.next_obs(global(future[pick])),
            draw,
        );
        Some(SkillGoal {
            row: GraphRow {
                factor: i as u8,
                parents: if own { stored.row.parents } else { 0 },
            },
            z: z as usize,
        })
    }

    /// Stored desired goal of a slot.
    pub(crate) fn stored_goal(&self, g: usize) -> SkillGoal {
        SkillGoal {
            row: GraphRow {
                factor: self.cols.skill_factor[g],
                parents: self.cols.skill_parents[g],
            },
            z: self.cols.skill_z[g] as usize,
        }
    }
}

/// Clean-form counters (§3.4): for every relabelled window, the sticky counter after each step
/// is min(1, number of steps from the segment start up to it whose row i equals the goal row),
/// and the counter before it (the Q input) is the one after the previous step.
/// Returns (slot, counter before, counter after).
fn window_counters(
    her: &HerRelabelling,
    rings: &crate::replay::ring::Rings,
    graphs: &[skild_envs::Graph],
    i: usize,
) -> Vec<(usize, f32, f32)> {
    let mut out = Vec::new();
    for group in &her.groups {
        let goal = group.goal.row.parents;
        let Some(&first) = group.window.first() else {
            continue;
        };
        let mut reached = 0usize;
        let mut s = first;
        while rings.prev(s) != s {
            s = rings.prev(s);
            reached += usize::from(graphs[s].row(i) == goal);
        }
        for (k, &s) in group.window.iter().enumerate() {
            if k > 0 && group.window[k - 1] == s {
                continue;
            }
            let before = reached.min(1) as f32;
            reached += usize::from(graphs[s].row(i) == goal);
            out.push((s, before, reached.min(1) as f32));
        }
    }
    out
}

/// Map every slot of a local HER result to its global slot.
fn her_to_global(h: &HerRelabelling, local: &LocalSegments) -> HerRelabelling {
    let g = |l: usize| local.global(l).expect("HER stays on copied slots");
    HerRelabelling {
        sorted_samples: h.sorted_samples.iter().map(|&l| g(l)).collect(),
        sample_windows: h
            .sample_windows
            .iter()
            .map(|w| w.iter().map(|&l| g(l)).collect())
            .collect(),
        groups: h
            .groups
            .iter()
            .map(|r| RelabelledGroup {
                window: r.window.iter().map(|&l| g(l)).collect(),
                goal_slot: g(r.goal_slot),
                goal: r.goal,
            })
            .collect(),
        count_idx_overrides: h
            .count_idx_overrides
            .iter()
            .map(|&(l, c)| (g(l), c))
            .collect(),
        counter_overrides: h
            .counter_overrides
            .iter()
            .map(|&(l, c)| (g(l), c))
            .collect(),
        priority_updates: h.priority_updates.iter().map(|&(l, p)| (g(l), p)).collect(),
    }
}
