//! A camera frame as vision reads it: the pixels of one `camera/*` sample and the header's
//! geometry, checked once ([`Frame::new`]) so that the detectors index without bounds surprises.

use crate::VisionError;
use msgs::{FrameHeader, pixel_format};

/// A checked view of one frame's pixels.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Width `[px]`.
    pub width: usize,
    /// Height `[px]`.
    pub height: usize,
    /// Bytes per row `[B]`.
    pub stride: usize,
    /// Bytes per pixel: 1 (mono8) or 3 (rgb8) `[B]`.
    pub bpp: usize,
    /// The pixels, rows top to bottom, `stride` bytes apart.
    pub pixels: &'a [u8],
}

impl<'a> Frame<'a> {
    /// A view of `pixels` as described by `header`; an error (never a panic) when the header is
    /// inconsistent with itself, with `pixels` or with what the caller expects
    /// (`expect_format`, `expect_size` `(width, height)` `[px]`).
    pub fn new(
        header: &FrameHeader,
        pixels: &'a [u8],
        expect_format: u32,
        expect_size: (u32, u32),
    ) -> Result<Frame<'a>, VisionError> {
        let bpp = match header.pixel_format {
            pixel_format::MONO8 => 1,
            pixel_format::RGB8 => 3,
            f => {
                return Err(VisionError::Format {
                    found: f,
                    expected: expect_format,
                });
            }
        };
        if header.pixel_format != expect_format {
            return Err(VisionError::Format {
                found: header.pixel_format,
                expected: expect_format,
            });
        }
        if (header.width, header.height) != expect_size {
            return Err(VisionError::Size {
                found: (header.width, header.height),
                expected: expect_size,
            });
        }
        let (w, h, s) = (
            header.width as usize,
            header.height as usize,
            header.stride as usize,
        );
        if w == 0 || h == 0 || s < w * bpp {
            return Err(VisionError::Stride {
                stride: header.stride,
                width: header.width,
                bpp,
            });
        }
        let need = s * (h - 1) + w * bpp;
        if pixels.len() < need {
            return Err(VisionError::Truncated {
                found: pixels.len(),
                expected: need,
            });
        }
        Ok(Frame {
            width: w,
            height: h,
            stride: s,
            bpp,
            pixels,
        })
    }

    /// A tightly packed frame (`stride = width × bpp`) without a header (tests, benches).
    pub fn packed(
        width: usize,
        height: usize,
        bpp: usize,
        pixels: &'a [u8],
    ) -> Result<Frame<'a>, VisionError> {
        if width == 0 || height == 0 || !(bpp == 1 || bpp == 3) {
            return Err(VisionError::Stride {
                stride: (width * bpp) as u32,
                width: width as u32,
                bpp,
            });
        }
        if pixels.len() < width * height * bpp {
            return Err(VisionError::Truncated {
                found: pixels.len(),
                expected: width * height * bpp,
            });
        }
        Ok(Frame {
            width,
            height,
            stride: width * bpp,
            bpp,
            pixels,
        })
    }

    /// Row `y` (`width × bpp` bytes).
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        &self.pixels[y * self.stride..y * self.stride + self.width * self.bpp]
    }
}
