//! Env ids → constructors.

use crate::env::{EnvError, FactoredEnv};
use crate::spec::EnvSpec;

/// Every env id, in the order the CLI lists them.
pub const ENV_IDS: [&str; 4] = ["installing_printer", "thawing", "cleaning_car", "minecraft2d"];

fn unknown(name: &str) -> EnvError {
    EnvError::UnknownEnv { name: name.to_string(), known: ENV_IDS.to_vec() }
}

/// Static spec of an env id.
pub fn spec_of(id: &str) -> Result<&'static EnvSpec, EnvError> {
    match id {
        _ => Err(unknown(id)),
    }
}

/// A fresh env, reset with `seed`.
pub fn make_env(id: &str, seed: u64) -> Result<Box<dyn FactoredEnv>, EnvError> {
    let _ = seed;
    match id {
        _ => Err(unknown(id)),
    }
}
