//! The fixed world of CraftWorld with the gold recipe: kinds, entities, recipes, tools and the
//! deterministic reset layout (`shared/spec/envs.md` §5.1–§5.3).

/// Grid width and height (cells `0..10`; the border cells hold `boundary`).
pub const SIZE: u8 = 10;

/// Cookbook kinds in index order (`envs.md` §5.1): environment, primitives, recipes.
pub const KIND_NAMES: [&str; 11] = [
    "boundary", "workshop", "rock", "gold", "grass", "wood", "stone", "stick", "woodaxe",
    "stoneaxe", "rope",
];

/// Cookbook index of a kind (see [`KIND_NAMES`]).
pub type Kind = u8;
/// Kind `workshop`.
pub const WORKSHOP: Kind = 1;
/// Kind `rock`.
pub const ROCK: Kind = 2;
/// Kind `gold` (the goal).
pub const GOLD: Kind = 3;
/// Kind `grass`.
pub const GRASS: Kind = 4;
/// Kind `wood`.
pub const WOOD: Kind = 5;
/// Kind `stone`.
pub const STONE: Kind = 6;
/// Kind `stick`.
pub const STICK: Kind = 7;
/// Kind `woodaxe`.
pub const WOODAXE: Kind = 8;
/// Kind `stoneaxe`.
pub const STONEAXE: Kind = 9;
/// Kind `rope`.
pub const ROPE: Kind = 10;

/// First inventory kind: inventories cover kinds `GOLD..=ROPE` (primitives, then recipes).
pub const FIRST_INVENTORY_KIND: Kind = GOLD;
/// Number of inventory counters (gold, grass, wood, stone, stick, woodaxe, stoneaxe, rope).
pub const NUM_INVENTORY: usize = 8;
/// Largest inventory count the observation can hold (inventory nvec is 4).
pub const MAX_COUNT: u8 = 3;

/// Number of grid entities (factors 1..=11).
pub const NUM_ENTITIES: usize = 11;
/// Entity names in the env's `state` order (= factor order without agent and inventories).
pub const ENTITY_NAMES: [&str; NUM_ENTITIES] = [
    "gold", "rock0", "rock1", "rock2", "rock3", "grass0", "wood0", "wood1", "wood2", "stone0",
    "workshop",
];
/// Kind of each entity.
pub const ENTITY_KINDS: [Kind; NUM_ENTITIES] = [
    GOLD, ROCK, ROCK, ROCK, ROCK, GRASS, WOOD, WOOD, WOOD, STONE, WORKSHOP,
];
/// Index of the workshop entity (its position is a parent of every craft, `envs.md` §5.6).
pub const WORKSHOP_ENTITY: usize = 10;

/// Layout after every reset: the reference reseeds numpy with 0 in `reset()`, so its generator
/// always yields this placement (`envs.md` §5.2). Order as [`ENTITY_NAMES`].
pub const RESET_ENTITIES: [[u8; 2]; NUM_ENTITIES] = [
    [5, 2],
    [4, 2],
    [5, 1],
    [6, 2],
    [5, 3],
    [3, 3],
    [3, 5],
    [2, 4],
    [7, 6],
    [3, 7],
    [7, 3],
];
/// Agent position after every reset.
pub const RESET_AGENT: [u8; 2] = [2, 7];
/// Agent direction after every reset (DOWN).
pub const RESET_DIR: u8 = 0;

/// Move direction vectors by direction / move action id: DOWN (y−1), UP (y+1), LEFT (x−1), RIGHT (x+1).
pub const DIR_VEC: [[i8; 2]; 4] = [[0, -1], [0, 1], [-1, 0], [1, 0]];

/// A crafting recipe: every ingredient `(kind, count)` is consumed, the output gains 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recipe {
    /// Kind produced.
    pub output: Kind,
    /// Ingredients and their counts.
    pub ingredients: &'static [(Kind, u8)],
}

/// Recipes of craft actions 5..=8 (`craft_stick`, `craft_woodaxe`, `craft_stoneaxe`, `craft_rope`).
pub const RECIPES: [Recipe; 4] = [
    Recipe {
        output: STICK,
        ingredients: &[(WOOD, 1)],
    },
    Recipe {
        output: WOODAXE,
        ingredients: &[(WOOD, 1), (STICK, 1)],
    },
    Recipe {
        output: STONEAXE,
        ingredients: &[(STONE, 1), (STICK, 1)],
    },
    Recipe {
        output: ROPE,
        ingredients: &[(GRASS, 1)],
    },
];

/// Tool that must be held (count > 0, never consumed) to USE a thing of this kind.
pub const fn required_tool(kind: Kind) -> Option<Kind> {
    match kind {
        GOLD => Some(STONEAXE),
        STONE | ROCK => Some(WOODAXE),
        _ => None,
    }
}

/// Does collecting this kind add it to the inventory? (primitives yes; rock is only removed)
pub const fn is_primitive(kind: Kind) -> bool {
    matches!(kind, GOLD | GRASS | WOOD | STONE)
}

/// Is (x, y) a border (`boundary`) cell?
pub const fn is_boundary(x: u8, y: u8) -> bool {
    x == 0 || y == 0 || x == SIZE - 1 || y == SIZE - 1
}

/// Inventory slot of a kind (`GOLD..=ROPE` → 0..8).
pub const fn inventory_slot(kind: Kind) -> usize {
    (kind - FIRST_INVENTORY_KIND) as usize
}

/// Name of an inventory slot's kind (`gold`, …, `rope`).
pub fn inventory_name(slot: usize) -> &'static str {
    KIND_NAMES[slot + FIRST_INVENTORY_KIND as usize]
}
