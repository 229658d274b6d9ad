//! Reading and writing the trace `initial_state` JSON (`shared/spec/trace-format.md` §3) with
//! full validation: every problem is an [`EnvError::InvalidState`] naming the field.
//!
//! - [`write`]: the state as JSON (what `get_state` returns).
//! - [`read`]: parse and validate (what `set_state` accepts).

mod read;
mod write;

pub use read::read_state;
pub use write::write_state;

use super::checkpoints::Checkpoints;
use super::grid::{World, NONE, WALL};
use super::schema::EnvSchema;
use crate::env::EnvError;
use serde_json::{Map, Value};

/// Everything `set_state` restores.
#[derive(Debug, Clone, Copy)]
pub struct LoadedState {
    /// Grid, objects, agent and step count.
    pub world: World,
    /// Checkpoint flags and trackers.
    pub ckpt: Checkpoints,
    /// Printer `[table_cleaned, printer_ready]`.
    pub env_vars: [bool; 2],
}

/// Builds `InvalidState` errors for one env.
pub(crate) struct Check {
    env: &'static str,
}

impl Check {
    fn err(&self, field: impl Into<String>, why: impl Into<String>) -> EnvError {
        EnvError::InvalidState {
            env: self.env,
            field: field.into(),
            why: why.into(),
        }
    }

    fn get<'a>(&self, v: &'a Value, key: &str, path: &str) -> Result<&'a Value, EnvError> {
        let obj = v
            .as_object()
            .ok_or_else(|| self.err(path, format!("expected an object, got {v}")))?;
        obj.get(key)
            .ok_or_else(|| self.err(join(path, key), "missing"))
    }

    fn int(&self, v: &Value, path: &str, max: i64) -> Result<i64, EnvError> {
        match v.as_i64() {
            Some(i) if (0..=max).contains(&i) => Ok(i),
            Some(i) => Err(self.err(path, format!("{i} is outside 0..={max}"))),
            None => Err(self.err(path, format!("expected an integer, got {v}"))),
        }
    }

    fn boolean(&self, v: &Value, path: &str) -> Result<bool, EnvError> {
        v.as_bool()
            .ok_or_else(|| self.err(path, format!("expected a bool, got {v}")))
    }

    fn pos(&self, v: &Value, path: &str) -> Result<(u8, u8), EnvError> {
        match v.as_array().map(Vec::as_slice) {
            Some([x, y]) => Ok((
                self.int(x, &format!("{path}[0]"), 255)? as u8,
                self.int(y, &format!("{path}[1]"), 255)? as u8,
            )),
            _ => Err(self.err(path, format!("expected [x, y], got {v}"))),
        }
    }

    fn array<'a>(&self, v: &'a Value, path: &str) -> Result<&'a Vec<Value>, EnvError> {
        v.as_array()
            .ok_or_else(|| self.err(path, format!("expected an array, got {v}")))
    }

    fn object<'a>(&self, v: &'a Value, path: &str) -> Result<&'a Map<String, Value>, EnvError> {
        v.as_object()
            .ok_or_else(|| self.err(path, format!("expected an object, got {v}")))
    }

    /// A null or a name from `schema` satisfying `ok` (furniture / small object).
    fn name_ref(
        &self,
        schema: &EnvSchema,
        v: &Value,
        path: &str,
        furniture: bool,
    ) -> Result<u8, EnvError> {
        if v.is_null() {
            return Ok(NONE);
        }
        let name = v
            .as_str()
            .ok_or_else(|| self.err(path, format!("expected a name or null, got {v}")))?;
        match schema.obj_id(name) {
            Some(id) if schema.objs[id as usize].furniture == furniture => Ok(id),
            Some(_) => Err(self.err(
                path,
                format!(
                    "{name:?} is not a {}",
                    if furniture {
                        "piece of furniture"
                    } else {
                        "small object"
                    }
                ),
            )),
            None => Err(self.err(path, format!("unknown object {name:?}"))),
        }
    }
}

pub(crate) fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

pub(crate) fn name_or_null(schema: &EnvSchema, id: u8) -> Value {
    if id == NONE || id == WALL {
        Value::Null
    } else {
        Value::String(schema.objs[id as usize].name.to_string())
    }
}
