//! Picture of a Minecraft state. The reference draws y = 0 at the bottom (DOWN = y−1 moves down
//! the screen), so render row r shows env row y = 9 − r.

use super::world::*;
use super::{Minecraft2d, NUM_ENTITIES, SPEC, WALL};
use crate::render::{RenderCell, RenderGrid};

const FLOOR: RenderCell = RenderCell {
    glyph: '.',
    color: [235, 230, 215],
};
const BOUNDARY: RenderCell = RenderCell {
    glyph: '#',
    color: [90, 90, 90],
};
/// Agent glyph per direction DOWN, UP, LEFT, RIGHT.
const AGENT_GLYPHS: [char; 4] = ['v', '^', '<', '>'];
const AGENT_COLOR: [u8; 3] = [40, 110, 230];

/// Glyph and colour of an entity kind.
fn kind_cell(kind: Kind) -> RenderCell {
    let (glyph, color) = match kind {
        WORKSHOP => ('W', [150, 90, 200]),
        ROCK => ('R', [130, 130, 140]),
        GOLD => ('G', [240, 200, 30]),
        GRASS => ('g', [110, 200, 80]),
        WOOD => ('w', [120, 75, 35]),
        STONE => ('s', [185, 185, 195]),
        _ => ('?', [255, 0, 255]),
    };
    RenderCell { glyph, color }
}

pub(super) fn render(env: &Minecraft2d) -> RenderGrid {
    let n = SIZE as usize;
    let mut cells = Vec::with_capacity(n * n);
    for row in 0..SIZE {
        let y = SIZE - 1 - row;
        for x in 0..SIZE {
            let c = env.cell(x, y);
            cells.push(if [x, y] == env.agent {
                RenderCell {
                    glyph: AGENT_GLYPHS[env.dir as usize],
                    color: AGENT_COLOR,
                }
            } else if c == WALL {
                BOUNDARY
            } else if (c as usize) < NUM_ENTITIES {
                kind_cell(ENTITY_KINDS[c as usize])
            } else {
                FLOOR
            });
        }
    }
    let held: Vec<String> = (0..NUM_INVENTORY)
        .filter(|&s| env.inventory[s] > 0)
        .map(|s| format!("{} {}", inventory_name(s), env.inventory[s]))
        .collect();
    let mut caption = vec![
        format!(
            "step {}/{}  facing {}",
            env.step_count, SPEC.horizon, SPEC.action_names[env.dir as usize]
        ),
        format!(
            "inventory: {}",
            if held.is_empty() {
                "empty".to_string()
            } else {
                held.join(", ")
            }
        ),
    ];
    if env.inventory[inventory_slot(GOLD)] > 0 {
        caption.push("gold mined".to_string());
    }
    let agent_glyph = AGENT_GLYPHS[env.dir as usize];
    let mut legend = vec![
        (agent_glyph, "agent (arrow = facing)".to_string()),
        ('#', "boundary".to_string()),
    ];
    for kind in [WORKSHOP, ROCK, GOLD, GRASS, WOOD, STONE] {
        legend.push((kind_cell(kind).glyph, KIND_NAMES[kind as usize].to_string()));
    }
    RenderGrid {
        width: n,
        height: n,
        cells,
        caption,
        legend,
    }
}
