//! Shared builders of the learner's tests.

use skild_core::config::SkildConfig;

/// Cleaning a Car with small networks and a small replay.
pub fn tiny_config() -> SkildConfig {
    let mut cfg = SkildConfig::default();
    cfg.env.id = "cleaning_car".into();
    cfg.lower.hidden = vec![32, 32];
    cfg.lower.batch_size = 16;
    cfg.diayn.hidden = 32;
    cfg.diayn.batch_size = 64;
    cfg.upper.hidden = vec![32, 32];
    cfg.upper.minibatch_size = 16;
    cfg.upper.action_space_n = 8;
    cfg.replay.capacity = 4096;
    cfg
}
