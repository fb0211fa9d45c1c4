//! Evaluation GIFs: the wrist camera beside the masks the agent was given and the masks its
//! decoder predicts, so a researcher sees at a glance whether the concept head tracks the object.

use std::path::Path;

use anyhow::{Context, Result};
use cde_core::{Image, Mask};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbaImage};

/// Upscaling of each 84x84 panel, so the GIF is readable.
const SCALE: u32 = 3;
/// Given masks are drawn green, predicted ones magenta.
const GIVEN_COLOR: [u8; 3] = [40, 220, 60];
const PREDICTED_COLOR: [u8; 3] = [230, 40, 220];
/// Frame delay (ms): the kitchen runs at 12.5 Hz, played back at that speed.
const DELAY_MS: u32 = 80;

/// One step of an evaluation episode.
pub struct Panel {
    /// The wrist-camera frame.
    pub rgb: Image,
    /// The masks the mask source gave (one per concept).
    pub given: Vec<Mask>,
    /// The decoder's masks (empty for methods without a concept head).
    pub predicted: Vec<Mask>,
}

/// `rgb` with `masks` blended in `color` at 50 %.
pub fn overlay(rgb: &Image, masks: &[Mask], color: [u8; 3]) -> Image {
    let mut out = rgb.clone();
    for y in 0..rgb.height() {
        for x in 0..rgb.width() {
            if masks.iter().any(|m| m.get(x, y)) {
                let pixel = out.pixel_mut(x, y);
                for c in 0..3 {
                    pixel[c] = ((u16::from(pixel[c]) + u16::from(color[c])) / 2) as u8;
                }
            }
        }
    }
    out
}

fn panel_row(panel: &Panel) -> Vec<Image> {
    let mut row = vec![panel.rgb.clone(), overlay(&panel.rgb, &panel.given, GIVEN_COLOR)];
    if !panel.predicted.is_empty() {
        row.push(overlay(&panel.rgb, &panel.predicted, PREDICTED_COLOR));
    }
    row
}

fn compose(images: &[Image]) -> RgbaImage {
    let (w, h) = (images[0].width(), images[0].height());
    let mut out = RgbaImage::new(w * SCALE * images.len() as u32, h * SCALE);
    for (i, image) in images.iter().enumerate() {
        for y in 0..h * SCALE {
            for x in 0..w * SCALE {
                let p = image.pixel(x / SCALE, y / SCALE);
                out.put_pixel(i as u32 * w * SCALE + x, y, image::Rgba([p[0], p[1], p[2], 255]));
            }
        }
    }
    out
}

/// An encoded animated GIF and its size in pixels.
pub struct Gif {
    /// The GIF file's bytes.
    pub bytes: Vec<u8>,
    /// Width of every frame.
    pub width: u32,
    /// Height of every frame.
    pub height: u32,
}

/// Encodes the panels as an animated GIF: camera | given masks | predicted masks.
pub fn encode_gif(panels: &[Panel]) -> Result<Gif> {
    let mut bytes = Vec::new();
    let (mut width, mut height) = (0, 0);
    {
        let mut encoder = GifEncoder::new_with_speed(&mut bytes, 10);
        encoder.set_repeat(Repeat::Infinite).context("encoding a GIF")?;
        for panel in panels {
            let image = compose(&panel_row(panel));
            (width, height) = image.dimensions();
            encoder.encode_frame(Frame::from_parts(image, 0, 0, Delay::from_numer_denom_ms(DELAY_MS, 1))).context("encoding a GIF")?;
        }
        // The encoder writes the GIF trailer when dropped.
    }
    Ok(Gif { bytes, width, height })
}

/// Writes the panels as an animated GIF ([`encode_gif`]) to `path`, atomically; returns it.
pub fn write_gif(path: &Path, panels: &[Panel]) -> Result<Gif> {
    let gif = encode_gif(panels)?;
    cde_core::write_atomic(path, &gif.bytes).with_context(|| format!("writing the GIF {}", path.display()))?;
    Ok(gif)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlay_tints_only_masked_pixels() {
        let rgb = Image::from_raw(2, 1, 3, vec![100, 100, 100, 100, 100, 100]).unwrap();
        let mask = Mask::from_fn(2, 1, |x, _| x == 1);
        let out = overlay(&rgb, &[mask], [200, 0, 100]);
        assert_eq!(out.pixel(0, 0), &[100, 100, 100]);
        assert_eq!(out.pixel(1, 0), &[150, 50, 100]);
    }

    #[test]
    fn gif_has_one_frame_per_panel() {
        let dir = tempfile::tempdir().unwrap();
        let panels: Vec<Panel> = (0..3)
            .map(|i| Panel {
                rgb: Image::new(8, 8, 3),
                given: vec![Mask::from_fn(8, 8, |x, _| x < i)],
                predicted: vec![Mask::new(8, 8)],
            })
            .collect();
        let path = dir.path().join("eval.gif");
        let gif = write_gif(&path, &panels).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), gif.bytes);
        let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap())).unwrap();
        use image::AnimationDecoder;
        let frames = decoder.into_frames().collect_frames().unwrap();
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[0].buffer().width(), 8 * SCALE * 3);
        assert_eq!((gif.width, gif.height), (frames[0].buffer().width(), frames[0].buffer().height()));
    }
}
