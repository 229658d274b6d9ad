//! The lower learner (spec §2.4, §4A.2): N factor Rainbow nets stacked in one online and one
//! target [`SkillNetwork`], trained together in one batched forward/backward.
//!
//! One call, for every factor i with more than one seen sub-graph (others are skipped, as the
//! reference skips their learn call):
//! 1. NoisyNet noise is resampled for the online and the target net (tianshou samples both at
//!    every learn call; at a target sync call the target takes the online noise);
//! 2. `sample_policy(i, lower.batch_size)` — PER (α 0.4) + HER + n-step windows;
//! 3. step rewards r = `lower_reward` (§3.2) with a_g of the (relabelled) desired row and the
//!    DIAYN term of *all* steps of all factors in one discriminator forward (only where it is
//!    switched on: give = 1 and a_g > 0 — elsewhere it is multiplied by 0); this forward
//!    needs none of step 4's, so it runs beside them, or ahead on both cores when the caller
//!    runs the call beside other work ([`LowerLearner::resolve_returns`]);
//! 4. C51 target: greedy action by the online net and distribution by the target net at the
//!    bootstrap state (s_{t+1} reference form, or s_{t+n} textbook, `lower.c51_target`),
//!    projected from the n-step shifted support;
//! 5. loss Σ_i mean_b w_b·CE_b (each factor net only sees its own loss), Adam(`lower.lr`) on the
//!    trained factors only (one step count each, as N separate optimisers), no grad clipping
//!    (tianshou's Rainbow has none); per-sample CE → `update_policy_priorities(i, …)`;
//! 6. factor i's target ← online every `lower.target_update_freq` of its learn calls.
//!
//! `train.method` ([`crate::methods`]) sets the number of stacked nets (1 for `diayn` and
//! `csd`), the step reward of step 3 (SkiLD's, the diversity term alone, CSD's or COInS's goal
//! reward) and whether step 5's priorities are written (only the graph methods prioritise their
//! replay); for `coins` only the nets of factors in the chain train.

use std::path::Path;

use crate::algo::c51::{cross_entropy_per_sample, BootstrapState, C51Support};
use crate::algo::goal::SkillGoal;
use crate::algo::nstep::NstepWindow;
use crate::algo::rewards::{lower_reward, AdaptiveDiaynGate, LowerRewardConfig};
use crate::config::{C51Target, SkildConfig};
use crate::methods::SkillReward;
use crate::nets::adam::Adam;
use crate::nets::skill_input::SkillInputLayout;
use crate::nets::skill_network::{Head, SkillNetwork, SkillNetworkConfig};
use crate::nets::{sorted_vars, SeededInit};
use crate::replay::{LowerReplay, PolicyBatch, PolicyStep, SampledSlots};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand::Rng;
use skild_envs::EnvSpec;

use super::discriminator::DiscriminatorLearner;
use super::tensor_file::{self, TensorFile, TensorWriter};
use super::{StepRewardModel, UpdateError};

/// What one lower call reports.
#[derive(Debug, Clone, PartialEq)]
pub struct LowerStats {
    /// Factor nets trained in this call.
    pub trained_factors: usize,
    /// Mean over trained factors of their IS-weighted C51 loss (0 when none trained).
    pub loss: f64,
    /// Unweighted mean per-sample CE over trained rows (the IS-weighted `loss` is not
    /// comparable over time: the weights change with the priorities).
    pub mean_ce: f64,
    /// Mean expected Q of the taken actions over trained rows (online net, before the step).
    pub mean_q: f64,
    /// Loss per factor (None = skipped).
    pub per_factor_loss: Vec<Option<f64>>,
}

/// What the skill rewards of a learn call read (step 3): the discriminator and the adaptive
/// gates (SkiLD, `skild-no-graph`, `diayn`) or the method's reward model (CSD's φ, DUSDi's
/// discriminators).
#[derive(Clone, Copy)]
pub struct SkillRewards<'a> {
    /// The discriminator.
    pub disc: &'a DiscriminatorLearner,
    /// The adaptive DIAYN gates a_g.
    pub gate: &'a AdaptiveDiaynGate,
    /// The method's reward model ([`SkillReward::Model`] only).
    pub model: Option<&'a dyn StepRewardModel>,
}

impl<'a> SkillRewards<'a> {
    /// The discriminator's and the gates' rewards (no reward model).
    pub fn new(disc: &'a DiscriminatorLearner, gate: &'a AdaptiveDiaynGate) -> Self {
        SkillRewards {
            disc,
            gate,
            model: None,
        }
    }
}

/// Online + target wide skill network with Adam (see the module doc).
pub struct LowerLearner {
    layout: SkillInputLayout,
    /// Factors N of the env (the replay's trees), which the skill nets may not match.
    env_factors: usize,
    /// The run's method (named in errors) and its lower reward.
    method: crate::config::Method,
    skill_reward: SkillReward,
    /// Graph methods train a factor net once it has seen two sub-graphs; the others whenever
    /// the replay holds data.
    graph_goals: bool,
    /// Are the replay's policy trees prioritised (`train.method`)?
    prioritised: bool,
    net_cfg: SkillNetworkConfig,
    support: C51Support,
    reward: LowerRewardConfig,
    bootstrap: BootstrapState,
    batch_size: usize,
    target_update_freq: u64,
    online_map: VarMap,
    online: SkillNetwork,
    online_vars: Vec<(String, Var)>,
    target_map: VarMap,
    target: SkillNetwork,
    target_vars: Vec<(String, Var)>,
    adam: Adam,
    calls: u64,
    factor_calls: Vec<u64>,
    /// COInS: per factor, its chain level's interaction gate (0 = not in the chain, its net
    /// does not train); empty for the other methods.
    coins_gates: Vec<u32>,
}

/// A learn call's replay data ([`LowerLearner::prepare`]), for [`LowerLearner::learn`].
pub struct PreparedLowerCall {
    /// Factor nets this call trains.
    trained: Vec<bool>,
    /// Per factor (None = skipped): its PER + HER batch.
    batches: Vec<Option<PolicyBatch>>,
    /// Step 3 done ahead ([`LowerLearner::resolve_returns`]): per factor, the batch's n-step
    /// windows with their returns.
    returns: Option<FactorReturns>,
}

/// What [`LowerLearner::learn`] returns: the call's stats and the new priorities.
pub type LearnOutcome = Result<(LowerStats, LowerPriorities), UpdateError>;

/// Per factor (None = skipped), the n-step windows of its batch with their returns.
type FactorReturns = Vec<Option<Vec<NstepWindow>>>;

/// A learn call's network inputs (see [`LowerLearner::encode_inputs`]).
struct FactorInputs {
    /// Encoded s per row, `(N, B, W)` flat.
    x_cur: Vec<f32>,
    /// Encoded bootstrap state per row, `(N, B, W)` flat.
    x_next: Vec<f32>,
    /// Taken action per row, `(N·B,)`.
    act: Vec<u32>,
    /// Loss weight per row, `(N·B,)`.
    weight: Vec<f32>,
    /// Rows used per factor (the rest of its B rows are padding).
    lens: Vec<usize>,
    /// B, the rows per factor.
    rows: usize,
}

/// The per-sample CE of a learn call: factor, its sampled slots and their new priorities.
#[derive(Debug, Default)]
pub struct LowerPriorities {
    per_factor: Vec<(usize, SampledSlots, Vec<f32>)>,
}

impl LowerPriorities {
    /// Write them into the replay's policy trees (step 5's `update_policy_priorities`).
    pub fn write_into(self, replay: &mut LowerReplay) -> Result<(), UpdateError> {
        for (f, sampled, ce) in self.per_factor {
            replay.update_policy_priorities(f, &sampled, &ce)?;
        }
        Ok(())
    }
}

impl LowerLearner {
    /// Fresh, seeded online net (target = copy) for `spec` with the `lower` settings of `cfg`.
    pub fn new(spec: &'static EnvSpec, cfg: &SkildConfig, seed: u64) -> Result<Self, UpdateError> {
        let l = &cfg.lower;
        let hidden = match l.hidden.as_slice() {
            [a, b] if a == b && *a > 0 => *a,
            _ => {
                return Err(UpdateError::Config {
                    key: "lower.hidden",
                    value: format!("{:?}", l.hidden),
                    why: "the skill network has two equal hidden layers, e.g. [512, 512]",
                })
            }
        };
        if l.batch_size == 0 || l.target_update_freq == 0 {
            return Err(UpdateError::Config {
                key: "lower.batch_size / lower.target_update_freq",
                value: format!("{} / {}", l.batch_size, l.target_update_freq),
                why: "must be at least 1",
            });
        }
        let layout = SkillInputLayout::for_config(spec, cfg);
        let method = cfg.train.method;
        let net_cfg = SkillNetworkConfig {
            factors: method.skill_nets(spec.num_factors()),
            input_dim: layout.width(),
            num_actions: spec.num_actions(),
            num_atoms: l.num_atoms,
            hidden,
            sigma0: l.noisy_sigma0,
        };
        let online_map = VarMap::new();
        let online = SkillNetwork::new(SeededInit::var_builder(&online_map, seed), &net_cfg)?;
        let target_map = VarMap::new();
        let target = SkillNetwork::new(SeededInit::var_builder(&target_map, seed), &net_cfg)?;
        let online_vars = sorted_vars(&online_map);
        let target_vars = sorted_vars(&target_map);
        for ((_, t), (_, o)) in target_vars.iter().zip(&online_vars) {
            t.set(o.as_tensor())?;
        }
        let adam = Adam::stacked(online_vars.clone(), l.lr, net_cfg.factors)?;
        Ok(LowerLearner {
            layout,
            env_factors: spec.num_factors(),
            method,
            skill_reward: method.skill_reward(),
            graph_goals: method.graph_goals(),
            prioritised: method.prioritised(),
            net_cfg,
            support: C51Support::new(l.v_min as f32, l.v_max as f32, l.num_atoms),
            reward: LowerRewardConfig {
                graph_reward_scale: l.graph_reward_scale,
                negative_constant: l.reached_graph_negative_constant,
                // Without diversity the term is off everywhere (no discriminator trains).
                diayn_scale: if method.trains_discriminator() {
                    l.diayn_scale
                } else {
                    0.0
                },
                reached_threshold: 1.0,
                timeout: cfg.option.timeout as usize,
                num_classes: cfg.skill_classes(),
            },
            bootstrap: match l.c51_target {
                C51Target::Reference => BootstrapState::SampledNext,
                C51Target::Textbook => BootstrapState::WindowEnd,
            },
            batch_size: l.batch_size,
            target_update_freq: l.target_update_freq,
            online_map,
            online,
            online_vars,
            target_map,
            target,
            target_vars,
            adam,
            calls: 0,
            factor_calls: vec![0; net_cfg.factors],
            coins_gates: if method.spec().gated_nets() {
                vec![0; net_cfg.factors]
            } else {
                Vec::new()
            },
        })
    }

    /// One learn call of every factor net with enough data (see the module doc): the three
    /// parts below, one after the other.
    pub fn update<R: Rng + ?Sized>(
        &mut self,
        replay: &mut LowerReplay,
        rewards: SkillRewards<'_>,
        rng: &mut R,
    ) -> Result<LowerStats, UpdateError> {
        let call = self.prepare(replay, rng)?;
        let (stats, priorities) = self.learn(call, rewards)?;
        priorities.write_into(replay)?;
        Ok(stats)
    }

    /// Steps 1–2 of a learn call, everything that reads the replay or draws randomness: the
    /// noise and the PER + HER batches. [`Self::learn`] takes it from there without the
    /// replay, so it can run beside other work on the replay's data.
    pub fn prepare<R: Rng + ?Sized>(
        &mut self,
        replay: &mut LowerReplay,
        rng: &mut R,
    ) -> Result<PreparedLowerCall, UpdateError> {
        let n = self.net_cfg.factors;
        if replay.num_factors() != self.env_factors {
            return Err(UpdateError::Length {
                what: "replay factors",
                got: replay.num_factors(),
                expected: self.env_factors,
            });
        }
        let trained: Vec<bool> = (0..n)
            .map(|i| {
                if self.graph_goals {
                    replay.counts().seen(i).len() > 1
                } else if self.skill_reward == SkillReward::Coins {
                    self.coins_gates[i] != 0 && !replay.is_empty()
                } else {
                    !replay.is_empty()
                }
            })
            .collect();
        self.calls += 1;
        if !trained.iter().any(|t| *t) {
            return Ok(PreparedLowerCall {
                trained,
                batches: Vec::new(),
                returns: None,
            });
        }

        // 1. Noise (a sync call gives the target the online noise, as tianshou's state copy).
        self.online.resample_noise(rng)?;
        self.target.resample_noise(rng)?;
        let sync_now: Vec<bool> = (0..n)
            .map(|f| trained[f] && self.factor_calls[f].is_multiple_of(self.target_update_freq))
            .collect();
        self.copy_noise_to_target(&sync_now)?;

        // 2. Batches.
        let mut batches: Vec<Option<PolicyBatch>> = Vec::with_capacity(n);
        for (i, &t) in trained.iter().enumerate() {
            batches.push(if t {
                Some(replay.sample_policy(i, self.batch_size, rng)?)
            } else {
                None
            });
        }
        Ok(PreparedLowerCall {
            trained,
            batches,
            returns: None,
        })
    }

    /// Step 3 of a prepared call ahead of [`Self::learn`], for a caller that keeps the other
    /// core busy with other work during `learn` (then its discriminator forward has both cores
    /// to itself here, instead of one beside the network forwards there).
    pub fn resolve_returns(
        &self,
        call: &mut PreparedLowerCall,
        rewards: SkillRewards<'_>,
    ) -> Result<(), UpdateError> {
        call.returns = Some(self.nstep_returns(&call.batches, rewards)?);
        Ok(())
    }

    /// A prepared call beside `other` (the paired step, `train.parallel_updates`): step 3
    /// ahead on both cores ([`Self::resolve_returns`]), then [`Self::learn`] on one core while
    /// `other` takes the second. Returns what `other` returned and what `learn` returned.
    pub fn learn_beside<T: Send>(
        &mut self,
        mut call: PreparedLowerCall,
        rewards: SkillRewards<'_>,
        other: impl FnOnce() -> T + Send,
    ) -> Result<(T, LearnOutcome), UpdateError> {
        self.resolve_returns(&mut call, rewards)?;
        Ok(rayon::join(other, || self.learn(call, rewards)))
    }

    /// Steps 3–6 of a learn call on a [`Self::prepare`]d one: rewards beside the forwards
    /// (unless [`Self::resolve_returns`] did them), loss, Adam, target sync. The new priorities
    /// are returned for the caller to write into the replay.
    pub fn learn(&mut self, call: PreparedLowerCall, rewards: SkillRewards<'_>) -> LearnOutcome {
        let n = self.net_cfg.factors;
        let PreparedLowerCall {
            trained,
            batches,
            returns,
        } = call;
        if !trained.iter().any(|t| *t) {
            let stats = LowerStats {
                trained_factors: 0,
                loss: 0.0,
                mean_ce: 0.0,
                mean_q: 0.0,
                per_factor_loss: vec![None; n],
            };
            return Ok((stats, LowerPriorities::default()));
        }

        // 4. Inputs at s and at the bootstrap state; padding rows have weight 0.
        let FactorInputs {
            x_cur,
            x_next,
            act,
            weight,
            lens,
            rows: b,
        } = self.encode_inputs(&batches);
        let w = self.layout.width();
        let dev = Device::Cpu;
        let x_cur = Tensor::from_vec(x_cur, (n, b, w), &dev)?;
        let x_next = Tensor::from_vec(x_next, (n, b, w), &dev)?;

        // 5. Forwards: online at s and s' under one noise draw, target at s'. The target's
        // pass is independent of the online ones, and step 3's rewards (the discriminator
        // forward) of all three, so rayon runs the three jobs on both cores.
        // Only the taken action's distribution at s enters the loss, and only the greedy
        // action's at s' the target, so their softmax runs over those atoms alone.
        let atoms = self.net_cfg.num_atoms;
        let act_t = Tensor::from_vec(act, n * b, &dev)?;
        let ((online_outs, target_out), returns) = rayon::join(
            || {
                rayon::join(
                    || {
                        self.online.forward_heads(
                            &[(&x_cur, Head::Action(&act_t)), (&x_next, Head::AllActions)],
                            true,
                        )
                    },
                    || self.target.forward_heads(&[(&x_next, Head::Logits)], true),
                )
            },
            // 3. Rewards and n-step returns.
            || match returns {
                Some(r) => Ok(r),
                None => self.nstep_returns(&batches, rewards),
            },
        );
        let returns = returns?;
        let mut outs = online_outs?;
        let p_next_online: Vec<f32> = outs.pop().expect("two outputs").flatten_all()?.to_vec1()?;
        let cur = outs.pop().expect("two outputs");
        let target_logits = target_out?.remove(0);

        let target = self.c51_target(&p_next_online, &target_logits, &returns, b)?;
        let weight_t = Tensor::from_vec(weight.clone(), n * b, &dev)?;
        let ce = cross_entropy_per_sample(&target, &cur)?;
        let loss = (&ce * &weight_t)?.sum_all()?;
        let grads = loss.backward()?;
        self.adam.step_groups(&grads, 1.0, &trained)?;

        // Stats, priorities, target sync.
        let ce_v: Vec<f32> = ce.to_vec1()?;
        let support = Tensor::from_slice(&self.support.atoms, atoms, &dev)?;
        let q_taken: Vec<f32> = cur.detach().broadcast_mul(&support)?.sum(1)?.to_vec1()?;
        let mut per_factor_loss = vec![None; n];
        let (mut q_sum, mut ce_sum, mut q_rows) = (0f64, 0f64, 0usize);
        let mut priorities = LowerPriorities::default();
        for (f, pb) in batches.into_iter().enumerate() {
            let Some(pb) = pb else { continue };
            let rows = f * b..f * b + lens[f];
            let l: f64 = rows
                .clone()
                .map(|r| ce_v[r] as f64 * weight[r] as f64)
                .sum();
            per_factor_loss[f] = Some(l);
            q_sum += rows.clone().map(|r| q_taken[r] as f64).sum::<f64>();
            ce_sum += rows.clone().map(|r| ce_v[r] as f64).sum::<f64>();
            q_rows += lens[f];
            if self.prioritised {
                priorities
                    .per_factor
                    .push((f, pb.sampled, ce_v[rows].to_vec()));
            }
        }
        let mut sync = vec![false; n];
        for f in 0..n {
            if trained[f] {
                self.factor_calls[f] += 1;
                sync[f] = self.factor_calls[f].is_multiple_of(self.target_update_freq);
            }
        }
        self.copy_weights_to_target(&sync)?;
        let done: Vec<f64> = per_factor_loss.iter().flatten().copied().collect();
        let stats = LowerStats {
            trained_factors: done.len(),
            loss: done.iter().sum::<f64>() / done.len() as f64,
            mean_ce: ce_sum / q_rows.max(1) as f64,
            mean_q: q_sum / q_rows.max(1) as f64,
            per_factor_loss,
        };
        Ok((stats, priorities))
    }

    /// The network inputs of a call's batches, `(N, B, W)` with B the longest batch: encoded
    /// s and bootstrap state per row, the taken action and the row's loss weight (tianshou: the
    /// batch mean of w·CE, so w / batch length; 0 on padding rows).
    fn encode_inputs(&self, batches: &[Option<PolicyBatch>]) -> FactorInputs {
        let n = self.net_cfg.factors;
        let b = batches
            .iter()
            .flatten()
            .map(|pb| pb.sample_steps.len())
            .max()
            .unwrap_or(0)
            .max(1);
        let w = self.layout.width();
        let mut x_cur = vec![0f32; n * b * w];
        let mut x_next = vec![0f32; n * b * w];
        let mut act = vec![0u32; n * b];
        let mut weight = vec![0f32; n * b];
        let mut lens = vec![0usize; n];
        for (f, pb) in batches.iter().enumerate() {
            let Some(pb) = pb else { continue };
            lens[f] = pb.sample_steps.len();
            // The windows' chains and bootstrap slots; their returns come in step 3.
            for (k, (&s, win)) in pb.sample_steps.iter().zip(&pb.windows).enumerate() {
                let row = f * b + k;
                let step = &pb.steps[s];
                self.layout.encode_into(
                    &step.obs,
                    step.desired,
                    step.counter_before,
                    &mut x_cur[row * w..(row + 1) * w],
                );
                let boot = &pb.steps[self.bootstrap.slot(win)];
                self.layout.encode_into(
                    &boot.next_obs,
                    boot.desired,
                    boot.counter_after,
                    &mut x_next[row * w..(row + 1) * w],
                );
                act[row] = step.action as u32;
                weight[row] = pb.weights[k] / lens[f] as f32;
            }
        }
        FactorInputs {
            x_cur,
            x_next,
            act,
            weight,
            lens,
            rows: b,
        }
    }

    /// The C51 target distribution of every row, `(N·B, atoms)` (§2.4, Double DQN): the target
    /// net's distribution of the online net's greedy action at the bootstrap state, projected
    /// from the row's n-step shifted support. `p_next_online` holds the online net's
    /// probabilities of every action there, `(N·B, actions, atoms)` flat.
    fn c51_target(
        &self,
        p_next_online: &[f32],
        target_logits: &Tensor,
        returns: &FactorReturns,
        b: usize,
    ) -> Result<Tensor, UpdateError> {
        let n = self.net_cfg.factors;
        let (na, atoms) = (self.net_cfg.num_actions, self.net_cfg.num_atoms);
        let dev = Device::Cpu;
        let table = na * atoms;
        let a_star: Vec<u32> = (0..n * b)
            .map(|row| {
                let online_row = &p_next_online[row * table..(row + 1) * table];
                self.support.greedy_action(online_row) as u32
            })
            .collect();
        let a_star = Tensor::from_vec(a_star, n * b, &dev)?;
        let p_next_target: Vec<f32> = SkillNetwork::action_probs(target_logits, &a_star)?
            .flatten_all()?
            .to_vec1()?;
        let mut target = vec![0f32; n * b * atoms];
        for (f, windows) in returns.iter().enumerate() {
            let Some(windows) = windows else { continue };
            for (k, win) in windows.iter().enumerate() {
                let row = f * b + k;
                let dist = &p_next_target[row * atoms..(row + 1) * atoms];
                let m = self.support.project(&self.support.shifted(win), dist);
                target[row * atoms..(row + 1) * atoms].copy_from_slice(&m);
            }
        }
        Ok(Tensor::from_vec(target, (n * b, atoms), &dev)?)
    }

    /// Per factor (None = skipped), the n-step windows of its batch with their returns: step
    /// rewards of the method's kind, with one forward of its reward model over every factor's
    /// steps.
    fn nstep_returns(
        &self,
        batches: &[Option<PolicyBatch>],
        rewards: SkillRewards<'_>,
    ) -> Result<FactorReturns, UpdateError> {
        let step_rewards = match self.skill_reward {
            SkillReward::Skild => self.skild_rewards(batches, rewards)?,
            SkillReward::Diversity => diversity_rewards(batches, rewards.disc)?,
            SkillReward::Model => {
                let model = rewards.model.ok_or_else(|| UpdateError::Config {
                    key: "train.method",
                    value: self.method.name().into(),
                    why: "its skill reward needs the reward model trained beside the skill nets",
                })?;
                model_rewards(batches, model)?
            }
            SkillReward::Coins => self.coins_rewards(batches),
        };
        batches
            .iter()
            .zip(step_rewards)
            .map(|(b, r)| match b {
                Some(batch) => Ok(Some(batch.nstep_returns(&r)?)),
                None => Ok(None),
            })
            .collect()
    }

    /// SkiLD's step rewards (spec §3.2): the DIAYN term only where it is switched on (give = 1
    /// and a_g > 0; λ = 0 switches it off everywhere, as `skild-no-diversity` does).
    fn skild_rewards(
        &self,
        batches: &[Option<PolicyBatch>],
        rewards: SkillRewards<'_>,
    ) -> Result<Vec<Vec<f32>>, UpdateError> {
        let (disc, gate) = (rewards.disc, rewards.gate);
        let cfg = &self.reward;
        let gives = |counter: f32| counter as f64 * cfg.timeout as f64 >= cfg.reached_threshold;
        // (factor, step) of every step whose DIAYN term is switched on.
        let mut wanted: Vec<(usize, usize)> = Vec::new();
        let mut goals: Vec<SkillGoal> = Vec::new();
        let mut next_obs: Vec<&[u8]> = Vec::new();
        for (f, b) in batches.iter().enumerate() {
            let Some(b) = b else { continue };
            for (s, step) in b.steps.iter().enumerate() {
                if cfg.diayn_scale != 0.0
                    && gives(step.counter_after)
                    && gate.a_g(step.desired.row) != 0.0
                {
                    wanted.push((f, s));
                    goals.push(step.desired);
                    next_obs.push(&step.next_obs);
                }
            }
        }
        let log_q = disc.log_q_plus_log_k(&goals, &next_obs)?;
        let mut diayn: Vec<Vec<f64>> = batches
            .iter()
            .map(|b| vec![0.0; b.as_ref().map_or(0, |b| b.steps.len())])
            .collect();
        for (&(f, s), q) in wanted.iter().zip(log_q) {
            diayn[f][s] = q;
        }
        Ok(batches
            .iter()
            .zip(diayn)
            .map(|(b, d)| match b {
                Some(batch) => batch
                    .steps
                    .iter()
                    .zip(&d)
                    .map(|(step, &q)| {
                        lower_reward(step.counter_after, gate.a_g(step.desired.row), q, cfg) as f32
                    })
                    .collect(),
                None => Vec::new(),
            })
            .collect())
    }

    /// COInS's step rewards ([`crate::coins::reward`]): factor f's net is rewarded where s'
    /// reaches the step's (relabelled) goal of f and the step's graph row of f has the edge of
    /// f's chain gate.
    fn coins_rewards(&self, batches: &[Option<PolicyBatch>]) -> Vec<Vec<f32>> {
        let spec = self.layout.spec();
        batches
            .iter()
            .enumerate()
            .map(|(f, b)| match b {
                Some(batch) => batch
                    .steps
                    .iter()
                    .map(|step| {
                        if step.desired.row.factor as usize != f {
                            return 0.0;
                        }
                        crate::coins::reward(
                            spec,
                            f,
                            step.desired.z,
                            &step.next_obs,
                            step.achieved_parents,
                            self.coins_gates[f],
                        )
                    })
                    .collect(),
                None => Vec::new(),
            })
            .collect()
    }

    /// COInS: the chain's gate of every factor ([`crate::coins::CoinsChain::gates`]); a factor
    /// with gate 0 is outside the chain and its net does not train.
    pub fn set_coins_gates(&mut self, gates: &[u32]) {
        if self.skill_reward == SkillReward::Coins {
            self.coins_gates = gates.to_vec();
            self.coins_gates.resize(self.net_cfg.factors, 0);
        }
    }

    /// COInS: the gates in use.
    pub fn coins_gates(&self) -> &[u32] {
        &self.coins_gates
    }

    /// Copy the online weights of the factors with `which[f]` into the target net.
    fn copy_weights_to_target(&self, which: &[bool]) -> Result<(), UpdateError> {
        if !which.iter().any(|w| *w) {
            return Ok(());
        }
        for ((_, t), (_, o)) in self.target_vars.iter().zip(&self.online_vars) {
            t.set(&mix_factors(o.as_tensor(), t.as_tensor(), which)?)?;
        }
        Ok(())
    }

    /// Copy the online NoisyNet noise of the factors with `which[f]` into the target net.
    fn copy_noise_to_target(&self, which: &[bool]) -> Result<(), UpdateError> {
        if !which.iter().any(|w| *w) {
            return Ok(());
        }
        for ((_, o), (_, t)) in self
            .online
            .noisy_layers()
            .iter()
            .zip(self.target.noisy_layers().iter())
        {
            let (oi, oo) = o.noise()?;
            let (ti, to) = t.noise()?;
            t.set_noise(mix_factors(&oi, &ti, which)?, mix_factors(&oo, &to, which)?)?;
        }
        Ok(())
    }

    /// The online net (what acts).
    pub fn online(&self) -> &SkillNetwork {
        &self.online
    }

    /// The online weights (what actors load to act).
    pub fn online_varmap(&self) -> &VarMap {
        &self.online_map
    }

    /// The target net.
    pub fn target(&self) -> &SkillNetwork {
        &self.target
    }

    /// The target weights.
    pub fn target_varmap(&self) -> &VarMap {
        &self.target_map
    }

    /// The input layout of every factor net.
    pub fn input_layout(&self) -> &SkillInputLayout {
        &self.layout
    }

    /// The network sizes.
    pub fn net_config(&self) -> &SkillNetworkConfig {
        &self.net_cfg
    }

    /// Update calls so far (trained or not).
    pub fn calls(&self) -> u64 {
        self.calls
    }

    /// Learn calls per factor net (the target-sync clock).
    pub fn factor_calls(&self) -> &[u64] {
        &self.factor_calls
    }

    /// Current NoisyNet noise of both nets, named `<net>.<layer>.eps_in|eps_out`.
    fn noise_tensors(&self) -> Result<Vec<(String, Tensor)>, UpdateError> {
        let mut out = Vec::new();
        for (tag, net) in [("online", &self.online), ("target", &self.target)] {
            for (name, layer) in net.noisy_layers() {
                let (i, o) = layer.noise()?;
                out.push((format!("noise.{tag}.{name}.eps_in"), i));
                out.push((format!("noise.{tag}.{name}.eps_out"), o));
            }
        }
        Ok(out)
    }

    /// Save online and target weights, noise, Adam state and counters to one file.
    pub fn save(&self, path: &Path) -> Result<(), UpdateError> {
        TensorWriter::default()
            .vars("online.", &self.online_vars)
            .vars("target.", &self.target_vars)
            .tensors(self.noise_tensors()?)
            .adam("adam.", &self.adam)?
            .counter("meta.calls", self.calls)?
            .tensor(
                "meta.factor_calls",
                tensor_file::counters(&self.factor_calls)?,
            )
            .write(path)
    }

    /// Restore a file written by [`LowerLearner::save`]; on error nothing changes.
    pub fn load(&mut self, path: &Path) -> Result<(), UpdateError> {
        let f = TensorFile::read(path)?;
        let online = f.vars("online.", &self.online_vars)?;
        let target = f.vars("target.", &self.target_vars)?;
        let noise = self
            .noise_tensors()?
            .into_iter()
            .map(|(name, t)| f.get(&name, t.dims(), DType::F32))
            .collect::<Result<Vec<_>, _>>()?;
        let calls = f.counters("meta.calls", 1)?[0];
        let factor_calls = f.counters("meta.factor_calls", self.net_cfg.factors)?;
        f.load_adam("adam.", &mut self.adam)?;
        tensor_file::set_vars(&self.online_vars, &online)?;
        tensor_file::set_vars(&self.target_vars, &target)?;
        let mut noise = noise.into_iter();
        for net in [&self.online, &self.target] {
            for (_, layer) in net.noisy_layers() {
                let (i, o) = (noise.next(), noise.next());
                if let (Some(i), Some(o)) = (i, o) {
                    layer.set_noise(i, o)?;
                }
            }
        }
        self.calls = calls;
        self.factor_calls = factor_calls;
        Ok(())
    }
}

/// The diversity reward of every step of every batch, log q(z | ·) + log K = log q(z | ·) −
/// log p(z) with the uniform prior (`skild-no-graph`, `diayn`), in one discriminator forward.
fn diversity_rewards(
    batches: &[Option<PolicyBatch>],
    disc: &DiscriminatorLearner,
) -> Result<Vec<Vec<f32>>, UpdateError> {
    let steps = batches.iter().flatten().flat_map(|b| &b.steps);
    let goals: Vec<SkillGoal> = steps.clone().map(|s| s.desired).collect();
    let next_obs: Vec<&[u8]> = steps.map(|s| s.next_obs.as_slice()).collect();
    let mut log_q = disc.log_q_plus_log_k(&goals, &next_obs)?.into_iter();
    Ok(batches
        .iter()
        .map(|b| match b {
            Some(batch) => batch
                .steps
                .iter()
                .map(|_| log_q.next().expect("one value per step") as f32)
                .collect(),
            None => Vec::new(),
        })
        .collect())
}

/// The reward model's reward of every step of every batch, in one forward.
fn model_rewards(
    batches: &[Option<PolicyBatch>],
    model: &dyn StepRewardModel,
) -> Result<Vec<Vec<f32>>, UpdateError> {
    let steps: Vec<&PolicyStep> = batches.iter().flatten().flat_map(|b| &b.steps).collect();
    let mut r = model.step_rewards(&steps)?.into_iter();
    Ok(batches
        .iter()
        .map(|b| match b {
            Some(batch) => batch
                .steps
                .iter()
                .map(|_| r.next().expect("one value per step"))
                .collect(),
            None => Vec::new(),
        })
        .collect())
}

/// Per leading-dim slice f: `from[f]` where `which[f]`, else `keep[f]`.
fn mix_factors(from: &Tensor, keep: &Tensor, which: &[bool]) -> candle_core::Result<Tensor> {
    if which.iter().all(|w| *w) {
        return from.copy();
    }
    let parts = which
        .iter()
        .enumerate()
        .map(|(f, &w)| {
            if w {
                from.narrow(0, f, 1)
            } else {
                keep.narrow(0, f, 1)
            }
        })
        .collect::<candle_core::Result<Vec<_>>>()?;
    Tensor::cat(&parts, 0)
}
