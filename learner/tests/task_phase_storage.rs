//! The task phase checks its transitions but does not store them: the frozen skills and the
//! dynamics model learn nothing from them, and π_task's records sum their task reward
//! themselves. So the replay (and every checkpoint of a long task phase) stays at its
//! pre-fill size.

mod support;

use skild_actor::{ActorSettings, SkillActor};
use skild_core::config::Mode;
use skild_core::transition::{BatchDims, TransitionBatch, TransitionRecord};
use skild_learner::schedule::Phase;
use skild_learner::skill_learner::SkillLearner;
use support::tiny_config;

#[test]
fn task_phase_transitions_are_checked_not_stored() {
    let mut cfg = tiny_config();
    cfg.train.mode = Mode::TaskLearning;
    cfg.env.task = "soak_rag".into();
    cfg.train.init_random_steps = 40;
    let mut learner = SkillLearner::new(&cfg, 4).unwrap();
    let bundle = learner.publish().unwrap();
    let settings = ActorSettings {
        actor_id: 0,
        num_envs: 4,
        seed: 3,
    };
    let mut actor = SkillActor::new(&cfg, settings).unwrap();
    actor.load_weights(&bundle).unwrap();
    let mut stored_at_task_start = None;
    let mut last = None;
    for _ in 0..60 {
        let phase = learner.phase();
        if phase == Phase::Task && stored_at_task_start.is_none() {
            stored_at_task_start = Some(learner.replay().len());
        }
        let mut batch = actor.new_batch();
        actor.step(phase.collect_mode(), false, &mut batch).unwrap();
        learner.ingest(&batch).unwrap();
        last = Some(batch);
    }
    assert_eq!(stored_at_task_start, Some(40), "the pre-fill is stored");
    assert_eq!(
        learner.replay().len(),
        40,
        "task-phase transitions were stored"
    );
    assert_eq!(learner.counters().env_steps, 60 * 4 - 40);

    // Not stored, but still checked: a counter out of range is refused by name.
    let last = last.unwrap();
    let good = last.iter().next().unwrap().record();
    let mut bad = TransitionBatch::new(0, BatchDims::of(learner.spec()));
    bad.push(&TransitionRecord {
        counter_before: 2,
        ..good
    })
    .unwrap();
    let err = learner.ingest(&bad).unwrap_err().to_string();
    assert!(err.contains("counter_before"), "{err}");
}
