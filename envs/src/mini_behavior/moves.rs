//! The agent's moves that the mini-behavior envs share (`shared/spec/envs.md` §1.4), each with
//! the variable-graph edges it adds (§1.6). A small object's variables start with its x, y
//! pair at `var`; an env adds its own edges for what a move means to its objects.

use super::engine::{Core, AGENT, AGENT_DIR};
use super::grid::cell;
use crate::env::EnvError;

/// What a forward move did, for the edges of a carried object.
#[derive(Debug, Clone, Copy)]
pub struct Forward {
    /// The position variable that changes (0 = x, 1 = y).
    pub axis: usize,
    /// Did the agent move?
    pub moved: bool,
    /// What blocked the front cell ([`super::grid::NONE`] when nothing did).
    pub obstacle: u8,
    /// Edge of a carried object's position variable on `axis`: the agent and the action when
    /// it moved, else the agent and the obstacle.
    pub carried: u64,
}

impl Core {
    /// Turn left or right: the direction depends on the action.
    #[inline]
    pub fn turn(&mut self, left: bool) {
        let w = &mut self.world;
        w.agent_dir = (w.agent_dir + if left { 3 } else { 1 }) & 3;
        self.vgraph[2] |= self.action_bit;
    }

    /// Step forward if the front cell is empty. The changing position variable depends on the
    /// direction and the action when the agent moved, else on the agent and the obstacle
    /// (`obstacle_bits` gives an obstacle's position variables).
    #[inline]
    pub fn forward(&mut self, obstacle_bits: impl Fn(u8) -> u64) -> Forward {
        let w = &mut self.world;
        let axis = (w.agent_dir & 1) as usize;
        let (fx, fy) = w.front();
        let obstacle = w.obstacle(cell(fx, fy));
        let moved = w.forward();
        let blocked_by = obstacle_bits(obstacle);
        self.vgraph[axis] |= if moved {
            AGENT_DIR | self.action_bit
        } else {
            AGENT | blocked_by
        };
        Forward {
            axis,
            moved,
            obstacle,
            carried: AGENT | if moved { self.action_bit } else { blocked_by },
        }
    }

    /// Flip state `k` of `o` when it is in reach; variable `var` then depends on the agent,
    /// `o`'s position variables (`pos_bits`) and the action.
    #[inline]
    pub fn toggle(&mut self, o: u8, k: usize, var: usize, pos_bits: u64) {
        if self.world.in_reach(o) {
            self.world.objs[o as usize].states[k] ^= 1;
            self.vgraph[var] |= AGENT | pos_bits | self.action_bit;
        }
    }

    /// Pick up the first of `objs` that can be picked up (`var` gives an object's first
    /// variable); returns it.
    #[inline]
    pub fn pickup_first(&mut self, objs: &[u8], var: impl Fn(u8) -> usize) -> Option<u8> {
        let o = objs.iter().copied().find(|&o| self.world.can_pickup(o))?;
        self.world.pickup(o);
        self.carry_edges(var(o));
        Some(o)
    }

    /// Drop held `o` in front: into a container's layer where one takes it, else onto a plain
    /// layer, the layer drawn among the candidates. Returns whether it dropped.
    #[inline]
    pub fn drop_held(&mut self, o: u8, var: usize) -> Result<bool, EnvError> {
        let w = &mut self.world;
        if !w.held(o) {
            return Ok(false);
        }
        let inside = w.drop_in_layers();
        let options = if inside.is_empty() {
            w.plain_drop_layers()
        } else {
            inside
        };
        if options.is_empty() {
            return Ok(false);
        }
        let layer = self.draws.choose(options)?;
        if inside.is_empty() {
            w.put_front(o, layer);
        } else {
            w.put_front_inside(o, layer);
        }
        self.carry_edges(var);
        Ok(true)
    }

    /// Edges of a small object picked up or dropped: both its position variables (from `var`)
    /// depend on the agent, themselves and the action.
    #[inline]
    pub fn carry_edges(&mut self, var: usize) {
        let bits = AGENT | (0b11 << var) | self.action_bit;
        self.vgraph[var] |= bits;
        self.vgraph[var + 1] |= bits;
    }
}
