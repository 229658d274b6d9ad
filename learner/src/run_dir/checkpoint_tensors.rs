//! Matching a checkpoint's tensors against the model: every name the model has must be there with
//! the same shape, and nothing else; the error names the first offending tensor. The whole set is
//! checked before any variable is written, so a failed restore leaves the model untouched.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{Tensor, Var};

use super::checkpoint::LoadedCheckpoint;
use super::error::{Result, RunDirError};

/// Name → shape of every tensor in a set (what a model expects, or what a checkpoint holds).
pub fn shapes_of<'a>(
    named: impl IntoIterator<Item = (&'a String, &'a Tensor)>,
) -> BTreeMap<String, Vec<usize>> {
    named
        .into_iter()
        .map(|(n, t)| (n.clone(), t.dims().to_vec()))
        .collect()
}

/// The named tensors of a list of variables (shares their storage; nothing is copied).
pub fn tensors_of_vars(vars: &[(String, Var)]) -> HashMap<String, Tensor> {
    vars.iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect()
}

/// Check `found` (a checkpoint's tensors) against `expected` names and shapes. Missing tensors are
/// reported before unexpected ones, each group in name order, so the message is deterministic.
pub fn check_tensor_set(
    path: &Path,
    found: &HashMap<String, Tensor>,
    expected: &BTreeMap<String, Vec<usize>>,
) -> Result<()> {
    for (name, want) in expected {
        match found.get(name) {
            None => {
                return Err(RunDirError::TensorMissing {
                    path: path.to_path_buf(),
                    name: name.clone(),
                    expected: want.clone(),
                })
            }
            Some(t) if t.dims() != want.as_slice() => {
                return Err(RunDirError::TensorShape {
                    path: path.to_path_buf(),
                    name: name.clone(),
                    found: t.dims().to_vec(),
                    expected: want.clone(),
                })
            }
            Some(_) => {}
        }
    }
    let mut unexpected: Vec<&String> = found
        .keys()
        .filter(|n| !expected.contains_key(*n))
        .collect();
    unexpected.sort();
    if let Some(name) = unexpected.first() {
        return Err(RunDirError::TensorUnexpected {
            path: path.to_path_buf(),
            name: (*name).clone(),
            found: found[*name].dims().to_vec(),
        });
    }
    Ok(())
}

impl LoadedCheckpoint {
    /// Check the tensors against the names and shapes a model expects.
    pub fn check_tensors(&self, expected: &BTreeMap<String, Vec<usize>>) -> Result<()> {
        check_tensor_set(&self.folder, &self.tensors, expected)
    }

    /// Copy the checkpoint's tensors into `vars` (same names, shapes and dtypes), after checking
    /// the whole set.
    pub fn restore_vars(&self, vars: &[(String, Var)]) -> Result<()> {
        let expected = vars
            .iter()
            .map(|(n, v)| (n.clone(), v.dims().to_vec()))
            .collect();
        self.check_tensors(&expected)?;
        for (name, var) in vars {
            let saved = &self.tensors[name];
            if saved.dtype() != var.dtype() {
                return Err(RunDirError::Tensors {
                    path: self.folder.clone(),
                    msg: format!(
                        "tensor `{name}` is {:?}, the model expects {:?}",
                        saved.dtype(),
                        var.dtype()
                    ),
                });
            }
        }
        for (name, var) in vars {
            let saved = self.tensors[name]
                .to_device(var.device())
                .and_then(|t| var.set(&t));
            saved.map_err(|e| RunDirError::Tensors {
                path: self.folder.clone(),
                msg: format!("cannot restore tensor `{name}`: {e}"),
            })?;
        }
        Ok(())
    }

    /// The path of an extra blob, if the checkpoint has it.
    pub fn extra_path(&self, name: &str) -> Option<std::path::PathBuf> {
        self.extras
            .iter()
            .any(|n| n == name)
            .then(|| self.folder.join(name))
    }

    /// Read an extra blob into memory; `None` if the checkpoint has no such extra.
    pub fn read_extra(&self, name: &str) -> Result<Option<Vec<u8>>> {
        let Some(path) = self.extra_path(name) else {
            return Ok(None);
        };
        std::fs::read(&path)
            .map(Some)
            .map_err(super::error::io_err("read", &path))
    }
}
