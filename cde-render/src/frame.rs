//! A rendered image and its per-pixel object ids.

use cde_core::{Image, Mask};

/// One rendered view: the colour image and, for every pixel, the id of the object it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Colour, `width x height x 3` u8, row 0 at the top.
    pub rgb: Image,
    /// `Instance::object_id` of the nearest surface at each pixel (0 = background), row-major
    /// `height x width`, row 0 at the top, aligned with `rgb`.
    pub ids: Vec<u16>,
}

impl Frame {
    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.rgb.height()
    }

    /// The object id at pixel (x, y), x from the left, y from the top.
    pub fn id_at(&self, x: u32, y: u32) -> u16 {
        assert!(
            x < self.width() && y < self.height(),
            "pixel ({x}, {y}) is outside the frame"
        );
        self.ids[(y * self.width() + x) as usize]
    }

    /// The pixels that show any of `object_ids`: the ground-truth mask of a concept made of these
    /// objects. Asking for id 0 includes the background.
    pub fn mask_of(&self, object_ids: &[u16]) -> Mask {
        let width = self.width();
        Mask::from_fn(width, self.height(), |x, y| {
            object_ids.contains(&self.ids[(y * width + x) as usize])
        })
    }

    /// The ids as a colour picture for eyeballing: background black, every other id a fixed,
    /// well-separated colour (the same id always gets the same colour).
    pub fn id_image(&self) -> Image {
        let mut image = Image::new(self.width(), self.height(), 3);
        for (pixel, &id) in image.as_bytes_mut().chunks_exact_mut(3).zip(&self.ids) {
            pixel.copy_from_slice(&id_color(id));
        }
        image
    }
}

/// A colour for an id: golden-ratio steps round the hue circle, full saturation and value.
fn id_color(id: u16) -> [u8; 3] {
    if id == 0 {
        return [0, 0, 0];
    }
    let hue = (id as f32 * 0.618_034).fract() * 6.0;
    let ramp = |offset: f32| {
        let distance = ((hue - offset).rem_euclid(6.0) - 3.0).abs();
        ((distance - 1.0).clamp(0.0, 1.0) * 255.0).round() as u8
    };
    [ramp(0.0), ramp(4.0), ramp(2.0)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> Frame {
        // 3x2: ids by pixel, row 0 first.
        Frame {
            rgb: Image::new(3, 2, 3),
            ids: vec![0, 5, 5, 7, 0, 5],
        }
    }

    #[test]
    fn mask_of_selects_exactly_the_pixels_of_the_ids() {
        let frame = frame();
        let mask = frame.mask_of(&[5]);
        assert_eq!(mask.to_bytes(), vec![0, 1, 1, 0, 0, 1]);
        assert_eq!(frame.mask_of(&[5, 7]).count(), 4);
        assert!(frame.mask_of(&[9]).is_empty());
        assert_eq!(frame.mask_of(&[0]).count(), 2);
    }

    #[test]
    fn id_at_reads_row_major_from_the_top() {
        let frame = frame();
        assert_eq!(frame.id_at(1, 0), 5);
        assert_eq!(frame.id_at(0, 1), 7);
    }

    #[test]
    fn id_colours_are_distinct_and_background_is_black() {
        assert_eq!(id_color(0), [0, 0, 0]);
        let colors: Vec<[u8; 3]> = (1..=16).map(id_color).collect();
        for (i, a) in colors.iter().enumerate() {
            assert_ne!(*a, [0, 0, 0]);
            for b in &colors[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }
}
