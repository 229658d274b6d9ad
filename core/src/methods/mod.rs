//! The methods of the comparison (`train.method`, `shared/spec/baselines.md`, docs/methods.md)
//! and their registry. A method is one file here: a type implementing [`MethodSpec`], which
//! says what the method changes in the one SkiLD machinery — which skills actors draw, which
//! nets act, how HER relabels, which reward the skill nets learn, which models train beside
//! them. Everything else (envs, actor, transports, replay, Rainbow update, schedule,
//! checkpoints) is shared. [`Method`] names a method in configs and on the command line;
//! [`Method::spec`] is the registry, the one place that maps a name to its method.
//!
//! | method | skill | acting nets | reward | HER | PER | beside |
//! |---|---|---|---|---|---|---|
//! | `skild` | (i, g, z), π_G picks g | N factor nets | §3.2 | graph | yes | discriminator |
//! | `skild-no-diversity` | (i, g), K = 1 | N | §3.2 with λ = 0 | graph | yes | — |
//! | `skild-no-graph` | (i, z), i uniform | N | λ_d·(log q(z∣i, s'^i) + log K) | factor only | no | discriminator |
//! | `diayn` | z uniform | 1 | log q(z∣s') − log p(z) | off | no | flat discriminator |
//! | `csd` | z uniform | 1 | (φ(s') − φ(s))ᵀ(z − 1/K) | off | no | φ, λ, q(s'∣s) |
//! | `coins` | (B, z) of an unlocked chain level, z a value of a variable of B | N (chained factors train) | 1[goal reached ∧ edge prev-level → B] | goal (future value) | no | chain (interaction counts, success) |
//! | `dusdi` | (z_1..z_N), z_i ∈ 0..K, one per factor | 1 (input: N one-hots) | Σ_i log q_i(z_i∣s'^i) − λ log q̃_i(z_i∣s'^¬i) | off | no | 2N discriminators |
//! | `ppo`, `elden` | none: primitive actions (docs/methods-flat.md) | — | task (+ ELDEN's bonus) | — | — | ELDEN's ensemble |

mod coins;
mod csd;
mod diayn;
pub mod dusdi;
mod elden;
mod ppo;
mod skild;

pub use coins::CoinsConfig;
pub use csd::CsdConfig;
pub use dusdi::DusdiConfig;

use crate::algo::goal::{GoalLayout, SkillGoal};
use crate::algo::rewards::reached_graph;
use rand::{Rng, RngCore};
use serde::{Deserialize, Serialize};
use skild_envs::{EnvSpec, GraphRow};

/// A method's name in configs and on the command line (`train.method`, `--method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// SkiLD: skills (i, g, z) with the graph-reaching and gated diversity rewards (spec §3).
    #[default]
    Skild,
    /// SkiLD without diversity (paper §4.5).
    SkildNoDiversity,
    /// SkiLD without graphs (paper §4.5).
    SkildNoGraph,
    /// DIAYN (Eysenbach et al. 2019).
    Diayn,
    /// CSD (Park et al. 2023).
    Csd,
    /// COInS (Chuck et al. 2024).
    Coins,
    /// Flat: vanilla PPO over primitive actions on the task reward.
    Ppo,
    /// Flat: PPO on the task reward plus ELDEN's dependency-uncertainty bonus.
    Elden,
    /// DUSDi (Hu et al. 2024).
    Dusdi,
}

impl Method {
    /// Every method, in the order the docs list them.
    pub const ALL: [Method; 9] = [
        Method::Skild,
        Method::SkildNoDiversity,
        Method::SkildNoGraph,
        Method::Diayn,
        Method::Csd,
        Method::Coins,
        Method::Ppo,
        Method::Elden,
        Method::Dusdi,
    ];

    /// The registry: the method a name stands for.
    pub fn spec(self) -> &'static dyn MethodSpec {
        match self {
            Method::Skild => &skild::SKILD,
            Method::SkildNoDiversity => &skild::NO_DIVERSITY,
            Method::SkildNoGraph => &skild::NO_GRAPH,
            Method::Diayn => &diayn::Diayn,
            Method::Csd => &csd::Csd,
            Method::Coins => &coins::Coins,
            Method::Ppo => &ppo::Ppo,
            Method::Elden => &elden::Elden,
            Method::Dusdi => &dusdi::Dusdi,
        }
    }

    /// The config and CLI name (`skild-no-diversity`, ...).
    pub fn name(self) -> &'static str {
        self.spec().name()
    }

    /// Does the method learn the task over primitive actions, one decision per env step, with
    /// no skills?
    pub fn is_flat(self) -> bool {
        self.spec().is_flat()
    }

    /// Do skills name a desired sub-graph (and does π_G pick it)?
    pub fn graph_goals(self) -> bool {
        self.spec().graph_goals()
    }

    /// Skill nets stacked in the skill network for an env of `factors` factors.
    pub fn skill_nets(self, factors: usize) -> usize {
        self.spec().skill_nets(factors)
    }

    /// How HER relabels.
    pub fn relabel(self) -> Relabel {
        self.spec().relabel()
    }

    /// The lower reward.
    pub fn skill_reward(self) -> SkillReward {
        self.spec().skill_reward()
    }

    /// Are the skill nets' replay trees prioritised (PSER + graph counts, spec §2.6)?
    pub fn prioritised(self) -> bool {
        self.spec().prioritised()
    }

    /// Does the discriminator train (and give rewards)?
    pub fn trains_discriminator(self) -> bool {
        self.spec().trains_discriminator()
    }

    /// Does a reward model train beside the skill nets (the discriminator, or CSD's φ)?
    pub fn trains_reward_model(self) -> bool {
        self.spec().trains_reward_model()
    }

    /// The discriminator's input.
    pub fn discriminator_input(self) -> DiscriminatorInput {
        self.spec().discriminator_input()
    }

    /// Does π_G pick the skills of the skill phase (otherwise they are drawn at random)?
    pub fn upper_picks_skills(self) -> bool {
        self.spec().upper_picks_skills()
    }
}

impl std::str::FromStr for Method {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
                format!("unknown method `{s}` (methods: {})", names.join(", "))
            })
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How HER relabels a factor policy's batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Relabel {
    /// SkiLD's graph relabelling (spec §3.4).
    Graph,
    /// Only a transition of another factor's skill is relabelled, to (i, no parents, its z).
    FactorOnly,
    /// COInS's goal hindsight: the goal becomes a value the factor reaches later in the
    /// execution ([`crate::coins::hindsight_z`]).
    Goal,
    /// No relabelling.
    Off,
}

/// The lower reward of a method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkillReward {
    /// Graph reaching plus the gated diversity term (spec §3.2).
    Skild,
    /// The discriminator term alone, log q(z | ·) + log K at every step.
    Diversity,
    /// The reward model the method trains beside the skill nets
    /// ([`crate::updates::StepRewardModel`]: CSD's (φ(s') − φ(s))ᵀ(z − 1/K), DUSDi's).
    Model,
    /// COInS's sparse goal reward gated by the interaction from the level below.
    Coins,
}

/// What the discriminator sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiscriminatorInput {
    /// SkiLD's: the desired row's one-hot and factor i's next value (spec §2.3).
    FactorSlice,
    /// DIAYN's: the whole flat next observation.
    FlatObservation,
}

/// The config values a method's skill space is sized from.
#[derive(Debug, Clone, Copy)]
pub struct SkillSpaceInputs {
    /// The run's env (`None` for an unknown `env.id`, which the config check names).
    pub env: Option<&'static EnvSpec>,
    /// `option.num_skills`.
    pub num_skills: usize,
    /// `option.num_diversity_classes`.
    pub num_diversity_classes: usize,
}

/// The config sections a method may check, and the skill space they size.
#[derive(Debug, Clone, Copy)]
pub struct MethodSections<'a> {
    /// `[coins]`.
    pub coins: &'a CoinsConfig,
    /// `[dusdi]`.
    pub dusdi: &'a DusdiConfig,
    /// K and the env's factors N (0 for an unknown env).
    pub classes: usize,
    pub factors: usize,
}

/// A key whose value has no meaning under the method, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Conflict {
    pub key: &'static str,
    pub why: &'static str,
}

/// One step of a skill execution, for judging whether it reached its skill.
#[derive(Debug, Clone, Copy)]
pub struct SkillStep<'a> {
    pub spec: &'a EnvSpec,
    /// The skill: its factor net, z and desired parents (a COInS gate).
    pub factor: usize,
    pub z: usize,
    pub desired_parents: u32,
    /// The step's graph row of the factor and the env's next observation (compact values).
    pub achieved_parents: u32,
    pub next_obs: &'a [u8],
}

/// What a random skill of a method without graphs is drawn over.
#[derive(Debug, Clone, Copy)]
pub struct SkillDraw<'a> {
    pub spec: &'a EnvSpec,
    /// Skill nets and K of the run.
    pub nets: usize,
    pub classes: usize,
    /// The published history (COInS: its chain's levels).
    pub history: &'a [GraphRow],
}

/// What a method changes in the shared machinery. The defaults are those of a skill method
/// without graphs whose N factor nets see (i, z) and are rewarded by their discriminator
/// (SkiLD without graphs); each method overrides what it does differently.
pub trait MethodSpec: Sync {
    /// The config and CLI name.
    fn name(&self) -> &'static str;

    /// One line for `skild methods`: the method's paper and what its skills are.
    fn summary(&self) -> &'static str;

    /// Does the method learn the task over primitive actions with no skills?
    fn is_flat(&self) -> bool {
        false
    }

    /// Do skills name a desired sub-graph that π_G picks from the history?
    fn graph_goals(&self) -> bool {
        false
    }

    /// Skill nets stacked in the skill network for an env of `factors` factors.
    fn skill_nets(&self, factors: usize) -> usize {
        factors
    }

    /// How HER relabels the skill nets' batches.
    fn relabel(&self) -> Relabel {
        Relabel::Off
    }

    /// The reward the skill nets learn.
    fn skill_reward(&self) -> SkillReward;

    /// Are the skill nets' replay trees prioritised (PSER + graph counts, spec §2.6)?
    fn prioritised(&self) -> bool {
        self.graph_goals()
    }

    /// Does the discriminator train (and give rewards)?
    fn trains_discriminator(&self) -> bool {
        false
    }

    /// Does a reward model train beside the skill nets (the discriminator, or CSD's φ)?
    fn trains_reward_model(&self) -> bool {
        self.trains_discriminator()
    }

    /// The discriminator's input.
    fn discriminator_input(&self) -> DiscriminatorInput {
        DiscriminatorInput::FactorSlice
    }

    /// Does π_G pick the skills of the skill phase (otherwise they are drawn at random)?
    fn upper_picks_skills(&self) -> bool {
        self.graph_goals()
    }

    /// K, the values z takes.
    fn skill_classes(&self, inputs: &SkillSpaceInputs) -> usize;

    /// The config key K comes from (named when K is out of range).
    fn skill_classes_key(&self) -> &'static str {
        "option.num_diversity_classes"
    }

    /// May π_task also pick z among history rows (`upper.task_policy_selects_z`)?
    fn task_policy_may_select_z(&self) -> bool {
        false
    }

    /// The config section only this method reads (`csd` for `[csd]`), if it has one. A config
    /// file that names another method, or a `--set` under another method, may not change it.
    fn config_section(&self) -> Option<&'static str> {
        None
    }

    /// Keys of the method's own config section whose values are invalid.
    fn check(&self, _sections: &MethodSections<'_>) -> Result<(), Conflict> {
        Ok(())
    }

    /// Do the skill nets see the execution's reached counter?
    fn counter_in_goal(&self) -> bool {
        true
    }

    /// Did this step reach the skill? (The desired row with no parents always counts.)
    fn skill_reached(&self, step: &SkillStep<'_>) -> bool {
        reached_graph(step.desired_parents, step.achieved_parents)
    }

    /// A random skill (factor, parents, z) of a method without graphs; `None` for the graph
    /// methods, whose random graph rule (`skild_actor::skill_choice`) draws from the history.
    /// The default: a uniform factor net, no parents, a uniform z.
    fn random_skill(&self, draw: &SkillDraw<'_>, rng: &mut dyn RngCore) -> Option<(u8, u32, u8)> {
        Some(uniform_skill(draw, rng))
    }

    /// Width of the skill nets' goal input: one-hot z (the graph methods: the whole goal).
    fn goal_width(&self, layout: GoalLayout) -> usize {
        layout.k
    }

    /// Encode a skill's goal into `out` (length [`Self::goal_width`]).
    fn encode_goal(&self, _layout: GoalLayout, goal: SkillGoal, out: &mut [f32]) {
        one_hot_z(goal, out);
    }

    /// π_task's actions in the task phase of a method without graphs: every (factor net, z)
    /// pair, numbered factor · K + z (`diayn`, `csd`: one net, so the id is z).
    /// choice: π_task picks the whole skill, as SkiLD's π_task picks a graph row, since these
    /// methods have no graph history to pick from.
    fn task_skill_count(&self, nets: usize, classes: usize, _factors: usize) -> usize {
        nets * classes
    }

    /// The skill (factor, parents, z) of π_task's action `id` ([`Self::task_skill_count`]
    /// order) with the published `history`.
    fn task_skill(
        &self,
        id: usize,
        classes: usize,
        _history: &[GraphRow],
        _factors: usize,
    ) -> (u8, u32, u8) {
        ((id / classes) as u8, 0, (id % classes) as u8)
    }

    /// π_task's action id of a recorded skill: its row (factor, parents) and z.
    fn task_skill_id(&self, row: GraphRow, z: u8, classes: usize) -> usize {
        usize::from(row.factor) * classes + usize::from(z)
    }

    /// π_task's valid (factor, z) skills of a method without graphs (`count` of them,
    /// numbered factor · K + z) with the published `history`.
    fn task_skill_mask(
        &self,
        _spec: &EnvSpec,
        _history: &[GraphRow],
        _classes: usize,
        count: usize,
    ) -> Vec<bool> {
        vec![true; count]
    }

    /// Are `parents` valid desired parents of a stored skill (an actor of another method is
    /// refused by the learner, not mixed in)? The error says why.
    fn check_skill_parents(
        &self,
        parents: u32,
        _factors: usize,
        _classes: usize,
    ) -> Result<(), &'static str> {
        if parents == 0 {
            Ok(())
        } else {
            Err(NO_GRAPHS)
        }
    }

    /// Does each factor net train only once its gate is set (COInS's chain)?
    fn gated_nets(&self) -> bool {
        false
    }

    /// What `eval graphs` plays, in words, with the run's K and history of `rows` rows.
    fn random_skills_text(&self, classes: usize, _rows: usize) -> String {
        format!("random {} skills (z uniform over {classes})", self.name())
    }
}

/// Why a stored skill with parents is refused by a method without graphs.
const NO_GRAPHS: &str =
    "this learner's train.method has no graphs in its skills (is the actor's the same?)";

/// The goal input of a method whose skill is z alone: one-hot z.
fn one_hot_z(goal: SkillGoal, out: &mut [f32]) {
    out.fill(0.0);
    out[goal.z] = 1.0;
}

/// A uniform factor net, no parents, a uniform z.
fn uniform_skill(draw: &SkillDraw<'_>, rng: &mut dyn RngCore) -> (u8, u32, u8) {
    let factor = if draw.nets == 1 {
        0
    } else {
        rng.random_range(0..draw.nets)
    };
    (factor as u8, 0, rng.random_range(0..draw.classes) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn draw(method: Method, classes: usize) -> SkillDraw<'static> {
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        SkillDraw {
            spec,
            nets: method.skill_nets(4),
            classes,
            history: &[],
        }
    }

    #[test]
    fn names_round_trip_and_an_unknown_name_lists_the_methods() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>(), Ok(m));
        }
        let err = "dusd".parse::<Method>().unwrap_err();
        assert!(
            err.contains("unknown method `dusd`") && err.contains("coins"),
            "{err}"
        );
    }

    #[test]
    fn graph_free_skills_are_uniform_over_their_space() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        assert!(Method::Skild
            .spec()
            .random_skill(&draw(Method::Skild, 4), &mut rng)
            .is_none());
        let mut zs = [0usize; 16];
        for _ in 0..3200 {
            let (f, parents, z) = Method::Diayn
                .spec()
                .random_skill(&draw(Method::Diayn, 16), &mut rng)
                .unwrap();
            assert_eq!((f, parents), (0, 0), "one skill net, no parents");
            zs[z as usize] += 1;
        }
        assert!(zs.iter().all(|&c| (140..260).contains(&c)), "{zs:?}");
        let mut fs = [0usize; 4];
        for _ in 0..2000 {
            let (f, _, z) = Method::SkildNoGraph
                .spec()
                .random_skill(&draw(Method::SkildNoGraph, 4), &mut rng)
                .unwrap();
            assert!(z < 4);
            fs[f as usize] += 1;
        }
        assert!(fs.iter().all(|&c| (400..600).contains(&c)), "{fs:?}");
    }
}
