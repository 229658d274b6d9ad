//! One safetensors file per learner checkpoint: named tensors under prefixes (`online.`,
//! `adam.`, `meta.` …). Reading checks every name, shape and dtype before anything is applied,
//! and every error names the file and the tensor.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};

use super::UpdateError;
use crate::nets::adam::Adam;

/// Write `tensors` to `path` atomically (temporary file in the same folder, then rename).
pub fn write(path: &Path, tensors: Vec<(String, Tensor)>) -> Result<(), UpdateError> {
    let map: HashMap<String, Tensor> = tensors.into_iter().collect();
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let io = |op, msg: String| UpdateError::Io {
        path: path.to_path_buf(),
        op,
        msg,
    };
    candle_core::safetensors::save(&map, &tmp).map_err(|e| io("write", e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| io("rename into place", e.to_string()))
}

/// A u64 counter as a `(1,)` i64 tensor.
pub fn counter(v: u64) -> Result<Tensor, UpdateError> {
    Ok(Tensor::from_vec(vec![v as i64], 1, &Device::Cpu)?)
}

/// u64 counters as an `(n,)` i64 tensor.
pub fn counters(v: &[u64]) -> Result<Tensor, UpdateError> {
    let v: Vec<i64> = v.iter().map(|&x| x as i64).collect();
    let n = v.len();
    Ok(Tensor::from_vec(v, n, &Device::Cpu)?)
}

/// f64 values as an `(n,)` f64 tensor.
pub fn f64s(v: &[f64]) -> Result<Tensor, UpdateError> {
    Ok(Tensor::from_slice(v, v.len(), &Device::Cpu)?)
}

/// The tensors of one learner's file, added section by section (`online.`, `adam.`, `meta.` …),
/// then written at once with [`write`].
#[derive(Default)]
pub struct TensorWriter {
    tensors: Vec<(String, Tensor)>,
}

impl TensorWriter {
    /// The variables `vars` under `prefix` (shares storage).
    pub fn vars(&mut self, prefix: &str, vars: &[(String, Var)]) -> &mut Self {
        self.tensors.extend(
            vars.iter()
                .map(|(n, v)| (format!("{prefix}{n}"), v.as_tensor().clone())),
        );
        self
    }

    /// An optimiser's state under `prefix`; [`TensorFile::load_adam`] reads it back.
    pub fn adam(&mut self, prefix: &str, adam: &Adam) -> Result<&mut Self, UpdateError> {
        for (name, s) in adam.state()? {
            self.tensors.push((format!("{prefix}{name}"), s));
        }
        Ok(self)
    }

    /// Named tensors as they are.
    pub fn tensors(&mut self, tensors: impl IntoIterator<Item = (String, Tensor)>) -> &mut Self {
        self.tensors.extend(tensors);
        self
    }

    /// One named tensor.
    pub fn tensor(&mut self, name: &str, t: Tensor) -> &mut Self {
        self.tensors.push((name.to_string(), t));
        self
    }

    /// A u64 counter ([`counter`]).
    pub fn counter(&mut self, name: &str, v: u64) -> Result<&mut Self, UpdateError> {
        Ok(self.tensor(name, counter(v)?))
    }

    /// Write everything added to `path` ([`write`]).
    pub fn write(&mut self, path: &Path) -> Result<(), UpdateError> {
        write(path, std::mem::take(&mut self.tensors))
    }
}

/// A checkpoint file read into memory.
pub struct TensorFile {
    path: PathBuf,
    tensors: HashMap<String, Tensor>,
}

impl TensorFile {
    /// Read `path`.
    pub fn read(path: &Path) -> Result<Self, UpdateError> {
        let tensors =
            candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| UpdateError::Io {
                path: path.to_path_buf(),
                op: "read",
                msg: e.to_string(),
            })?;
        Ok(TensorFile {
            path: path.to_path_buf(),
            tensors,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Tensor `name` with exactly `dims` and `dtype`.
    pub fn get(&self, name: &str, dims: &[usize], dtype: DType) -> Result<Tensor, UpdateError> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| UpdateError::TensorMissing {
                path: self.path.clone(),
                name: name.to_string(),
                expected: dims.to_vec(),
            })?;
        if t.dims() != dims || t.dtype() != dtype {
            return Err(UpdateError::TensorShape {
                path: self.path.clone(),
                name: name.to_string(),
                found: t.dims().to_vec(),
                found_dtype: format!("{:?}", t.dtype()),
                expected: dims.to_vec(),
                dtype: format!("{dtype:?}"),
            });
        }
        Ok(t.clone())
    }

    /// Values of every variable of `vars` under `prefix`, checked (nothing is written).
    pub fn vars(&self, prefix: &str, vars: &[(String, Var)]) -> Result<Vec<Tensor>, UpdateError> {
        vars.iter()
            .map(|(n, v)| self.get(&format!("{prefix}{n}"), v.dims(), v.dtype()))
            .collect()
    }

    /// The tensors under `prefix`, prefix stripped (an optimiser state).
    pub fn section(&self, prefix: &str) -> HashMap<String, Tensor> {
        self.tensors
            .iter()
            .filter_map(|(k, t)| k.strip_prefix(prefix).map(|s| (s.to_string(), t.clone())))
            .collect()
    }

    /// `n` u64 counters written by [`counters`] / [`counter`].
    pub fn counters(&self, name: &str, n: usize) -> Result<Vec<u64>, UpdateError> {
        let v: Vec<i64> = self.get(name, &[n], DType::I64)?.to_vec1()?;
        v.into_iter()
            .map(|x| {
                u64::try_from(x).map_err(|_| UpdateError::BadTensor {
                    path: self.path.clone(),
                    name: name.to_string(),
                    why: format!("negative counter {x}"),
                })
            })
            .collect()
    }

    /// `n` f64 values written by [`f64s`].
    pub fn f64s(&self, name: &str, n: usize) -> Result<Vec<f64>, UpdateError> {
        Ok(self.get(name, &[n], DType::F64)?.to_vec1()?)
    }

    /// Load into `adam` the state [`TensorWriter::adam`] wrote under `prefix`; an error names
    /// this file.
    pub fn load_adam(&self, prefix: &str, adam: &mut Adam) -> Result<(), UpdateError> {
        adam.load_state(&self.section(prefix))
            .map_err(|source| UpdateError::Adam {
                path: self.path.clone(),
                source,
            })
    }
}

/// Write checked values into variables (same order as [`TensorFile::vars`]).
pub fn set_vars(vars: &[(String, Var)], values: &[Tensor]) -> Result<(), UpdateError> {
    for ((_, v), t) in vars.iter().zip(values) {
        v.set(t)?;
    }
    Ok(())
}
