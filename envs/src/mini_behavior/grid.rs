//! The mini-behavior world: a grid of cells with three layers, furniture, small objects and the
//! agent, plus the primitive interactions (`shared/spec/envs.md` §1.1–§1.4).
//!
//! Everything is fixed-size and `Copy` so that `reset`/`step` never allocate: a cell layer holds
//! one furniture id and one object id (`u8`, [`NONE`] when empty, [`WALL`] for the border), and
//! objects are indexed by their position in the env's object list ([`super::schema`]).

use super::schema::EnvSchema;

/// Largest grid side supported (the envs use 8 and 10).
pub const MAX_SIDE: usize = 10;
/// Cell storage size; cell `(x, y)` lives at `y * MAX_SIDE + x`.
pub const MAX_CELLS: usize = MAX_SIDE * MAX_SIDE;
/// Most objects (furniture included) in one env (cleaning car has 6).
pub const MAX_OBJS: usize = 6;
/// Empty slot / absent reference.
pub const NONE: u8 = u8::MAX;
/// Furniture id of a wall cell (all three layers).
pub const WALL: u8 = u8::MAX - 1;
/// Direction vectors: 0 east, 1 south, 2 west, 3 north (y grows downward).
pub const DIR_VEC: [(i8, i8); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];

/// Index of the `onfloor` value in every object's state list.
pub const ONFLOOR: usize = 0;

/// One object's mutable data. Furniture: `(x, y)` is the top-left anchor and never changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Obj {
    /// Column, or 0 while held (`(0, 0)` = in the agent's hand).
    pub x: u8,
    /// Row, or 0 while held.
    pub y: u8,
    /// Layer of the slot the object occupies (`dim` in the trace; [`NONE`] = null: held or
    /// furniture). A shift-down after a pickup lowers it with the object.
    pub dim: u8,
    /// `inside_of` object id or [`NONE`].
    pub inside: u8,
    /// `contains` object id or [`NONE`] (bookkeeping only).
    pub contains: u8,
    /// State values in the schema's order (bools as 0/1, levels 0..=5).
    pub states: [u8; 4],
}

impl Obj {
    /// An object with no position and all states 0.
    pub const EMPTY: Obj = Obj {
        x: 0,
        y: 0,
        dim: NONE,
        inside: NONE,
        contains: NONE,
        states: [0; 4],
    };
}

/// The complete simulator state apart from checkpoints and env variables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct World {
    /// The env's static object list.
    pub schema: &'static EnvSchema,
    /// Grid width (border walls included).
    pub width: u8,
    /// Grid height (border walls included).
    pub height: u8,
    /// Furniture id per cell and layer.
    pub furn: [[u8; 3]; MAX_CELLS],
    /// Small-object id per cell and layer.
    pub slot: [[u8; 3]; MAX_CELLS],
    /// Objects by id (schema order).
    pub objs: [Obj; MAX_OBJS],
    /// Agent column.
    pub agent_x: u8,
    /// Agent row.
    pub agent_y: u8,
    /// Agent direction 0..=3 ([`DIR_VEC`]).
    pub agent_dir: u8,
    /// Steps taken in this episode.
    pub step_count: u32,
}

/// Up to three candidate layers, in increasing order (the reference's order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Layers {
    /// Candidate layers (first `len` valid).
    pub list: [u8; 3],
    /// Number of candidates.
    pub len: u8,
}

impl Layers {
    fn push(&mut self, l: u8) {
        self.list[self.len as usize] = l;
        self.len += 1;
    }

    /// No candidate layer.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Storage index of cell `(x, y)`.
#[inline(always)]
pub fn cell(x: u8, y: u8) -> usize {
    y as usize * MAX_SIDE + x as usize
}

impl World {
    /// An empty `width × height` grid with border walls and no objects.
    pub fn empty(schema: &'static EnvSchema, width: u8, height: u8) -> Self {
        let mut w = World {
            schema,
            width,
            height,
            furn: [[NONE; 3]; MAX_CELLS],
            slot: [[NONE; 3]; MAX_CELLS],
            objs: [Obj::EMPTY; MAX_OBJS],
            agent_x: 1,
            agent_y: 1,
            agent_dir: 0,
            step_count: 0,
        };
        for y in 0..height {
            for x in 0..width {
                if w.is_border(x, y) {
                    w.furn[cell(x, y)] = [WALL; 3];
                }
            }
        }
        w
    }

    /// Is `(x, y)` a border (wall) cell?
    #[inline]
    pub fn is_border(&self, x: u8, y: u8) -> bool {
        x == 0 || y == 0 || x + 1 == self.width || y + 1 == self.height
    }

    /// Is `(x, y)` inside the walls?
    #[inline]
    pub fn is_interior(&self, x: u8, y: u8) -> bool {
        x >= 1 && y >= 1 && x + 2 <= self.width && y + 2 <= self.height
    }

    /// Put furniture `id` anchored at `(x0, y0)` on every cell of its footprint, in its layers.
    pub fn place_furniture(&mut self, id: u8, x0: u8, y0: u8) {
        let s = &self.schema.objs[id as usize];
        for dx in 0..s.width {
            for dy in 0..s.height {
                for &l in s.dims {
                    self.furn[cell(x0 + dx, y0 + dy)][l as usize] = id;
                }
            }
        }
        self.objs[id as usize].x = x0;
        self.objs[id as usize].y = y0;
    }

    /// The cell in front of the agent (always on the grid: the agent stands in the interior).
    #[inline]
    pub fn front(&self) -> (u8, u8) {
        let (dx, dy) = DIR_VEC[self.agent_dir as usize & 3];
        (
            (self.agent_x as i8 + dx) as u8,
            (self.agent_y as i8 + dy) as u8,
        )
    }

    /// Is object `o` held by the agent (stored position `(0, 0)`)?
    #[inline]
    pub fn held(&self, o: u8) -> bool {
        let ob = &self.objs[o as usize];
        ob.x == 0 && ob.y == 0
    }

    /// Observed position of object `o`: the agent's position while held.
    #[inline]
    pub fn observed_pos(&self, o: u8) -> (u8, u8) {
        if self.held(o) {
            (self.agent_x, self.agent_y)
        } else {
            (self.objs[o as usize].x, self.objs[o as usize].y)
        }
    }

    /// Does the footprint of furniture `f` cover `(x, y)`?
    #[inline]
    pub fn covers(&self, f: u8, x: u8, y: u8) -> bool {
        let ob = &self.objs[f as usize];
        let s = &self.schema.objs[f as usize];
        x >= ob.x && y >= ob.y && x < ob.x + s.width && y < ob.y + s.height
    }

    /// `atsamelocation(o, f)`: o's cell is one of furniture f's cells (held objects never match).
    #[inline]
    pub fn same_location(&self, o: u8, f: u8) -> bool {
        !self.held(o) && self.covers(f, self.objs[o as usize].x, self.objs[o as usize].y)
    }

    /// Is the cell completely empty (no wall, furniture or object in any layer)?
    #[inline]
    pub fn cell_empty(&self, c: usize) -> bool {
        self.furn[c] == [NONE; 3] && self.slot[c] == [NONE; 3]
    }

    /// The blocking thing of a cell as the graph sees it (§1.1): the highest layer with
    /// something, furniture first within a layer. [`WALL`], an object id, or [`NONE`].
    #[inline]
    pub fn obstacle(&self, c: usize) -> u8 {
        let mut hit = NONE;
        for l in 0..3 {
            if self.furn[c][l] != NONE {
                hit = self.furn[c][l];
            } else if self.slot[c][l] != NONE {
                hit = self.slot[c][l];
            }
        }
        hit
    }

    /// Is `o` inside a furniture that has an `openable` state which is closed?
    #[inline]
    fn shut_in(&self, o: u8) -> bool {
        let f = self.objs[o as usize].inside;
        if f == NONE {
            return false;
        }
        match self.schema.objs[f as usize].open_state {
            Some(k) => self.objs[f as usize].states[k] == 0,
            None => false,
        }
    }

    /// Reachability (§1.3) of a small object or a piece of furniture.
    #[inline]
    pub fn in_reach(&self, o: u8) -> bool {
        if self.shut_in(o) {
            return false;
        }
        let (fx, fy) = self.front();
        if self.schema.objs[o as usize].furniture {
            self.covers(o, fx, fy)
        } else {
            self.held(o) || (self.objs[o as usize].x == fx && self.objs[o as usize].y == fy)
        }
    }

    /// `Pickup.can`: in reach and not already held.
    #[inline]
    pub fn can_pickup(&self, o: u8) -> bool {
        !self.held(o) && self.in_reach(o)
    }

    /// Pickup (§1.4): remove `o` from the front cell (objects above shift down), hold it, and
    /// clear `inside_of` if the front cell has furniture in the layer it came from.
    pub fn pickup(&mut self, o: u8) {
        let (fx, fy) = self.front();
        let c = cell(fx, fy);
        let Some(d) = self.slot[c].iter().position(|&s| s == o) else {
            return; // unreachable for a reachable object: its slot is in the front cell
        };
        for k in d..2 {
            let above = self.slot[c][k + 1];
            self.slot[c][k] = above;
            if above != NONE {
                self.objs[above as usize].dim = k as u8; // the object falls one layer
            }
        }
        self.slot[c][2] = NONE;
        let f = self.furn[c][d];
        let ob = &mut self.objs[o as usize];
        ob.x = 0;
        ob.y = 0;
        ob.dim = NONE;
        ob.states[ONFLOOR] = 0;
        if f != NONE && f != WALL {
            ob.inside = NONE;
            self.objs[f as usize].contains = NONE;
        }
    }

    /// Plain-drop layers of the front cell (§1.4).
    pub fn plain_drop_layers(&self) -> Layers {
        let (fx, fy) = self.front();
        let c = cell(fx, fy);
        let (f, s) = (&self.furn[c], &self.slot[c]);
        let mut out = Layers::default();
        for i in 0..3 {
            let below_full = i == 0 || f[i - 1] != NONE || s[i - 1] != NONE;
            if f[i] == NONE && s[i] == NONE && below_full {
                out.push(i as u8);
            }
        }
        out
    }

    /// Drop-in layers of the front cell (§1.4).
    pub fn drop_in_layers(&self) -> Layers {
        let (fx, fy) = self.front();
        let c = cell(fx, fy);
        let (f, s) = (&self.furn[c], &self.slot[c]);
        let mut out = Layers::default();
        for i in 0..3 {
            let fi = f[i];
            if s[i] != NONE || fi == NONE || fi == WALL {
                continue;
            }
            let fs = &self.schema.objs[fi as usize];
            let open = match fs.open_state {
                Some(k) => self.objs[fi as usize].states[k] != 0,
                None => true,
            };
            let below_full = i == 0 || s[i - 1] != NONE;
            if fs.can_contain.contains(&(i as u8)) && open && below_full {
                out.push(i as u8);
            }
        }
        out
    }

    /// Put held object `o` into `layer` of the front cell (Drop). `inside_of` is untouched.
    pub fn put_front(&mut self, o: u8, layer: u8) {
        let (fx, fy) = self.front();
        self.slot[cell(fx, fy)][layer as usize] = o;
        let ob = &mut self.objs[o as usize];
        ob.x = fx;
        ob.y = fy;
        ob.dim = layer;
    }

    /// DropIn: as [`World::put_front`], then `o` is inside that layer's furniture.
    pub fn put_front_inside(&mut self, o: u8, layer: u8) {
        self.put_front(o, layer);
        let (fx, fy) = self.front();
        let f = self.furn[cell(fx, fy)][layer as usize];
        self.objs[o as usize].inside = f;
        self.objs[f as usize].contains = o;
    }

    /// Try to move the agent forward; returns whether it moved.
    #[inline]
    pub fn forward(&mut self) -> bool {
        let (fx, fy) = self.front();
        if self.cell_empty(cell(fx, fy)) {
            self.agent_x = fx;
            self.agent_y = fy;
            true
        } else {
            false
        }
    }

    /// `onfloor` bookkeeping of the per-step state update (§1.5): "not held".
    #[inline]
    pub fn update_onfloor(&mut self) {
        for o in 0..self.schema.objs.len() {
            let h = self.held(o as u8);
            self.objs[o].states[ONFLOOR] = !h as u8;
        }
    }
}
