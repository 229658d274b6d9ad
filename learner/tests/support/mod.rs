//! Shared builders of the learner's tests.

use skild_core::config::SkildConfig;

/// Cleaning a Car with small acting networks and a small replay (these tests act and store;
/// they run no update).
pub fn tiny_config() -> SkildConfig {
    let mut cfg = SkildConfig::default();
    cfg.env.id = "cleaning_car".into();
    cfg.lower.hidden = vec![32, 32];
    cfg.upper.hidden = vec![32, 32];
    cfg.upper.action_space_n = 8;
    cfg.replay.capacity = 4096;
    cfg
}
