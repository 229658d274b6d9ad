//! PNG / GIF frames: what is written decodes to the expected size and content.

use skild_envs::minecraft2d::Minecraft2d;
use skild_envs::render::{to_image, write_gif, write_png, CELL_PX};
use skild_envs::FactoredEnv;
use std::path::PathBuf;
use std::time::Duration;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("skild-frames-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn png_decodes_to_the_drawn_frame() {
    let grid = Minecraft2d::new(0).render();
    let path = scratch("minecraft.png");
    write_png(&grid, &path).unwrap();
    let decoder = png::Decoder::new(std::fs::File::open(&path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let img = to_image(&grid);
    assert_eq!(
        (info.width as usize, info.height as usize),
        (img.width, img.height)
    );
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert!(
        img.width >= grid.width * CELL_PX && img.height > grid.height * CELL_PX,
        "caption below the grid"
    );
    assert_eq!(&buf[..info.buffer_size()], &img.pixels[..]);
    // Render row 2, column 3 is the stone at (3,7): its cell colour fills the square's corner.
    let stone = grid.cells[2 * grid.width + 3];
    assert_eq!(stone.glyph, 's');
    let (x, y) = (8 + 3 * CELL_PX + 1, 8 + 2 * CELL_PX + 1);
    assert_eq!(img.pixel(x, y), stone.color);
}

#[test]
fn gif_has_one_frame_per_state() {
    let mut env = Minecraft2d::new(0);
    let mut frames = vec![env.render()];
    for a in [0, 0, 0, 4] {
        env.step(a).unwrap();
        frames.push(env.render());
    }
    let path = scratch("minecraft.gif");
    write_gif(&frames, &path, Duration::from_millis(200)).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(&path).unwrap())
        .unwrap();
    let (w, h) = (decoder.width() as usize, decoder.height() as usize);
    let largest = frames
        .iter()
        .map(to_image)
        .map(|i| (i.width, i.height))
        .max()
        .unwrap();
    assert_eq!((w, h), largest);
    let mut count = 0;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!(frame.delay, 20);
        // Exact palette: the decoded pixels are the drawn ones.
        let img = to_image(&frames[count]);
        let (x, y) = (8 + 2 * CELL_PX + 2, 8 + 2 * CELL_PX + 2);
        let i = 4 * (y * w + x);
        assert_eq!(&frame.buffer[i..i + 3], &img.pixel(x, y)[..]);
        count += 1;
    }
    assert_eq!(count, frames.len());
    assert!(write_gif(&[], &path, Duration::ZERO).is_err());
}
