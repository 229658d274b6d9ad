//! Env ids → constructors.

use crate::env::{EnvError, FactoredEnv};
use crate::spec::EnvSpec;

/// Every env id, in the order the CLI lists them.
pub const ENV_IDS: [&str; 4] = [
    "installing_printer",
    "thawing",
    "cleaning_car",
    "minecraft2d",
];

fn unknown(name: &str) -> EnvError {
    EnvError::UnknownEnv {
        name: name.to_string(),
        known: ENV_IDS.to_vec(),
    }
}

/// Static spec of an env id.
pub fn spec_of(id: &str) -> Result<&'static EnvSpec, EnvError> {
    match id {
        "installing_printer" => Ok(&crate::mini_behavior::printer::SPEC),
        "thawing" => Ok(&crate::mini_behavior::thawing::SPEC),
        "cleaning_car" => Ok(&crate::mini_behavior::cleaning_car::SPEC),
        "minecraft2d" => Ok(&crate::minecraft2d::SPEC),
        _ => Err(unknown(id)),
    }
}

/// A fresh env, reset with `seed`.
pub fn make_env(id: &str, seed: u64) -> Result<Box<dyn FactoredEnv>, EnvError> {
    let _ = seed;
    match id {
        "installing_printer" => Ok(Box::new(crate::mini_behavior::InstallingPrinter::new(seed))),
        "thawing" => Ok(Box::new(crate::mini_behavior::Thawing::new(seed))),
        "cleaning_car" => Ok(Box::new(crate::mini_behavior::CleaningCar::new(seed))),
        "minecraft2d" => Ok(Box::new(crate::minecraft2d::Minecraft2d::new(seed))),
        _ => Err(unknown(id)),
    }
}
