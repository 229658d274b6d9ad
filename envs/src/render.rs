//! A picture of an env state: one glyph and colour per grid cell plus caption lines.
//! Envs fill a [`RenderGrid`]; this module turns it into ASCII (terminal) and frames (PNG/GIF,
//! [`frame`]).

mod font;
pub mod frame;

pub use frame::{to_image, write_gif, write_png, FrameError, RgbImage, CELL_PX};

/// One grid cell of a rendered frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderCell {
    /// Glyph for the terminal (e.g. `#` wall, `>` agent facing east).
    pub glyph: char,
    /// Colour of the cell in image frames (RGB).
    pub color: [u8; 3],
}

/// A rendered frame: `width × height` cells, row-major with y growing downward, plus text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RenderGrid {
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `cells[y * width + x]`.
    pub cells: Vec<RenderCell>,
    /// Lines shown under the grid (object states, carried objects, step count).
    pub caption: Vec<String>,
    /// Glyph → meaning, for the legend.
    pub legend: Vec<(char, String)>,
}

impl RenderGrid {
    /// Terminal form: the grid rows, then the caption lines.
    pub fn to_ascii(&self) -> String {
        let mut s = String::with_capacity((self.width + 1) * self.height + 64);
        for y in 0..self.height {
            for x in 0..self.width {
                s.push(self.cells[y * self.width + x].glyph);
            }
            s.push('\n');
        }
        for line in &self.caption {
            s.push_str(line);
            s.push('\n');
        }
        s
    }
}
