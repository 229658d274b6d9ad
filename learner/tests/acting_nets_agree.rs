//! The learner publishes π's weights and the actors load them: both must build the same net.

use skild_core::config::{Mode, SkildConfig};
use skild_core::updates::UpperLearner;
use skild_envs::spec_of;

/// Also when the task policy picks z (K·256 ids, a wider critic bottleneck).
#[test]
fn actors_build_the_learners_upper_net_in_every_mode() {
    let spec = spec_of("installing_printer").unwrap();
    for selects_z in [false, true] {
        let mut cfg = SkildConfig::default();
        cfg.train.mode = Mode::TaskLearning;
        cfg.upper.task_policy_selects_z = selects_z;
        cfg.upper.hidden = vec![16, 16];
        let learner =
            UpperLearner::new(spec.flat_dim(), cfg.upper_action_count(), &cfg, true, 0).unwrap();
        assert_eq!(
            learner.net_config(),
            skild_actor::acting::upper_network_config(spec, &cfg),
            "task_policy_selects_z = {selects_z}"
        );
    }
}
