//! `skild_envs._native`: the Rust side of the Python package `skild_envs`.
//!
//! # Layout
//! - [`vec_env`]: [`vec_env::NativeVecEnv`], a batch of one env type stepped on numpy arrays
//!   with the GIL released (what `skild_envs.make_vec` and the single envs wrap).
//! - [`skills`]: [`skills::NativeSkills`], the frozen skill networks of a released set, acting on
//!   a batch with the actor's own code (`skild_actor::ActingPolicies`).
//! - [`errors`]: Rust errors as Python `ValueError`s that name the env, the expected and the
//!   given value.
//!
//! Everything env-side is `skild_envs::vec_env::AnyVecEnv`; nothing here simulates.

mod errors;
mod skills;
mod vec_env;

use pyo3::prelude::*;

/// The static description of an env id as JSON (factors with their flat slices, actions, tasks,
/// horizon); unknown ids are a `ValueError` listing the known ones.
#[pyfunction]
fn spec_json(env_id: &str) -> PyResult<String> {
    let spec = skild_envs::spec_of(env_id).map_err(errors::env_error)?;
    Ok(vec_env::spec_to_json(spec).to_string())
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<vec_env::NativeVecEnv>()?;
    m.add_class::<skills::NativeSkills>()?;
    m.add_function(wrap_pyfunction!(spec_json, m)?)?;
    m.add("ENV_IDS", skild_envs::ENV_IDS.to_vec())?;
    Ok(())
}
