//! `lower.explore_in_task_phase`: in the task phase the frozen skills act with NoisyNet noise
//! in training rollouts (the default), or with the mean weights as at test (`false`).

mod support;

use skild_actor::{ActorSettings, CollectMode, SkillActor};
use skild_core::config::{Mode, SkildConfig};
use skild_learner::skill_learner::SkillLearner;
use support::tiny_config;

/// The primitive actions of 40 vector steps of fresh skills, acting as training (`eval` false)
/// or test (`eval` true) rollouts do.
fn actions(cfg: &SkildConfig, eval: bool) -> Vec<u16> {
    let mut learner = SkillLearner::new(cfg, 4).unwrap();
    let bundle = learner.publish().unwrap();
    let settings = ActorSettings {
        actor_id: 0,
        num_envs: 4,
        seed: 5,
    };
    let mut actor = SkillActor::new(cfg, settings).unwrap();
    actor.load_weights(&bundle).unwrap();
    let mut out = Vec::new();
    for _ in 0..40 {
        let mut batch = actor.new_batch();
        actor
            .step(CollectMode::RandomUpper, eval, &mut batch)
            .unwrap();
        out.extend(batch.iter().map(|v| v.record().action));
    }
    out
}

#[test]
fn task_phase_training_rollouts_act_noise_free_only_when_asked() {
    let mut cfg = tiny_config();
    cfg.train.mode = Mode::TaskLearning;
    let test = actions(&cfg, true);
    assert_ne!(
        actions(&cfg, false),
        test,
        "noise (the default) changes nothing"
    );
    cfg.lower.explore_in_task_phase = false;
    assert_eq!(actions(&cfg, false), test);
    // Skill learning always explores.
    cfg.train.mode = Mode::SkillLearning;
    assert_ne!(actions(&cfg, false), actions(&cfg, true));
}
