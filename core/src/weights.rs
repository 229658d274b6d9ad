//! The weights actors act with (spec §4A.5), as one versioned bundle: the dynamics model (graph
//! inference), the N skill networks, the graph-selection (or task) policy, and the graph-history
//! table its action ids index into — versioned together so an action id always means the row the
//! policy was trained on.
//!
//! In one process a bundle moves as deep-copied tensors; between processes it is one safetensors
//! file (the `safetensors` bytes of the proto `Weights` message): tensors keep their names with a
//! role prefix (`dynamics.`, `lower.`, `upper.`) and the history travels as a `u32` tensor
//! `history.rows` of shape (rows, 2) = (factor, parent bits).

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use skild_envs::GraphRow;
use std::collections::HashMap;

/// Errors of building or decoding a bundle; each names the tensor at fault.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("weights bundle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("weights bundle is not a safetensors file: {0}")]
    Format(String),
    #[error("weights bundle has no tensor `{name}`")]
    Missing { name: String },
    #[error("weights bundle tensor `{name}` has shape {got:?}; the model expects {expected:?}")]
    Shape {
        name: String,
        got: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("weights bundle `history.rows`: {0}")]
    History(String),
}

/// One role's prefix inside a bundle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The dynamics model (`dynamics.`).
    Dynamics,
    /// The wide skill network, online weights (`lower.`).
    Lower,
    /// π_G or π_task (`upper.`).
    Upper,
}

impl Role {
    fn prefix(self) -> &'static str {
        match self {
            Role::Dynamics => "dynamics.",
            Role::Lower => "lower.",
            Role::Upper => "upper.",
        }
    }
}

/// A versioned set of acting weights plus the history table.
#[derive(Debug, Clone)]
pub struct WeightsBundle {
    /// Monotone version (1, 2, …); 0 = never published.
    pub version: u64,
    /// Env steps the learner had consumed when it was taken.
    pub env_steps: u64,
    /// Prefixed tensor name → deep copy of the value.
    pub tensors: HashMap<String, Tensor>,
    /// The graph-history table (action id → row).
    pub history: Vec<GraphRow>,
    /// Who acts in the learner's current phase (`random-all`, `random-upper`, `policy`), so
    /// remote actors follow the schedule.
    pub collect_mode: String,
}

impl WeightsBundle {
    /// An empty bundle.
    pub fn new(version: u64, env_steps: u64, history: Vec<GraphRow>) -> Self {
        WeightsBundle {
            version,
            env_steps,
            tensors: HashMap::new(),
            history,
            collect_mode: String::new(),
        }
    }

    /// Add deep copies of every variable of `varmap` under `role` (copies: the learner keeps
    /// updating its variables in place).
    pub fn add_varmap(&mut self, role: Role, varmap: &VarMap) -> Result<(), WeightsError> {
        let data = varmap.data().lock().expect("varmap lock");
        for (name, var) in data.iter() {
            self.tensors
                .insert(format!("{}{name}", role.prefix()), var.as_tensor().copy()?);
        }
        Ok(())
    }

    /// Does the bundle carry any tensor of `role`?
    pub fn has_role(&self, role: Role) -> bool {
        self.tensors.keys().any(|k| k.starts_with(role.prefix()))
    }

    /// Write the `role` tensors into the variables of `varmap` (same names, same shapes).
    pub fn load_into(&self, role: Role, varmap: &VarMap) -> Result<(), WeightsError> {
        let data = varmap.data().lock().expect("varmap lock");
        for (name, var) in data.iter() {
            let key = format!("{}{name}", role.prefix());
            let t = self
                .tensors
                .get(&key)
                .ok_or_else(|| WeightsError::Missing { name: key.clone() })?;
            if t.dims() != var.dims() {
                return Err(WeightsError::Shape {
                    name: key,
                    got: t.dims().to_vec(),
                    expected: var.dims().to_vec(),
                });
            }
            var.set(t)?;
        }
        Ok(())
    }

    /// The bundle as one safetensors file (metadata: version, env_steps).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, WeightsError> {
        let mut tensors: Vec<(String, Tensor)> = self
            .tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let flat: Vec<u32> = self
            .history
            .iter()
            .flat_map(|r| [r.factor as u32, r.parents])
            .collect();
        tensors.push((
            "history.rows".into(),
            Tensor::from_vec(flat, (self.history.len(), 2), &Device::Cpu)?,
        ));
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let meta: HashMap<String, String> = [
            ("version".to_string(), self.version.to_string()),
            ("env_steps".to_string(), self.env_steps.to_string()),
            ("collect_mode".to_string(), self.collect_mode.clone()),
        ]
        .into();
        let file = safetensors::serialize(tensors.iter().map(|(k, v)| (k.as_str(), v)), Some(meta))
            .map_err(|e| WeightsError::Format(e.to_string()))?;
        with_sorted_header(file)
    }

    /// Decode [`WeightsBundle::to_safetensors`] output.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, WeightsError> {
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| WeightsError::Format(e.to_string()))?;
        let field = |k: &str| -> Result<u64, WeightsError> {
            meta.metadata()
                .as_ref()
                .and_then(|m| m.get(k))
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| {
                    WeightsError::Format(format!("metadata `{k}` missing or not a number"))
                })
        };
        let (version, env_steps) = (field("version")?, field("env_steps")?);
        let collect_mode = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get("collect_mode"))
            .cloned()
            .unwrap_or_default();
        let mut tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)?;
        let rows = tensors
            .remove("history.rows")
            .ok_or_else(|| WeightsError::Missing {
                name: "history.rows".into(),
            })?;
        if rows.dtype() != DType::U32 || rows.rank() != 2 || rows.dim(1)? != 2 {
            return Err(WeightsError::History(format!(
                "expected u32 (rows, 2), got {:?} {:?}",
                rows.dtype(),
                rows.dims()
            )));
        }
        let history = rows
            .to_vec2::<u32>()?
            .into_iter()
            .map(|r| {
                u8::try_from(r[0])
                    .map(|factor| GraphRow {
                        factor,
                        parents: r[1],
                    })
                    .map_err(|_| WeightsError::History(format!("factor {} out of range", r[0])))
            })
            .collect::<Result<_, _>>()?;
        Ok(WeightsBundle {
            version,
            env_steps,
            tensors,
            history,
            collect_mode,
        })
    }
}

/// safetensors writes its metadata map in hash order, which changes from one map to the next
/// (and so from process to process). The header is written again with every object's keys in
/// sorted order, so that one bundle always gives the same bytes (checkpoints compare with `cmp`).
fn with_sorted_header(file: Vec<u8>) -> Result<Vec<u8>, WeightsError> {
    let bad = |why: String| WeightsError::Format(format!("safetensors output: {why}"));
    let n = file
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
        .ok_or_else(|| bad("no header length".into()))?;
    let header = file
        .get(8..8usize.saturating_add(n))
        .ok_or_else(|| bad("the header runs past the end".into()))?;
    let header: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| bad(e.to_string()))?;
    let mut text = serde_json::to_vec(&sort_keys(header)).map_err(|e| bad(e.to_string()))?;
    // Padded with spaces to a multiple of 8 bytes, as safetensors aligns the data.
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + file.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&file[8 + n..]);
    Ok(out)
}

/// `v` with the keys of every object in sorted order.
fn sort_keys(v: serde_json::Value) -> serde_json::Value {
    match v {
        serde_json::Value::Object(map) => {
            let mut entries: Vec<_> = map.into_iter().collect();
            entries.sort_by(|a, b| a.0.cmp(&b.0));
            serde_json::Value::Object(
                entries
                    .into_iter()
                    .map(|(k, v)| (k, sort_keys(v)))
                    .collect(),
            )
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::{Init, VarBuilder};

    fn varmap(value: f64) -> VarMap {
        let map = VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &Device::Cpu);
        vb.get_with_hints((2, 3), "a.weight", Init::Const(value))
            .unwrap();
        map
    }

    #[test]
    fn round_trips_through_safetensors_and_loads_into_a_varmap() {
        let src = varmap(1.5);
        let history = vec![
            GraphRow {
                factor: 1,
                parents: 0b101,
            },
            GraphRow {
                factor: 0,
                parents: 0b11,
            },
        ];
        let mut b = WeightsBundle::new(7, 1234, history.clone());
        b.add_varmap(Role::Lower, &src).unwrap();
        let bytes = b.to_safetensors().unwrap();
        let back = WeightsBundle::from_safetensors(&bytes).unwrap();
        assert_eq!((back.version, back.env_steps), (7, 1234));
        assert_eq!(back.history, history);
        assert!(back.has_role(Role::Lower) && !back.has_role(Role::Upper));
        let dst = varmap(0.0);
        back.load_into(Role::Lower, &dst).unwrap();
        let got = dst.data().lock().unwrap()["a.weight"]
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(got, vec![1.5; 6]);
    }

    /// safetensors alone writes the three metadata keys in a new hash order for every map.
    #[test]
    fn one_bundle_always_gives_the_same_bytes_with_its_header_keys_sorted() {
        let mut b = WeightsBundle::new(3, 700, vec![]);
        b.collect_mode = "policy".into();
        b.add_varmap(Role::Lower, &varmap(0.5)).unwrap();
        b.add_varmap(Role::Upper, &varmap(2.0)).unwrap();
        let first = b.to_safetensors().unwrap();
        for _ in 0..20 {
            assert_eq!(b.to_safetensors().unwrap(), first);
        }
        let n = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0, "the data stays 8-byte aligned");
        let header = std::str::from_utf8(&first[8..8 + n]).unwrap();
        let at = |key: &str| header.find(&format!("\"{key}\"")).unwrap();
        assert!(at("collect_mode") < at("env_steps") && at("env_steps") < at("version"));
        assert!(
            at("__metadata__") < at("lower.a.weight")
                && at("lower.a.weight") < at("upper.a.weight")
        );
        let back = WeightsBundle::from_safetensors(&first).unwrap();
        assert_eq!((back.version, back.env_steps), (3, 700));
        assert_eq!(back.collect_mode, "policy");
        assert!(back.has_role(Role::Lower) && back.has_role(Role::Upper));
    }

    #[test]
    fn copies_are_detached_from_later_updates() {
        let src = varmap(1.0);
        let mut b = WeightsBundle::new(1, 0, vec![]);
        b.add_varmap(Role::Upper, &src).unwrap();
        let var = src.data().lock().unwrap()["a.weight"].clone();
        var.set(&Tensor::zeros((2, 3), DType::F32, &Device::Cpu).unwrap())
            .unwrap();
        let kept = b.tensors["upper.a.weight"].sum_all().unwrap();
        assert_eq!(kept.to_scalar::<f32>().unwrap(), 6.0);
    }

    #[test]
    fn missing_or_misshaped_tensors_are_named() {
        let b = WeightsBundle::new(1, 0, vec![]);
        let err = b.load_into(Role::Lower, &varmap(0.0)).unwrap_err();
        assert!(err.to_string().contains("lower.a.weight"), "{err}");
        let map = VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &Device::Cpu);
        vb.get_with_hints((4, 3), "a.weight", Init::Const(0.0))
            .unwrap();
        let mut b = WeightsBundle::new(1, 0, vec![]);
        b.add_varmap(Role::Lower, &varmap(1.0)).unwrap();
        let err = b.load_into(Role::Lower, &map).unwrap_err();
        assert!(err.to_string().contains("[2, 3]"), "{err}");
        assert!(WeightsBundle::from_safetensors(b"garbage").is_err());
    }
}
