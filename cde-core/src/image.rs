//! `Image`: the u8 pixels that flow from the renderer to the replay buffer untouched.

use std::path::Path;

use crate::error::{Error, Result};

/// An 8-bit image, `height x width x channels`, row-major, row 0 is the top of the picture.
///
/// Frames stay `u8` from the renderer to the replay buffer; only the encoder turns them into floats.
#[derive(Clone, PartialEq, Eq, Hash)]
pub struct Image {
    width: u32,
    height: u32,
    channels: u32,
    data: Vec<u8>,
}

impl std::fmt::Debug for Image {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Image({}x{}x{})", self.width, self.height, self.channels)
    }
}

impl Image {
    /// A black image.
    pub fn new(width: u32, height: u32, channels: u32) -> Image {
        let len = width as usize * height as usize * channels as usize;
        Image { width, height, channels, data: vec![0; len] }
    }

    /// Wraps raw HWC bytes; the length must be `width * height * channels`.
    pub fn from_raw(width: u32, height: u32, channels: u32, data: Vec<u8>) -> Result<Image> {
        let expected = width as usize * height as usize * channels as usize;
        if data.len() != expected {
            return Err(Error::BufferSize {
                what: "image",
                width,
                height,
                channels,
                expected,
                got: data.len(),
            });
        }
        Ok(Image { width, height, channels, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Channels per pixel (3 for RGB).
    pub fn channels(&self) -> u32 {
        self.channels
    }

    /// The HWC bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.data
    }

    /// The HWC bytes, mutable.
    pub fn as_bytes_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Gives the HWC bytes back.
    pub fn into_raw(self) -> Vec<u8> {
        self.data
    }

    fn offset(&self, x: u32, y: u32) -> usize {
        assert!(x < self.width && y < self.height, "pixel ({x}, {y}) outside {self:?}");
        (y as usize * self.width as usize + x as usize) * self.channels as usize
    }

    /// The channels of pixel `(x, y)`; `x` grows to the right, `y` downwards.
    pub fn pixel(&self, x: u32, y: u32) -> &[u8] {
        let start = self.offset(x, y);
        &self.data[start..start + self.channels as usize]
    }

    /// The channels of pixel `(x, y)`, mutable.
    pub fn pixel_mut(&mut self, x: u32, y: u32) -> &mut [u8] {
        let start = self.offset(x, y);
        let channels = self.channels as usize;
        &mut self.data[start..start + channels]
    }

    /// Writes a PNG (1 channel = grey, 3 = RGB, 4 = RGBA), for eyeballing and debugging.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let color = match self.channels {
            1 => image::ExtendedColorType::L8,
            3 => image::ExtendedColorType::Rgb8,
            4 => image::ExtendedColorType::Rgba8,
            channels => return Err(Error::Channels { channels }),
        };
        image::save_buffer(path, &self.data, self.width, self.height, color)
            .map_err(|e| Error::Png { path: path.to_path_buf(), message: e.to_string() })
    }

    /// Reads a PNG written by [`Image::save_png`] (grey, RGB or RGBA; 8 bits).
    pub fn load_png(path: impl AsRef<Path>) -> Result<Image> {
        let path = path.as_ref();
        let png_error = |message: String| Error::Png { path: path.to_path_buf(), message };
        let decoded = image::open(path).map_err(|e| png_error(e.to_string()))?;
        let (width, height) = (decoded.width(), decoded.height());
        let (channels, data) = match decoded {
            image::DynamicImage::ImageLuma8(buffer) => (1, buffer.into_raw()),
            image::DynamicImage::ImageRgb8(buffer) => (3, buffer.into_raw()),
            image::DynamicImage::ImageRgba8(buffer) => (4, buffer.into_raw()),
            other => return Err(png_error(format!("unsupported pixel format {:?}", other.color()))),
        };
        Image::from_raw(width, height, channels, data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_addressing_is_row_major_from_the_top() {
        let mut image = Image::new(4, 3, 3);
        image.pixel_mut(1, 2).copy_from_slice(&[10, 20, 30]);
        assert_eq!(image.as_bytes()[(2 * 4 + 1) * 3..(2 * 4 + 1) * 3 + 3], [10, 20, 30]);
        assert_eq!(image.pixel(1, 2), &[10, 20, 30]);
    }

    #[test]
    fn from_raw_checks_the_length() {
        let err = Image::from_raw(2, 2, 3, vec![0; 11]).unwrap_err();
        assert!(err.to_string().contains("expected 12 bytes"), "{err}");
    }

    #[test]
    fn png_round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let data: Vec<u8> = (0..5 * 7 * 3).map(|i| (i * 37 % 256) as u8).collect();
        let image = Image::from_raw(5, 7, 3, data).unwrap();
        let path = dir.path().join("frame.png");
        image.save_png(&path).unwrap();
        assert_eq!(Image::load_png(&path).unwrap(), image);
    }
}
