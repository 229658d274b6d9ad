//! Static description of each mini-behavior env's objects (names, footprints, state lists,
//! constant trace fields) and checkpoints, as in the trace `initial_state`
//! (`shared/spec/trace-format.md` §3; `shared/spec/envs.md` §1.2).

/// How a stored state value is typed in the trace JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateKind {
    /// JSON bool, stored as 0/1.
    Bool,
    /// JSON integer 0..=5 (frozen, soak, cleanness levels).
    Level,
}

/// One stored state of an object (`states` entry in the trace).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateSpec {
    /// Trace key in `states`.
    pub name: &'static str,
    /// JSON type.
    pub kind: StateKind,
}

/// Shorthand constructors for the tables below.
pub const fn boolean(name: &'static str) -> StateSpec {
    StateSpec {
        name,
        kind: StateKind::Bool,
    }
}

/// A 0..=5 level state.
pub const fn level(name: &'static str) -> StateSpec {
    StateSpec {
        name,
        kind: StateKind::Level,
    }
}

/// Everything about an object that never changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObjSchema {
    /// Trace name, e.g. `printer_0`.
    pub name: &'static str,
    /// Trace `type`, e.g. `printer`.
    pub ty: &'static str,
    /// Furniture occupies `width × height` cells and never moves.
    pub furniture: bool,
    /// Footprint width (1 for small objects).
    pub width: u8,
    /// Footprint height (1 for small objects).
    pub height: u8,
    /// Layers a piece of furniture occupies (empty for small objects).
    pub dims: &'static [u8],
    /// Layers things can be dropped into.
    pub can_contain: &'static [u8],
    /// Rendering-only trace field.
    pub can_seebehind: bool,
    /// Stored states in trace order; `states[0]` is always `onfloor`.
    pub states: &'static [StateSpec],
    /// Index of the `openable` state, if the object has one (fridge, car).
    pub open_state: Option<usize>,
    /// Constant trace `properties`.
    pub properties: &'static [&'static str],
    /// Constant trace `actions`.
    pub actions: &'static [&'static str],
}

/// Actions of the small objects that can be carried.
pub const CARRY_ACTIONS: &[&str] = &["pickup", "drop", "drop_in"];

/// A small (1 × 1, carriable, see-behind) object with no `properties`.
pub const fn small_object(
    name: &'static str,
    ty: &'static str,
    states: &'static [StateSpec],
    actions: &'static [&'static str],
) -> ObjSchema {
    ObjSchema {
        name,
        ty,
        furniture: false,
        width: 1,
        height: 1,
        dims: &[],
        can_contain: &[],
        can_seebehind: true,
        states,
        open_state: None,
        properties: &[],
        actions,
    }
}

/// A whole env's static description.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvSchema {
    /// Env id (for error messages).
    pub env: &'static str,
    /// Objects in `obj_instances` order (= state-update order).
    pub objs: &'static [ObjSchema],
    /// Checkpoint names in the order `update_stage_checkpoint` walks them (`succeed` last).
    pub checkpoints: &'static [&'static str],
    /// Names of the bool env variables (printer only).
    pub env_vars: &'static [&'static str],
}

impl EnvSchema {
    /// Object id of a trace name.
    pub fn obj_id(&self, name: &str) -> Option<u8> {
        self.objs
            .iter()
            .position(|o| o.name == name)
            .map(|i| i as u8)
    }
}
