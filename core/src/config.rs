//! The run configuration: every hyperparameter of `shared/spec/skild.md` §5 as a typed key whose
//! doc comment says what it means and whose `Default` impl holds the spec's value (the one place
//! a default is written). Built in layers (defaults, TOML files, `--set` overrides; unknown keys
//! are errors), validated, and written resolved beside each checkpoint (`config.toml`).

pub mod docs;
mod layers;
#[cfg(test)]
mod preset_tests;

pub use docs::{key_docs, ConfigDocs, KeyDoc};
pub use layers::{KeyOverride, LayeredConfig};

use crate::algo::dynamics_priority::DynamicsPriority;
pub use crate::methods::{CoinsConfig, CsdConfig, DusdiConfig, Method};
use crate::methods::{MethodSections, SkillSpaceInputs};
use serde::{Deserialize, Serialize};
use skild_config_derive::ConfigDocs;
use std::path::{Path, PathBuf};

/// Errors of loading or validating a config.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("config {path}: {msg}")]
    Parse { path: String, msg: String },
    #[error("config {layer}: key `{key}`: {msg}")]
    Key {
        layer: String,
        key: String,
        msg: String,
    },
    #[error("--set {arg:?}: {why}")]
    SetSyntax { arg: String, why: &'static str },
    #[error("config key `{key}` = {value}: {why}")]
    Invalid {
        key: &'static str,
        value: String,
        why: &'static str,
    },
}

/// Where the per-transition dependency graphs come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GraphSource {
    /// Learned dynamics model + pCMI inference (§2.1; Printer and Cleaning Car in the paper).
    Learned,
    /// The env's ground-truth factor graph (Thawing in the paper); removes the dynamics warm-up.
    GroundTruth,
}

impl GraphSource {
    /// The config and CLI name (`learned`, `ground-truth`).
    pub fn name(self) -> &'static str {
        match self {
            GraphSource::Learned => "learned",
            GraphSource::GroundTruth => "ground-truth",
        }
    }
}

/// When the learner process acknowledges a stored batch (the `acks`/`synchronous_commit` choice
/// of Kafka and PostgreSQL).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Durability {
    /// Once the batch is in the ingest log, written to the OS: an acknowledged batch survives a
    /// crash of the learner process, not of the machine.
    #[default]
    Process,
    /// Once an fsync of the ingest log covers the batch: it survives the loss of the machine.
    /// The batches stored in one drain of the inboxes share one fsync (group commit).
    Host,
}

impl Durability {
    /// The config and CLI name (`process`, `host`).
    pub fn name(self) -> &'static str {
        match self {
            Durability::Process => "process",
            Durability::Host => "host",
        }
    }
}

/// Which phase a run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Reward-free skill learning (§1.1).
    SkillLearning,
    /// Downstream task with frozen skills (§1.2).
    TaskLearning,
}

/// Environment selection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Env id (`installing_printer`, `thawing`, `cleaning_car`, `minecraft2d`).
    pub id: String,
    /// Downstream task (task phase); empty = the env's default task.
    pub task: String,
    /// Training envs stepped together (the reference's num_train_envs).
    pub num_envs: usize,
    /// Test episodes after every test interval (the reference's test_ep_per_epoch).
    pub test_episodes: usize,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            id: "installing_printer".into(),
            task: String::new(),
            num_envs: 20,
            test_episodes: 10,
        }
    }
}

/// The training schedule (§1.1, §1.2): phases and update ratios per env step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Method of the comparison: `skild`, `skild-no-diversity`, `skild-no-graph`, `diayn`,
    /// `csd`, `coins`, or a flat method, `ppo` or `elden`, which needs `--task` and no skills (`--method`
    /// sets it; baselines.md, docs/methods.md, docs/methods-flat.md).
    pub method: Method,
    /// Which phase this run trains: `skill-learning` or `task-learning` (`train --task` sets it).
    pub mode: Mode,
    /// Graph source for rewards and counts: `learned` (dynamics model + pCMI) or `ground-truth`.
    pub graphs: GraphSource,
    /// Env steps of the run (counted after the random pre-fill); the paper runs the printer for
    /// 2M and the other envs for 10M.
    pub env_steps: u64,
    /// Random pre-fill (random graph and primitive actions), not counted in `env_steps`.
    pub init_random_steps: u64,
    /// Learned graphs only: random actions, only the dynamics trains; counts reset at its end.
    pub dynamics_warmup_steps: u64,
    /// Ground-truth graphs: upper random while the lower level learns.
    pub lower_warmup_steps: u64,
    /// Gradient steps of EACH factor's skill network per env step.
    pub policy_updates_per_env_step: f64,
    /// Discriminator gradient steps per env step (CSD's φ, λ and density steps under
    /// `train.method = csd`).
    pub diayn_updates_per_env_step: f64,
    /// Dynamics gradient steps per env step (also during warm-up).
    pub dynamics_updates_per_env_step: f64,
    /// Env steps between graph-selection PPO updates (the reference's collect block).
    pub upper_update_every_env_steps: u64,
    /// Flat methods: env steps (all actors together) between PPO updates of the flat policy,
    /// which decides every env step (the rollout of the former `--baseline ppo`).
    pub flat_update_every_env_steps: u64,
    /// Env steps between adaptive-DIAYN coefficient refreshes and history updates.
    pub schedule_every_env_steps: u64,
    /// Env steps between test evaluations.
    pub test_every_env_steps: u64,
    /// Env steps between checkpoints.
    pub checkpoint_every_env_steps: u64,
    /// Env steps between weight publications to actors (also after every upper update).
    pub publish_weights_every_env_steps: u64,
    /// Numbered checkpoints kept besides `latest`.
    pub keep_checkpoints: usize,
    /// Seed of every RNG stream of the run.
    pub seed: u64,
    /// Learned graphs: run each dynamics gradient step beside a skill-network step, on two
    /// threads. Both batches are drawn from the replay first and both write-backs applied
    /// after, in a fixed order, so a run stays reproducible; the skill step then sees the
    /// graphs re-inferred by the dynamics steps before it, not by the one beside it. `false`:
    /// all dynamics steps, then all skill steps.
    pub parallel_updates: bool,
    /// Learner process: when a batch is acknowledged. `process`: once in the ingest log (a
    /// crash of the learner loses nothing acknowledged, a crash of the host may); `host`: once
    /// an fsync of the log covers it, shared by the batches of one drain (docs/deploy.md has
    /// the cost).
    pub durability: Durability,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            method: Method::default(),
            mode: Mode::SkillLearning,
            graphs: GraphSource::Learned,
            env_steps: 2_000_000,
            init_random_steps: 10_000,
            dynamics_warmup_steps: 300_000,
            lower_warmup_steps: 200_000,
            policy_updates_per_env_step: 0.2,
            diayn_updates_per_env_step: 0.05,
            dynamics_updates_per_env_step: 0.2,
            upper_update_every_env_steps: 100_000,
            flat_update_every_env_steps: 2048,
            schedule_every_env_steps: 100_000,
            test_every_env_steps: 100_000,
            checkpoint_every_env_steps: 50_000,
            publish_weights_every_env_steps: 500,
            keep_checkpoints: 3,
            seed: 0,
            parallel_updates: true,
            durability: Durability::Process,
        }
    }
}

/// Skill execution (§3.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct OptionConfig {
    /// Skill length T in env steps (the reference code's; the paper's table gives a longer T
    /// for Mini-BEHAVIOR).
    pub timeout: u32,
    /// Diversity classes K of z (SkiLD and `skild-no-graph`; `skild-no-diversity` has K = 1).
    pub num_diversity_classes: usize,
    /// Skills K of `diayn` and `csd`: z ∈ 0..K, uniform prior. Choice: 16, the round figure
    /// baselines.md §2 suggests (the CSD paper's discrete runs also use 16).
    pub num_skills: usize,
}

impl Default for OptionConfig {
    fn default() -> Self {
        OptionConfig {
            timeout: 20,
            num_diversity_classes: 4,
            num_skills: 16,
        }
    }
}

/// Which C51 bootstrap the lower Rainbow uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum C51Target {
    /// tianshou: next distribution and greedy action at s_{t+1}, support shifted by the n-step return.
    Reference,
    /// Textbook n-step C51: distribution and greedy action at s_{t+n}.
    Textbook,
}

/// The factored skill policy: one Rainbow network per factor (§2.4) and its reward (§3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct LowerConfig {
    /// Discount γ of the skill networks' C51 targets (per env step).
    pub gamma: f64,
    /// Steps n of the n-step return (within one skill execution).
    pub n_step: usize,
    /// Adam learning rate of each skill network.
    pub lr: f64,
    /// Transitions per skill-network gradient step.
    pub batch_size: usize,
    /// Hidden widths of each skill network's MLP torso (and of its dueling streams).
    pub hidden: Vec<usize>,
    /// Atoms of the C51 value distribution.
    pub num_atoms: usize,
    /// Lowest return on the C51 support.
    pub v_min: f64,
    /// Highest return on the C51 support.
    pub v_max: f64,
    /// Learn calls between hard target copies.
    pub target_update_freq: u64,
    /// NoisyLinear initial σ0.
    pub noisy_sigma0: f64,
    /// ε-greedy during collection. The reference configures an ε but never applies it (§2.4
    /// quirk), so by default exploration comes from NoisyNets alone.
    pub epsilon: f64,
    /// C51 bootstrap: `reference` (tianshou's, at s_{t+1}) or `textbook` (at s_{t+n}).
    pub c51_target: C51Target,
    /// Reward for reaching the target graph (graph_reward_scale).
    pub graph_reward_scale: f64,
    /// λ of the DIAYN term.
    pub diayn_scale: f64,
    /// Reward added while the target graph has not been reached in this skill.
    pub reached_graph_negative_constant: f64,
    /// κ of the adaptive DIAYN gate a_g.
    pub adaptive_diayn_coef: f64,
    /// Skill executions per sub-graph kept for a_g.
    pub adaptive_history_size: usize,
    /// Task phase: the frozen skills act with NoisyNet noise (and ε) in training rollouts, as
    /// every collection does (spec §2.4: noisy weights when collecting, mean weights at eval; the
    /// spec does not single out the task phase). `false`: with the mean weights, as at test, so
    /// π_task learns on the skills it is tested with (our addition).
    pub explore_in_task_phase: bool,
}

impl Default for LowerConfig {
    fn default() -> Self {
        LowerConfig {
            gamma: 0.9,
            n_step: 3,
            lr: 3e-4,
            batch_size: 64,
            hidden: vec![512, 512],
            num_atoms: 51,
            v_min: -10.0,
            v_max: 10.0,
            target_update_freq: 500,
            noisy_sigma0: 0.5,
            epsilon: 0.0,
            c51_target: C51Target::Reference,
            graph_reward_scale: 1.0,
            diayn_scale: 0.5,
            reached_graph_negative_constant: -1.0,
            adaptive_diayn_coef: 0.75,
            adaptive_history_size: 200,
            explore_in_task_phase: true,
        }
    }
}

/// Graph-selection PPO (§2.5) and the task PPO of the downstream phase (§1.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct UpperConfig {
    /// Discount γ per skill decision (no γ^T).
    pub gamma: f64,
    /// λ of generalised advantage estimation.
    pub gae_lambda: f64,
    /// Adam learning rate of the actor and critic together.
    pub lr: f64,
    /// Hidden widths of the actor's and of the critic's MLP.
    pub hidden: Vec<usize>,
    /// PPO ratio clip, also the value clip.
    pub eps_clip: f64,
    /// Weight of the value loss.
    pub vf_coef: f64,
    /// Entropy coefficient of π_G.
    pub ent_coef: f64,
    /// Entropy coefficient of the task policy (the paper's; the reference code reuses
    /// `ent_coef`).
    pub task_ent_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Upper records per PPO minibatch.
    pub minibatch_size: usize,
    /// Passes (epochs) over the new upper records per PPO update.
    pub repeat_per_collect: usize,
    /// Normalise returns by their running standard deviation.
    pub reward_normalization: bool,
    /// History capacity = PPO action count.
    pub action_space_n: usize,
    /// Exponent of the novelty reward max(1, C_valid)^p.
    pub graph_count_power: f64,
    /// Paper behaviour: the task policy also picks z (action space K·capacity). `false`: z is
    /// drawn at random, as in the reference code.
    pub task_policy_selects_z: bool,
    /// A row enters the history once its count reaches this (0 = the spec: once seen, §2.2).
    /// Our addition: with learned graphs, inference errors are rare rows that no skill can
    /// reach as written; a minimum count keeps them out of π_G's choices.
    pub history_min_count: u64,
}

impl Default for UpperConfig {
    fn default() -> Self {
        UpperConfig {
            gamma: 0.99,
            gae_lambda: 0.95,
            lr: 1e-4,
            hidden: vec![512, 512],
            eps_clip: 0.1,
            vf_coef: 1.0,
            ent_coef: 0.1,
            task_ent_coef: 0.02,
            max_grad_norm: 0.5,
            minibatch_size: 1024,
            repeat_per_collect: 1,
            reward_normalization: true,
            action_space_n: 256,
            graph_count_power: -0.5,
            task_policy_selects_z: false,
            history_min_count: 0,
        }
    }
}

/// DIAYN discriminator q(z | g, s'^i) (§2.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct DiaynConfig {
    /// Hidden width of the discriminator MLP.
    pub hidden: usize,
    /// Adam learning rate of the discriminator.
    pub lr: f64,
    /// Transitions per discriminator gradient step.
    pub batch_size: usize,
    /// Spectral normalisation of the discriminator's layers.
    pub spectral_norm: bool,
}

impl Default for DiaynConfig {
    fn default() -> Self {
        DiaynConfig {
            hidden: 512,
            lr: 1e-4,
            batch_size: 128,
            spectral_norm: true,
        }
    }
}

/// Replay, prioritisation and hindsight relabelling (§2.6, §3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Lower-buffer capacity in transitions (split over the env streams).
    pub capacity: usize,
    /// C_valid = max(C − threshold, 0).
    pub count_threshold_for_valid_graph: u64,
    /// PER β (fixed).
    pub beta: f64,
    /// PER α of the dynamics tree.
    pub dynamics_alpha: f64,
    /// Dynamics-tree priority: `surprise` (the reference's) or `nll` (loss-proportional).
    pub dynamics_priority: DynamicsPriority,
    /// PER α of each skill network's tree.
    pub lower_alpha: f64,
    /// Weight of the PSER-decayed TD error in a skill transition's priority.
    pub lower_td_error_scale: f64,
    /// Exponent of the graph-count weight C_valid^p in a skill transition's priority.
    pub lower_graph_count_power: f64,
    /// Weight of the graph-count term in a skill transition's priority.
    pub lower_graph_count_scale: f64,
    /// PSER: earlier steps of the segment that a TD error is spread back to.
    pub pser_decay_window: usize,
    /// PSER: factor per step back applied to the spread TD error.
    pub pser_decay_rate: f64,
    /// PSER: share of a transition's previous priority it keeps at least.
    pub pser_max_prev_decay: f64,
    /// HER future_k: relabel probability 1 − 1/future_k.
    pub her_future_k: f64,
    /// Recompute both reached counters of every step of the relabelled window (the spec's
    /// recommended clean form); false = the reference quirk (only the steps before the goal
    /// step, so a relabelled goal step keeps reward −1).
    pub her_recompute_all_counters: bool,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity: 3_000_000,
            count_threshold_for_valid_graph: 20,
            beta: 0.4,
            dynamics_alpha: 0.6,
            dynamics_priority: DynamicsPriority::Surprise,
            lower_alpha: 0.4,
            lower_td_error_scale: 2.0,
            lower_graph_count_power: -1.0,
            lower_graph_count_scale: 1.0,
            pser_decay_window: 5,
            pser_decay_rate: 0.4,
            pser_max_prev_decay: 0.7,
            her_future_k: 8.0,
            her_recompute_all_counters: true,
        }
    }
}

/// The whole run configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct SkildConfig {
    /// Environment selection.
    #[config_docs(table)]
    pub env: EnvConfig,
    /// The training schedule: phases and update ratios per env step (§1.1, §1.2).
    #[config_docs(table)]
    pub train: TrainConfig,
    /// Skill execution (§3.3).
    #[config_docs(table)]
    pub option: OptionConfig,
    /// The factored skill policy: one Rainbow network per factor (§2.4) and its reward (§3.2).
    #[config_docs(table)]
    pub lower: LowerConfig,
    /// Graph-selection PPO (§2.5) and the task PPO of the downstream phase (§1.2).
    #[config_docs(table)]
    pub upper: UpperConfig,
    /// DIAYN discriminator q(z | g, s'^i) (§2.3).
    #[config_docs(table)]
    pub diayn: DiaynConfig,
    /// CSD's φ, density model and λ (`train.method = csd`).
    #[config_docs(table)]
    pub csd: CsdConfig,
    /// When a factor joins COInS's chain (`train.method = coins`).
    #[config_docs(table)]
    pub coins: CoinsConfig,
    /// Replay, prioritisation and hindsight relabelling (§2.6, §3.4).
    #[config_docs(table)]
    pub replay: ReplayConfig,
    /// The learned dynamics model, its training and pCMI graph inference (§2.1).
    #[config_docs(table)]
    pub dynamics: crate::dynamics::DynamicsConfig,
    /// ELDEN's dependency ensemble and bonus (`train.method = "elden"`).
    #[config_docs(table)]
    pub elden: crate::elden::EldenConfig,
    /// DUSDi's penalty (`train.method = dusdi`).
    #[config_docs(table)]
    pub dusdi: DusdiConfig,
}

impl SkildConfig {
    /// Parse TOML text over the defaults (`label` names the source in errors) and validate.
    pub fn from_toml_str(text: &str, label: &str) -> Result<Self, ConfigError> {
        LayeredConfig::over(&SkildConfig::default())
            .text(text, label)?
            .build()
    }

    /// Load a TOML file over the defaults and validate.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        LayeredConfig::over(&SkildConfig::default())
            .file(path)?
            .build()
    }

    /// `files` merged over `base` in order, then `sets` in order, validated.
    pub fn layered(
        base: &SkildConfig,
        files: &[PathBuf],
        sets: &[KeyOverride],
    ) -> Result<Self, ConfigError> {
        Self::layered_for(base, files, sets, None)
    }

    /// As [`SkildConfig::layered`] for a run of `method` (a `--method` flag applied after the
    /// layers): a layer's key of another method's own section is an error.
    pub fn layered_for(
        base: &SkildConfig,
        files: &[PathBuf],
        sets: &[KeyOverride],
        method: Option<Method>,
    ) -> Result<Self, ConfigError> {
        let mut layers = LayeredConfig::over(base);
        for path in files {
            layers.file(path)?;
        }
        for set in sets {
            layers.set(set)?;
        }
        layers.build_for(method)
    }

    /// The resolved config as TOML (what runs store as `config.toml`).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises to TOML")
    }

    /// The config as a TOML table, every key present.
    pub(crate) fn to_value(&self) -> toml::Table {
        toml::Table::try_from(self).expect("config serialises to a TOML table")
    }

    /// Does π_task also pick z (ids z·capacity + history id)? Only in the task phase (§1.2).
    pub fn upper_selects_z(&self) -> bool {
        self.train.mode == Mode::TaskLearning && self.upper.task_policy_selects_z
    }

    /// Size of π's action head: the history capacity, times K when π also picks z; for a flat
    /// method the env's primitive actions. Actor nets, learner nets and the mask all derive
    /// from it.
    pub fn upper_action_count(&self) -> usize {
        if self.train.method.is_flat() {
            return skild_envs::spec_of(&self.env.id).map_or(1, |s| s.num_actions());
        }
        if self.graph_free_task_phase() {
            let factors = skild_envs::spec_of(&self.env.id).map_or(1, |s| s.num_factors());
            return self.graph_free_skill_count(factors);
        }
        let tiles = if self.upper_selects_z() {
            self.skill_classes()
        } else {
            1
        };
        self.upper.action_space_n * tiles
    }

    /// π's action mask for a history of `entries` rows: the ids of the entries (in every z tile
    /// when π also picks z). Actors and the learner must agree on it.
    pub fn upper_action_mask(&self, entries: usize) -> Vec<bool> {
        if self.train.method.is_flat() || self.graph_free_task_phase() {
            // Every primitive action, or every skill of a method without graphs, whatever the
            // (unused) history holds.
            return vec![true; self.upper_action_count()];
        }
        let cap = self.upper.action_space_n;
        (0..self.upper_action_count())
            .map(|id| id % cap < entries)
            .collect()
    }

    /// The task phase of a skill method without graphs (`skild-no-graph`, `diayn`, `csd`,
    /// `coins`): π_task picks a (factor, z) skill ([`Self::graph_free_skill_id`]), not a
    /// history row.
    pub fn graph_free_task_phase(&self) -> bool {
        let m = self.train.method;
        self.train.mode == Mode::TaskLearning && !m.graph_goals() && !m.is_flat()
    }

    /// K, the values z takes under `train.method` ([`crate::methods::MethodSpec::skill_classes`]).
    /// Goal layout, discriminator, replay checks and actors all derive from it.
    pub fn skill_classes(&self) -> usize {
        self.train.method.spec().skill_classes(&SkillSpaceInputs {
            env: skild_envs::spec_of(&self.env.id).ok(),
            num_skills: self.option.num_skills,
            num_diversity_classes: self.option.num_diversity_classes,
        })
    }

    /// The skills π_task chooses from in the task phase of a method without graphs
    /// ([`crate::methods::MethodSpec::task_skill_count`]).
    pub fn graph_free_skill_count(&self, factors: usize) -> usize {
        let m = self.train.method;
        m.spec()
            .task_skill_count(m.skill_nets(factors), self.skill_classes(), factors)
    }

    /// π_task's action id of the recorded graph-free skill (row, z),
    /// [`Self::graph_free_skill_count`] order.
    pub fn graph_free_skill_id(&self, row: skild_envs::GraphRow, z: u8) -> usize {
        self.train
            .method
            .spec()
            .task_skill_id(row, z, self.skill_classes())
    }

    /// The graph-free skill (factor, parents, z) of π_task's action `id` with the published
    /// `history` of an env of `factors` factors.
    pub fn graph_free_skill_of(
        &self,
        id: usize,
        history: &[skild_envs::GraphRow],
        factors: usize,
    ) -> (u8, u32, u8) {
        self.train
            .method
            .spec()
            .task_skill(id, self.skill_classes(), history, factors)
    }

    /// Combinations of `train.method` with other keys that have no meaning; the error names
    /// the key that conflicts.
    fn validate_method(&self) -> Result<(), ConfigError> {
        let method = self.train.method;
        let spec = method.spec();
        let invalid = |key, why| {
            Err(ConfigError::Invalid {
                key,
                value: format!("{} (with train.method = {method})", self.key_value(key)),
                why,
            })
        };
        if self.upper.task_policy_selects_z && !spec.task_policy_may_select_z() {
            return invalid(
                "upper.task_policy_selects_z",
                "only SkiLD's task policy picks z among history rows: skild-no-diversity has \
                 K = 1, and the task policy of a method without graphs always picks (factor, z)",
            );
        }
        if !(1..=256).contains(&self.skill_classes()) {
            return invalid(
                spec.skill_classes_key(),
                "K must be in 1..=256 (z is one byte)",
            );
        }
        let sections = MethodSections {
            coins: &self.coins,
            dusdi: &self.dusdi,
            classes: self.skill_classes(),
            factors: skild_envs::spec_of(&self.env.id).map_or(0, |s| s.num_factors()),
        };
        if let Err(c) = spec.check(&sections) {
            return invalid(c.key, c.why);
        }
        Ok(())
    }

    /// `key`'s value as TOML text, for error messages.
    fn key_value(&self, key: &str) -> String {
        let mut v = toml::Value::Table(self.to_value());
        for part in key.split('.') {
            v = v
                .get(part)
                .cloned()
                .unwrap_or(toml::Value::String("?".into()));
        }
        v.to_string()
    }

    /// Check value ranges; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_method()?;
        let invalid = |key, value: String, why| Err(ConfigError::Invalid { key, value, why });
        if skild_envs::spec_of(&self.env.id).is_err() {
            return invalid(
                "env.id",
                format!("{:?}", self.env.id),
                "unknown env (see `skild env list`)",
            );
        }
        if !self.env.task.is_empty() {
            let spec = skild_envs::spec_of(&self.env.id).expect("checked above");
            if spec.task_index(&self.env.task).is_none() {
                return invalid(
                    "env.task",
                    format!("{:?}", self.env.task),
                    "not a task of this env",
                );
            }
        }
        if self.env.num_envs == 0 {
            return invalid("env.num_envs", "0".into(), "must be at least 1");
        }
        for (key, v) in [
            (
                "train.policy_updates_per_env_step",
                self.train.policy_updates_per_env_step,
            ),
            (
                "train.diayn_updates_per_env_step",
                self.train.diayn_updates_per_env_step,
            ),
            (
                "train.dynamics_updates_per_env_step",
                self.train.dynamics_updates_per_env_step,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return invalid(key, v.to_string(), "must be a finite number ≥ 0");
            }
        }
        for (key, v) in [
            (
                "train.publish_weights_every_env_steps",
                self.train.publish_weights_every_env_steps,
            ),
            (
                "train.upper_update_every_env_steps",
                self.train.upper_update_every_env_steps,
            ),
            (
                "train.schedule_every_env_steps",
                self.train.schedule_every_env_steps,
            ),
        ] {
            if v == 0 {
                return invalid(key, "0".into(), "must be at least 1");
            }
        }
        if self.train.method.is_flat() {
            let method = format!("{:?}", self.train.method.name());
            if self.env.task.is_empty() {
                return invalid(
                    "train.method",
                    method,
                    "a flat method learns a task reward: pass --task <task> (env.task)",
                );
            }
            if self.train.mode != Mode::TaskLearning {
                return invalid(
                    "train.method",
                    method,
                    "a flat method trains a task policy: needs train.mode = task-learning (--task sets it)",
                );
            }
            if self.train.flat_update_every_env_steps == 0 {
                return invalid(
                    "train.flat_update_every_env_steps",
                    "0".into(),
                    "must be at least 1",
                );
            }
        }
        if let Err(why) = self.elden.validate() {
            return invalid("elden", format!("{:?}", self.elden), why);
        }
        if self.option.timeout == 0 {
            return invalid(
                "option.timeout",
                "0".into(),
                "a skill lasts at least 1 step",
            );
        }
        if self.option.num_diversity_classes == 0 {
            return invalid(
                "option.num_diversity_classes",
                "0".into(),
                "K must be at least 1",
            );
        }
        if !(0.0..1.0).contains(&self.lower.gamma) {
            return invalid(
                "lower.gamma",
                self.lower.gamma.to_string(),
                "must be in [0, 1)",
            );
        }
        if self.lower.n_step == 0 {
            return invalid("lower.n_step", "0".into(), "must be at least 1");
        }
        if self.lower.num_atoms < 2 || self.lower.v_min >= self.lower.v_max {
            return invalid(
                "lower.num_atoms",
                format!(
                    "{} on [{}, {}]",
                    self.lower.num_atoms, self.lower.v_min, self.lower.v_max
                ),
                "need ≥ 2 atoms on a non-empty interval",
            );
        }
        if !(0.0..=1.0).contains(&self.lower.epsilon) {
            return invalid(
                "lower.epsilon",
                self.lower.epsilon.to_string(),
                "must be in [0, 1]",
            );
        }
        if self.upper.action_space_n == 0 {
            return invalid(
                "upper.action_space_n",
                "0".into(),
                "history capacity must be at least 1",
            );
        }
        if self.replay.capacity < self.lower.batch_size.max(self.diayn.batch_size) {
            return invalid(
                "replay.capacity",
                self.replay.capacity.to_string(),
                "smaller than a batch",
            );
        }
        if let Err(e) = self.dynamics.validate() {
            return invalid("dynamics", e.to_string(), "invalid dynamics config");
        }
        if self.replay.her_future_k < 1.0 {
            return invalid(
                "replay.her_future_k",
                self.replay.her_future_k.to_string(),
                "must be ≥ 1",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let cfg = SkildConfig::default();
        let back = SkildConfig::from_toml_str(&cfg.to_toml(), "defaults").unwrap();
        assert_eq!(back, cfg);
        assert_eq!(cfg.lower.gamma, 0.9);
        assert_eq!(cfg.upper.action_space_n, 256);
    }

    #[test]
    fn upper_action_head_tiles_z_only_when_the_task_policy_picks_it() {
        let mut cfg = SkildConfig::default();
        cfg.upper.action_space_n = 8;
        cfg.option.num_diversity_classes = 4;
        cfg.upper.task_policy_selects_z = true;
        // The skill phase's π_G never picks z, whatever the task-phase option says.
        assert_eq!(cfg.upper_action_count(), 8);
        assert_eq!(cfg.upper_action_mask(3).iter().filter(|m| **m).count(), 3);
        cfg.train.mode = Mode::TaskLearning;
        assert_eq!(cfg.upper_action_count(), 32);
        let mask = cfg.upper_action_mask(3);
        assert_eq!(mask.len(), 32);
        // Ids z·8 + h are valid for the 3 seen rows h in each of the 4 z tiles.
        assert_eq!(mask.iter().filter(|m| **m).count(), 12);
        assert!(mask[8 + 2] && !mask[8 + 3]);
    }

    #[test]
    fn graph_free_task_actions_number_every_factor_and_z_once() {
        let mut cfg = SkildConfig::default();
        cfg.train.method = Method::SkildNoGraph;
        assert_eq!(cfg.graph_free_skill_count(3), 3 * 4);
        let ids: Vec<usize> = (0..3u8)
            .flat_map(|f| (0..4u8).map(move |z| (f, z)))
            .map(|(f, z)| {
                cfg.graph_free_skill_id(
                    skild_envs::GraphRow {
                        factor: f,
                        parents: 0,
                    },
                    z,
                )
            })
            .collect();
        assert_eq!(ids, (0..12).collect::<Vec<_>>());
        assert_eq!(cfg.graph_free_skill_of(7, &[], 3), (1, 0, 3));
        cfg.train.method = Method::Diayn;
        assert_eq!(cfg.graph_free_skill_count(3), 16);
        assert_eq!(cfg.graph_free_skill_of(11, &[], 3), (0, 0, 11));
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let err = SkildConfig::from_toml_str("[lower]\ngama = 0.9\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("gama"), "{err}");
        let err = SkildConfig::from_toml_str("[lower]\ngamma = 1.5\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("lower.gamma"), "{err}");
        let err = SkildConfig::from_toml_str("[env]\nid = \"pong\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("env.id"), "{err}");
        let err = SkildConfig::from_toml_str("[replay]\ndynamics_priority = \"loss\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("dynamics_priority") && err.contains("nll"),
            "{err}"
        );
    }

    #[test]
    fn methods_round_trip_and_bad_combinations_name_the_key() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
            // A flat method needs a task.
            let text = match m.is_flat() {
                true => format!(
                    "[env]\ntask = \"install_printer\"\n[train]\nmethod = \"{m}\"\nmode = \"task-learning\"\n"
                ),
                false => format!("[train]\nmethod = \"{m}\"\n"),
            };
            let cfg = SkildConfig::from_toml_str(&text, "x.toml").unwrap();
            assert_eq!(cfg.train.method, m);
            assert!(cfg.to_toml().contains(&format!("method = \"{m}\"")));
        }
        assert_eq!(SkildConfig::default().train.method, Method::Skild);
        let k = |m: Method| {
            let mut c = SkildConfig::default();
            c.train.method = m;
            c.skill_classes()
        };
        assert_eq!(
            [Method::Skild, Method::SkildNoDiversity, Method::Diayn].map(k),
            [4, 1, 16]
        );
        let err = |text: &str| {
            SkildConfig::from_toml_str(text, "x.toml")
                .unwrap_err()
                .to_string()
        };
        let e = err("[train]\nmethod = \"diayn\"\n[upper]\ntask_policy_selects_z = true\n");
        assert!(
            e.contains("upper.task_policy_selects_z") && e.contains("diayn"),
            "{e}"
        );
        // A method without graphs has a task phase over its (factor, z) skills.
        let mut task = SkildConfig::from_toml_str(
            "[env]\nid = \"thawing\"\n[train]\nmethod = \"skild-no-graph\"\nmode = \"task-learning\"\n",
            "x.toml",
        )
        .unwrap();
        assert!(task.graph_free_task_phase());
        assert_eq!(task.upper_action_count(), 6 * 4, "6 factors × K = 4");
        assert!(task.upper_action_mask(0).iter().all(|m| *m));
        task.train.method = Method::Csd;
        assert_eq!(task.upper_action_count(), 16);
        let e = err("[train]\nmethod = \"diayn\"\n[option]\nnum_skills = 0\n");
        assert!(e.contains("option.num_skills"), "{e}");
        let e = err("[train]\nmethod = \"dyan\"\n");
        assert!(e.contains("dyan"), "{e}");
    }

    /// Every config the repo ships (README and docs/ commands, tests) loads and validates,
    /// so a renamed key cannot leave a documented command broken.
    #[test]
    fn every_shipped_config_loads() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut loaded = 0;
        for dir in ["configs", "configs/overlays", "tests/configs"] {
            for entry in std::fs::read_dir(root.join(dir)).unwrap() {
                let path = entry.unwrap().path();
                if path.extension().is_some_and(|e| e == "toml") {
                    SkildConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                    loaded += 1;
                }
            }
        }
        assert!(loaded >= 14, "only {loaded} configs found");
    }
}
