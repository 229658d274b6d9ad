//! Character/colour picture of a mini-behavior state: walls, furniture, the topmost small
//! object of each cell, the agent with its direction, and captions with object states.

use super::grid::{cell, World, NONE, WALL};
use super::schema::StateKind;
use crate::render::{RenderCell, RenderGrid};

const FLOOR: RenderCell = RenderCell {
    glyph: '.',
    color: [235, 235, 235],
};
const WALL_CELL: RenderCell = RenderCell {
    glyph: '#',
    color: [90, 90, 90],
};
const AGENT_COLOR: [u8; 3] = [220, 40, 40];
const ARROWS: [char; 4] = ['>', 'v', '<', '^'];

/// Glyph, colour and legend text of an object type.
fn look(ty: &str) -> (char, [u8; 3], &'static str) {
    match ty {
        "table" => ('T', [160, 110, 60], "table"),
        "electric_refrigerator" => ('F', [150, 200, 240], "fridge"),
        "sink" => ('S', [120, 160, 200], "sink"),
        "car" => ('C', [200, 60, 160], "car"),
        "shelf" => ('H', [140, 100, 70], "shelf"),
        "bucket" => ('B', [100, 100, 220], "bucket"),
        "printer" => ('p', [40, 40, 40], "printer"),
        "olive" => ('o', [90, 140, 40], "olive"),
        "fish" => ('f', [250, 140, 60], "fish"),
        "date" => ('d', [150, 80, 40], "date"),
        "rag" => ('r', [230, 200, 60], "rag"),
        "soap" => ('s', [120, 220, 200], "soap"),
        _ => ('?', [255, 0, 255], "unknown"),
    }
}

/// Render a world; `extra` lines (env variables) go after the object captions.
pub fn render_world(w: &World, extra: &[String]) -> RenderGrid {
    let schema = w.schema;
    let (width, height) = (w.width as usize, w.height as usize);
    let mut cells = vec![FLOOR; width * height];
    for y in 0..w.height {
        for x in 0..w.width {
            let c = cell(x, y);
            let mut rc = FLOOR;
            // lowest to highest layer: furniture, then the object above it, so the top wins
            for l in 0..3 {
                for id in [w.furn[c][l], w.slot[c][l]] {
                    if id == WALL {
                        rc = WALL_CELL;
                    } else if id != NONE {
                        let (glyph, color, _) = look(schema.objs[id as usize].ty);
                        rc = RenderCell { glyph, color };
                    }
                }
            }
            cells[y as usize * width + x as usize] = rc;
        }
    }
    let a = w.agent_y as usize * width + w.agent_x as usize;
    cells[a] = RenderCell {
        glyph: ARROWS[w.agent_dir as usize & 3],
        color: AGENT_COLOR,
    };

    let mut caption = vec![format!("step {}", w.step_count)];
    let carried: Vec<&str> = (0..schema.objs.len())
        .filter(|&o| !schema.objs[o].furniture && w.held(o as u8))
        .map(|o| schema.objs[o].name)
        .collect();
    caption.push(format!(
        "carrying: {}",
        if carried.is_empty() {
            "nothing".to_string()
        } else {
            carried.join(", ")
        }
    ));
    for (i, s) in schema.objs.iter().enumerate() {
        let o = &w.objs[i];
        let states: Vec<String> = s
            .states
            .iter()
            .enumerate()
            .skip(1)
            .map(|(k, st)| match st.kind {
                StateKind::Bool => format!("{}={}", st.name, o.states[k] != 0),
                StateKind::Level => format!("{}={}", st.name, o.states[k]),
            })
            .collect();
        let (x, y) = w.observed_pos(i as u8);
        let inside = if o.inside == NONE {
            String::new()
        } else {
            format!(" inside {}", schema.objs[o.inside as usize].name)
        };
        caption.push(format!(
            "{} ({x},{y}){inside}: {}",
            s.name,
            states.join(" ")
        ));
    }
    caption.extend(extra.iter().cloned());

    let mut legend = vec![
        ('#', "wall".to_string()),
        ('.', "floor".to_string()),
        ('>', "agent (arrow = direction)".to_string()),
    ];
    for s in schema.objs {
        let (glyph, _, text) = look(s.ty);
        legend.push((glyph, text.to_string()));
    }
    RenderGrid {
        width,
        height,
        cells,
        caption,
        legend,
    }
}

#[cfg(test)]
mod tests {
    use crate::mini_behavior::{CleaningCar, InstallingPrinter};
    use crate::FactoredEnv;

    #[test]
    fn printer_layout_renders_walls_table_printer_and_agent() {
        let mut env = InstallingPrinter::new(0);
        let ascii = env.render().to_ascii();
        let rows: Vec<&str> = ascii.lines().collect();
        assert_eq!(rows[0], "########");
        assert_eq!(rows[2], "#TTT...#");
        assert_eq!(rows[4], "#...>..#");
        assert_eq!(rows[5], "#.....p#");
        assert!(ascii.contains("step 0") && ascii.contains("carrying: nothing"));
        // walk to face the printer from (5,5) and pick it up: it leaves the grid, the caption says so
        for a in [2, 1, 2, 0, 3] {
            env.step(a).unwrap();
        }
        let frame = env.render();
        assert_eq!(frame.to_ascii().lines().nth(5).unwrap(), "#....>.#");
        assert!(frame.caption.iter().any(|l| l == "carrying: printer_0"));
        assert!(frame
            .legend
            .iter()
            .any(|(g, t)| *g == 'p' && t == "printer"));
    }

    #[test]
    fn the_top_layer_wins_a_cell() {
        let ascii = CleaningCar::new(0).render().to_ascii();
        let rows: Vec<&str> = ascii.lines().collect();
        // rag and soap lie on top of the shelf at (6,5) and (6,6)
        assert_eq!(&rows[5][6..8], "rH");
        assert_eq!(&rows[6][6..8], "sH");
        assert_eq!(&rows[1][1..4], "CCC");
    }
}
