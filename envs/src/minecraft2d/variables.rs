//! Factors and variables of the Minecraft env (`shared/spec/envs.md` §5.3, §5.6): the static
//! [`SPEC`], variable indices (agent x, y, dir = 0..2; entity e at 3 + 2e, 4 + 2e; inventory
//! slots 25..32; action column 33) and the variable → factor map used to OR-reduce graphs.

use super::world::{MAX_COUNT, NUM_ENTITIES, SIZE};
use crate::spec::{EnvSpec, FactorSpec};

const fn pos(name: &'static str) -> FactorSpec {
    FactorSpec {
        name,
        nvec: &[SIZE, SIZE],
    }
}

const fn count(name: &'static str) -> FactorSpec {
    FactorSpec {
        name,
        nvec: &[MAX_COUNT + 1],
    }
}

/// Static spec: 20 factors (agent, 11 entities, 8 inventories), 9 actions, horizon 500.
pub static SPEC: EnvSpec = EnvSpec {
    id: "minecraft2d",
    factors: &[
        FactorSpec::new("agent", &[SIZE, SIZE, 4]),
        pos("gold"),
        pos("rock0"),
        pos("rock1"),
        pos("rock2"),
        pos("rock3"),
        pos("grass0"),
        pos("wood0"),
        pos("wood1"),
        pos("wood2"),
        pos("stone0"),
        pos("workshop"),
        count("inventory_gold"),
        count("inventory_grass"),
        count("inventory_wood"),
        count("inventory_stone"),
        count("inventory_stick"),
        count("inventory_woodaxe"),
        count("inventory_stoneaxe"),
        count("inventory_rope"),
    ],
    action_names: &[
        "DOWN",
        "UP",
        "LEFT",
        "RIGHT",
        "USE",
        "craft_stick",
        "craft_woodaxe",
        "craft_stoneaxe",
        "craft_rope",
    ],
    horizon: 500,
    tasks: &["mine_gold"],
};

/// Number of factors N.
pub const NUM_FACTORS: usize = 20;
/// Number of variables V (agent x, y, dir; 11 entity x, y pairs; 8 inventory counts).
pub const NUM_VARS: usize = 33;
/// Variable-graph column of the action (= V).
pub(super) const ACTION_COL: usize = NUM_VARS;
/// Bits of the agent's three variables.
pub(super) const AGENT_BITS: u64 = 0b111;

/// Variable index of entity `e`'s x (its y is the next one).
pub(super) const fn entity_var(e: usize) -> usize {
    3 + 2 * e
}

/// Variable index of an inventory slot.
pub(super) const fn inventory_var(slot: usize) -> usize {
    3 + 2 * NUM_ENTITIES + slot
}

/// Factor of every variable (index V = the action column → factor column N).
pub(super) const VAR_FACTOR: [u8; NUM_VARS + 1] = {
    let mut f = [0u8; NUM_VARS + 1];
    let mut v = 0;
    while v <= NUM_VARS {
        f[v] = if v < 3 {
            0
        } else if v < inventory_var(0) {
            1 + ((v - 3) / 2) as u8
        } else if v < NUM_VARS {
            (12 + v - inventory_var(0)) as u8
        } else {
            NUM_FACTORS as u8
        };
        v += 1;
    }
    f
};
