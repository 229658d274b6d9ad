//! Shared builders of the update tests: tiny configs and cleaning_car replays from
//! `skild_core::replay::synthetic`.
#![allow(dead_code)]

use skild_core::config::SkildConfig;
use skild_core::replay::synthetic;
pub use skild_core::replay::synthetic::DataShape;
use skild_core::replay::LowerReplay;
use skild_envs::{spec_of, EnvSpec};

/// The cleaning_car spec (N 6, V 18, A 7).
pub fn cleaning_car() -> &'static EnvSpec {
    spec_of("cleaning_car").expect("cleaning_car is registered")
}

/// Reference config with tiny nets and batches.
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

/// A cleaning_car replay over 2 streams with `len` transitions each.
pub fn replay(cfg: &SkildConfig, len: u32, shape: DataShape, salt: u64) -> LowerReplay {
    synthetic::replay(cleaning_car(), cfg, 2, len, shape, salt).expect("synthetic replay")
}
