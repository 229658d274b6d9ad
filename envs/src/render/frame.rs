//! [`RenderGrid`] → RGB image, PNG file, animated GIF. Cells are coloured squares of
//! [`CELL_PX`] pixels with their glyph drawn in the built-in 5×7 font; the legend sits to the
//! right of the grid and the caption lines below it (word-wrapped).

use super::font::{glyph, GLYPH_H, GLYPH_W};
use super::RenderGrid;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Side of one grid cell in pixels.
pub const CELL_PX: usize = 24;
/// Font pixels are drawn as `TEXT_SCALE × TEXT_SCALE` squares.
const TEXT_SCALE: usize = 2;
/// Horizontal advance of one character.
const CHAR_W: usize = (GLYPH_W + 1) * TEXT_SCALE;
/// Height of one text line.
const LINE_H: usize = (GLYPH_H + 3) * TEXT_SCALE;
const MARGIN: usize = 8;
/// Captions wrap at no fewer than this many characters.
const MIN_CAPTION_CHARS: usize = 36;
const BACKGROUND: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [20, 20, 20];
const GRID_LINE: [u8; 3] = [70, 70, 70];

/// Errors of writing frames.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("cannot create {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode PNG {path}: {source}")]
    Png {
        path: PathBuf,
        source: png::EncodingError,
    },
    #[error("cannot encode GIF {path}: {source}")]
    Gif {
        path: PathBuf,
        source: gif::EncodingError,
    },
    #[error("no frames to write to {path}")]
    NoFrames { path: PathBuf },
    #[error("frame {width}×{height} px is larger than a GIF allows (65535)")]
    TooLarge { width: usize, height: usize },
}

/// An RGB image, `pixels` of shape `(height, width, 3)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major RGB bytes, `(height, width, 3)`.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    fn filled(width: usize, height: usize, color: [u8; 3]) -> Self {
        RgbImage {
            width,
            height,
            pixels: color.repeat(width * height),
        }
    }

    /// Colour at (x, y).
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    fn fill_rect(&mut self, x0: usize, y0: usize, w: usize, h: usize, color: [u8; 3]) {
        for y in y0..(y0 + h).min(self.height) {
            for x in x0..(x0 + w).min(self.width) {
                let i = 3 * (y * self.width + x);
                self.pixels[i..i + 3].copy_from_slice(&color);
            }
        }
    }

    fn draw_char(&mut self, x0: usize, y0: usize, c: char, color: [u8; 3]) {
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits >> (GLYPH_W - 1 - col) & 1 == 1 {
                    self.fill_rect(
                        x0 + col * TEXT_SCALE,
                        y0 + row * TEXT_SCALE,
                        TEXT_SCALE,
                        TEXT_SCALE,
                        color,
                    );
                }
            }
        }
    }

    fn draw_text(&mut self, x0: usize, y0: usize, text: &str, color: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            self.draw_char(x0 + i * CHAR_W, y0, c, color);
        }
    }

    /// Copy onto a larger background-coloured canvas (top-left aligned).
    fn padded(&self, width: usize, height: usize) -> RgbImage {
        let mut out = RgbImage::filled(width, height, BACKGROUND);
        for y in 0..self.height {
            let src = &self.pixels[3 * y * self.width..3 * (y + 1) * self.width];
            out.pixels[3 * y * width..3 * y * width + src.len()].copy_from_slice(src);
        }
        out
    }
}

/// Black or white, whichever reads better on `bg`.
fn ink_on(bg: [u8; 3]) -> [u8; 3] {
    let luma = 299 * bg[0] as u32 + 587 * bg[1] as u32 + 114 * bg[2] as u32;
    if luma > 128_000 {
        INK
    } else {
        [255, 255, 255]
    }
}

/// Greedy word wrap to `max_chars` per line (long words are cut).
fn wrap(line: &str, max_chars: usize) -> Vec<String> {
    let mut out = vec![String::new()];
    for word in line.split(' ') {
        let cur = out.last_mut().expect("never empty");
        let sep = usize::from(!cur.is_empty());
        if cur.chars().count() + sep + word.chars().count() <= max_chars {
            if sep == 1 {
                cur.push(' ');
            }
            cur.push_str(word);
        } else {
            let chars: Vec<char> = word.chars().collect();
            for chunk in chars.chunks(max_chars) {
                out.push(chunk.iter().collect());
            }
        }
    }
    out.retain(|l| !l.is_empty());
    out
}

/// Draw a frame: grid, legend on the right, caption below.
pub fn to_image(grid: &RenderGrid) -> RgbImage {
    let (gw, gh) = (grid.width * CELL_PX, grid.height * CELL_PX);
    let legend_chars = grid
        .legend
        .iter()
        .map(|(_, m)| m.chars().count())
        .max()
        .unwrap_or(0);
    let legend_w = if grid.legend.is_empty() {
        0
    } else {
        2 * MARGIN + CELL_PX + MARGIN + legend_chars * CHAR_W
    };
    let content_w = (gw + legend_w).max(MIN_CAPTION_CHARS * CHAR_W);
    // Continuation lines of a wrapped caption line are indented by two spaces.
    let caption: Vec<String> = grid
        .caption
        .iter()
        .flat_map(|l| {
            let lines = wrap(l, content_w / CHAR_W - 2);
            lines
                .into_iter()
                .enumerate()
                .map(|(i, w)| if i == 0 { w } else { format!("  {w}") })
        })
        .collect();
    let top_h = gh.max(grid.legend.len() * CELL_PX);
    let width = 2 * MARGIN + content_w;
    let height = 2 * MARGIN
        + top_h
        + if caption.is_empty() {
            0
        } else {
            MARGIN + caption.len() * LINE_H
        };
    let mut img = RgbImage::filled(width, height, BACKGROUND);

    let glyph_dx = (CELL_PX - GLYPH_W * TEXT_SCALE) / 2;
    let glyph_dy = (CELL_PX - GLYPH_H * TEXT_SCALE) / 2;
    img.fill_rect(MARGIN - 1, MARGIN - 1, gw + 1, gh + 1, GRID_LINE);
    for y in 0..grid.height {
        for x in 0..grid.width {
            let cell = grid.cells[y * grid.width + x];
            let (px, py) = (MARGIN + x * CELL_PX, MARGIN + y * CELL_PX);
            img.fill_rect(px, py, CELL_PX - 1, CELL_PX - 1, cell.color);
            if cell.glyph != '.' && cell.glyph != ' ' {
                img.draw_char(px + glyph_dx, py + glyph_dy, cell.glyph, ink_on(cell.color));
            }
        }
    }

    let lx = MARGIN + gw + 2 * MARGIN;
    for (i, (c, meaning)) in grid.legend.iter().enumerate() {
        let y = MARGIN + i * CELL_PX;
        // Swatch in the colour the glyph has on the grid (if it is on the grid now).
        let color = grid
            .cells
            .iter()
            .find(|cell| cell.glyph == *c)
            .map_or(BACKGROUND, |cell| cell.color);
        img.fill_rect(lx, y, CELL_PX - 1, CELL_PX - 1, GRID_LINE);
        img.fill_rect(lx + 1, y + 1, CELL_PX - 3, CELL_PX - 3, color);
        img.draw_char(lx + glyph_dx, y + glyph_dy, *c, ink_on(color));
        img.draw_text(lx + CELL_PX + MARGIN, y + glyph_dy, meaning, INK);
    }

    let cy = MARGIN + top_h + MARGIN;
    for (i, line) in caption.iter().enumerate() {
        img.draw_text(MARGIN, cy + i * LINE_H, line, INK);
    }
    img
}

fn create(path: &Path) -> Result<BufWriter<File>, FrameError> {
    File::create(path)
        .map(BufWriter::new)
        .map_err(|source| FrameError::Io {
            path: path.to_path_buf(),
            source,
        })
}

/// Write one frame as an 8-bit RGB PNG.
pub fn write_png(grid: &RenderGrid, path: &Path) -> Result<(), FrameError> {
    let img = to_image(grid);
    let png_err = |source| FrameError::Png {
        path: path.to_path_buf(),
        source,
    };
    let mut encoder = png::Encoder::new(create(path)?, img.width as u32, img.height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(png_err)?;
    writer.write_image_data(&img.pixels).map_err(png_err)?;
    writer.finish().map_err(png_err)
}

/// Write an episode as a looping animated GIF, `delay` per frame (10 ms resolution). Frames of
/// different sizes are padded to the largest.
pub fn write_gif(grids: &[RenderGrid], path: &Path, delay: Duration) -> Result<(), FrameError> {
    if grids.is_empty() {
        return Err(FrameError::NoFrames {
            path: path.to_path_buf(),
        });
    }
    let images: Vec<RgbImage> = grids.iter().map(to_image).collect();
    let width = images.iter().map(|i| i.width).max().unwrap_or(0);
    let height = images.iter().map(|i| i.height).max().unwrap_or(0);
    let (w16, h16) = match (u16::try_from(width), u16::try_from(height)) {
        (Ok(w), Ok(h)) => (w, h),
        _ => return Err(FrameError::TooLarge { width, height }),
    };
    let images: Vec<RgbImage> = images.iter().map(|i| i.padded(width, height)).collect();

    // Rendered frames use few colours: one exact global palette unless there are > 256.
    let mut palette: Vec<[u8; 3]> = Vec::new();
    let mut index = std::collections::HashMap::new();
    for px in images.iter().flat_map(|i| i.pixels.chunks_exact(3)) {
        let c = [px[0], px[1], px[2]];
        if !index.contains_key(&c) && index.len() <= 256 {
            index.insert(c, palette.len() as u8);
            palette.push(c);
        }
    }
    let exact = index.len() <= 256;
    let gif_err = |source| FrameError::Gif {
        path: path.to_path_buf(),
        source,
    };
    let global: Vec<u8> = if exact { palette.concat() } else { Vec::new() };
    let mut encoder = gif::Encoder::new(create(path)?, w16, h16, &global).map_err(gif_err)?;
    encoder.set_repeat(gif::Repeat::Infinite).map_err(gif_err)?;
    let centis = (delay.as_millis() / 10).min(u16::MAX as u128) as u16;
    for img in &images {
        let mut frame = if exact {
            let pixels: Vec<u8> = img
                .pixels
                .chunks_exact(3)
                .map(|p| index[&[p[0], p[1], p[2]]])
                .collect();
            gif::Frame::from_indexed_pixels(w16, h16, pixels, None)
        } else {
            gif::Frame::from_rgb_speed(w16, h16, &img.pixels, 10)
        };
        frame.delay = centis;
        encoder.write_frame(&frame).map_err(gif_err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_keeps_words_and_cuts_long_ones() {
        assert_eq!(
            wrap("inventory: wood 1, stick 2", 12),
            ["inventory:", "wood 1,", "stick 2"]
        );
        assert_eq!(wrap("abcdefghij", 4), ["abcd", "efgh", "ij"]);
        assert!(wrap("", 5).is_empty());
    }
}
