//! Pixel formats on the wire and their conversion into the topics' formats (`mono8`, `rgb8`,
//! rows packed), written straight into the destination (the loaned shared-memory slice).
//!
//! Conventions: Bayer mosaics are demosaiced bilinearly (the 3 × 3 neighbours of each colour,
//! mirrored at the borders so the mosaic's parity holds); YUV 4:2:2 is BT.601 with limited
//! range (Y 16–235, the V4L2 default for webcams), integer arithmetic; grey from colour is
//! BT.601 luma, `(77 R + 150 G + 29 B + 128) >> 8`; 16-bit grey keeps its high byte.

use thiserror::Error;

/// A colour filter array's layout, named by its top-left 2 × 2 block (row by row).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cfa {
    /// R G / G B.
    Rggb,
    /// G B / R G.
    Gbrg,
    /// G R / B G.
    Grbg,
    /// B G / G R.
    Bggr,
}

impl Cfa {
    /// The channel (0 R, 1 G, 2 B) sampled at pixel `(x, y)`.
    #[inline]
    pub fn channel(self, x: usize, y: usize) -> usize {
        let (ox, oy) = (x & 1, y & 1);
        match (self, ox, oy) {
            (Cfa::Rggb, 0, 0) | (Cfa::Gbrg, 0, 1) | (Cfa::Grbg, 1, 0) | (Cfa::Bggr, 1, 1) => 0,
            (Cfa::Rggb, 1, 1) | (Cfa::Gbrg, 1, 0) | (Cfa::Grbg, 0, 1) | (Cfa::Bggr, 0, 0) => 2,
            _ => 1,
        }
    }
}

/// A pixel format a camera delivers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceFormat {
    /// 8-bit grey.
    Mono8,
    /// 16-bit grey, little-endian.
    Mono16,
    /// 8-bit R, G, B.
    Rgb8,
    /// 8-bit B, G, R.
    Bgr8,
    /// 8-bit Bayer mosaic.
    Bayer(Cfa),
    /// YUV 4:2:2, Y0 U Y1 V.
    Yuyv,
    /// YUV 4:2:2, U Y0 V Y1.
    Uyvy,
}

/// Every format, for error messages and listings.
pub const ALL_FORMATS: [SourceFormat; 10] = [
    SourceFormat::Mono8,
    SourceFormat::Mono16,
    SourceFormat::Rgb8,
    SourceFormat::Bgr8,
    SourceFormat::Bayer(Cfa::Rggb),
    SourceFormat::Bayer(Cfa::Gbrg),
    SourceFormat::Bayer(Cfa::Grbg),
    SourceFormat::Bayer(Cfa::Bggr),
    SourceFormat::Yuyv,
    SourceFormat::Uyvy,
];

impl SourceFormat {
    /// The GenICam PFNC name (`Mono8`, `BayerRG8`, `YUV422_8`, ...).
    pub fn genicam(self) -> &'static str {
        match self {
            SourceFormat::Mono8 => "Mono8",
            SourceFormat::Mono16 => "Mono16",
            SourceFormat::Rgb8 => "RGB8",
            SourceFormat::Bgr8 => "BGR8",
            SourceFormat::Bayer(Cfa::Rggb) => "BayerRG8",
            SourceFormat::Bayer(Cfa::Gbrg) => "BayerGB8",
            SourceFormat::Bayer(Cfa::Grbg) => "BayerGR8",
            SourceFormat::Bayer(Cfa::Bggr) => "BayerBG8",
            SourceFormat::Yuyv => "YUV422_8",
            SourceFormat::Uyvy => "YUV422_8_UYVY",
        }
    }

    /// Parses a GenICam name, with the pre-PFNC aliases cameras still report (`RGB8Packed`,
    /// `YUV422Packed` = UYVY, `YUV422_YUYV_Packed`).
    pub fn from_genicam(name: &str) -> Option<SourceFormat> {
        Some(match name {
            "RGB8Packed" => SourceFormat::Rgb8,
            "BGR8Packed" => SourceFormat::Bgr8,
            "YUV422Packed" => SourceFormat::Uyvy,
            "YUV422_YUYV_Packed" => SourceFormat::Yuyv,
            _ => return ALL_FORMATS.into_iter().find(|f| f.genicam() == name),
        })
    }

    /// The V4L2 fourcc (`GREY`, `Y16 `, `RGB3`, `BGR3`, `RGGB`, `GBRG`, `GRBG`, `BGGR`, `YUYV`,
    /// `UYVY`).
    pub fn fourcc(self) -> [u8; 4] {
        *match self {
            SourceFormat::Mono8 => b"GREY",
            SourceFormat::Mono16 => b"Y16 ",
            SourceFormat::Rgb8 => b"RGB3",
            SourceFormat::Bgr8 => b"BGR3",
            SourceFormat::Bayer(Cfa::Rggb) => b"RGGB",
            SourceFormat::Bayer(Cfa::Gbrg) => b"GBRG",
            SourceFormat::Bayer(Cfa::Grbg) => b"GRBG",
            SourceFormat::Bayer(Cfa::Bggr) => b"BGGR",
            SourceFormat::Yuyv => b"YUYV",
            SourceFormat::Uyvy => b"UYVY",
        }
    }

    /// Parses a V4L2 fourcc.
    pub fn from_fourcc(code: &[u8; 4]) -> Option<SourceFormat> {
        ALL_FORMATS.into_iter().find(|f| &f.fourcc() == code)
    }

    /// Bytes of one packed row of `width` pixels `[B]`.
    pub fn row_bytes(self, width: usize) -> usize {
        width
            * match self {
                SourceFormat::Mono8 | SourceFormat::Bayer(_) => 1,
                SourceFormat::Mono16 | SourceFormat::Yuyv | SourceFormat::Uyvy => 2,
                SourceFormat::Rgb8 | SourceFormat::Bgr8 => 3,
            }
    }
}

/// A frame as the driver delivers it.
#[derive(Debug, Clone, Copy)]
pub struct RawImage<'a> {
    /// The bytes, row after row.
    pub data: &'a [u8],
    /// Width `[px]`.
    pub width: usize,
    /// Height `[px]`.
    pub height: usize,
    /// Bytes from one row's start to the next's `[B]` (≥ the packed row).
    pub stride: usize,
    /// Format.
    pub format: SourceFormat,
}

/// A frame that cannot be converted.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FormatError {
    /// Fewer bytes than the size and stride need.
    #[error(
        "{format:?} {width}x{height} with stride {stride} needs {need} bytes, the frame has {have}"
    )]
    Short {
        /// Format.
        format: SourceFormat,
        /// Width `[px]`.
        width: usize,
        /// Height `[px]`.
        height: usize,
        /// Stride `[B]`.
        stride: usize,
        /// Bytes needed.
        need: usize,
        /// Bytes present.
        have: usize,
    },
    /// A stride shorter than a packed row.
    #[error("stride {stride} is less than a row of {width} {format:?} pixels ({row} bytes)")]
    Stride {
        /// Format.
        format: SourceFormat,
        /// Width `[px]`.
        width: usize,
        /// Stride `[B]`.
        stride: usize,
        /// A packed row `[B]`.
        row: usize,
    },
    /// YUV 4:2:2 needs an even width; a mosaic at least 2 × 2.
    #[error("{format:?} cannot be {width}x{height}")]
    Size {
        /// Format.
        format: SourceFormat,
        /// Width `[px]`.
        width: usize,
        /// Height `[px]`.
        height: usize,
    },
    /// The frame's size is not the topic's.
    #[error("the frame is {width}x{height}, the topic's is {want_width}x{want_height}")]
    Mismatch {
        /// Frame width `[px]`.
        width: usize,
        /// Frame height `[px]`.
        height: usize,
        /// Topic width `[px]`.
        want_width: usize,
        /// Topic height `[px]`.
        want_height: usize,
    },
    /// The destination is not `mono8` or `rgb8`.
    #[error("destination pixel format {0} is neither mono8 (1) nor rgb8 (2)")]
    Destination(u32),
}

impl RawImage<'_> {
    /// Checks the buffer holds the frame its size, stride and format describe.
    pub fn check(&self) -> Result<(), FormatError> {
        let row = self.format.row_bytes(self.width);
        if self.stride < row {
            return Err(FormatError::Stride {
                format: self.format,
                width: self.width,
                stride: self.stride,
                row,
            });
        }
        let bad_size = self.width == 0
            || self.height == 0
            || (matches!(self.format, SourceFormat::Yuyv | SourceFormat::Uyvy)
                && !self.width.is_multiple_of(2))
            || (matches!(self.format, SourceFormat::Bayer(_))
                && (self.width < 2 || self.height < 2));
        if bad_size {
            return Err(FormatError::Size {
                format: self.format,
                width: self.width,
                height: self.height,
            });
        }
        let need = self.stride * (self.height - 1) + row;
        if self.data.len() < need {
            return Err(FormatError::Short {
                format: self.format,
                width: self.width,
                height: self.height,
                stride: self.stride,
                need,
                have: self.data.len(),
            });
        }
        Ok(())
    }

    fn row(&self, y: usize) -> &[u8] {
        let start = y * self.stride;
        &self.data[start..start + self.format.row_bytes(self.width)]
    }
}

/// Bytes per pixel of a destination format (`msgs::pixel_format`).
pub fn destination_bpp(pixel_format: u32) -> Result<usize, FormatError> {
    match pixel_format {
        msgs::pixel_format::MONO8 => Ok(1),
        msgs::pixel_format::RGB8 => Ok(3),
        other => Err(FormatError::Destination(other)),
    }
}

/// BT.601 luma of an RGB pixel.
#[inline]
pub fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((77 * r as u32 + 150 * g as u32 + 29 * b as u32 + 128) >> 8) as u8
}

#[inline]
fn clip(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// BT.601 limited-range YUV to RGB, integer.
#[inline]
pub fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = 298 * (y as i32 - 16);
    let d = u as i32 - 128;
    let e = v as i32 - 128;
    [
        clip((c + 409 * e + 128) >> 8),
        clip((c - 100 * d - 208 * e + 128) >> 8),
        clip((c + 516 * d + 128) >> 8),
    ]
}

/// Limited-range Y to full-range grey.
#[inline]
fn yuv_grey(y: u8) -> u8 {
    clip((298 * (y as i32 - 16) + 128) >> 8)
}

/// Converts `src` into `dst`, a packed `width × height` frame of `dst_format`
/// (`msgs::pixel_format::MONO8` or `RGB8`). Checks `src` first ([`RawImage::check`]) and
/// the destination's size; writes nothing on an error.
pub fn convert(src: &RawImage<'_>, dst_format: u32, dst: &mut [u8]) -> Result<(), FormatError> {
    src.check()?;
    let bpp = destination_bpp(dst_format)?;
    let (w, h) = (src.width, src.height);
    if dst.len() != w * h * bpp {
        return Err(FormatError::Mismatch {
            width: w,
            height: h,
            want_width: dst.len() / bpp / h.max(1),
            want_height: h,
        });
    }
    let mono = bpp == 1;
    if let SourceFormat::Bayer(cfa) = src.format {
        demosaic(src, cfa, mono, dst);
        return Ok(());
    }
    for y in 0..h {
        let s = src.row(y);
        let d = &mut dst[y * w * bpp..(y + 1) * w * bpp];
        match (src.format, mono) {
            (SourceFormat::Mono8, true) => d.copy_from_slice(s),
            (SourceFormat::Mono8, false) => {
                for (o, &v) in d.chunks_exact_mut(3).zip(s) {
                    o.fill(v);
                }
            }
            (SourceFormat::Mono16, true) => {
                for (o, p) in d.iter_mut().zip(s.chunks_exact(2)) {
                    *o = p[1];
                }
            }
            (SourceFormat::Mono16, false) => {
                for (o, p) in d.chunks_exact_mut(3).zip(s.chunks_exact(2)) {
                    o.fill(p[1]);
                }
            }
            (SourceFormat::Rgb8, false) => d.copy_from_slice(s),
            (SourceFormat::Bgr8, false) => {
                for (o, p) in d.chunks_exact_mut(3).zip(s.chunks_exact(3)) {
                    o.copy_from_slice(&[p[2], p[1], p[0]]);
                }
            }
            (SourceFormat::Rgb8, true) => {
                for (o, p) in d.iter_mut().zip(s.chunks_exact(3)) {
                    *o = luma(p[0], p[1], p[2]);
                }
            }
            (SourceFormat::Bgr8, true) => {
                for (o, p) in d.iter_mut().zip(s.chunks_exact(3)) {
                    *o = luma(p[2], p[1], p[0]);
                }
            }
            (SourceFormat::Yuyv | SourceFormat::Uyvy, _) => {
                // Byte offsets of Y0, U, Y1, V in a 4-byte macropixel.
                let (y0, u, y1, v) = if src.format == SourceFormat::Yuyv {
                    (0, 1, 2, 3)
                } else {
                    (1, 0, 3, 2)
                };
                if mono {
                    for (o, p) in d.chunks_exact_mut(2).zip(s.chunks_exact(4)) {
                        o[0] = yuv_grey(p[y0]);
                        o[1] = yuv_grey(p[y1]);
                    }
                } else {
                    for (o, p) in d.chunks_exact_mut(6).zip(s.chunks_exact(4)) {
                        o[..3].copy_from_slice(&yuv_to_rgb(p[y0], p[u], p[v]));
                        o[3..].copy_from_slice(&yuv_to_rgb(p[y1], p[u], p[v]));
                    }
                }
            }
            (SourceFormat::Bayer(_), _) => unreachable!("handled above"),
        }
    }
    Ok(())
}

/// Reflects an index into `0..n` without repeating the edge (−1 → 1, n → n − 2), which keeps
/// the mosaic's parity.
#[inline]
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let r = if i < 0 {
        -i
    } else if i >= n {
        2 * n - 2 - i
    } else {
        i
    };
    r.clamp(0, n - 1) as usize
}

/// Bilinear demosaic: each missing channel is the mean of the 3 × 3 neighbours that sample it.
fn demosaic(src: &RawImage<'_>, cfa: Cfa, mono: bool, dst: &mut [u8]) {
    let (w, h) = (src.width, src.height);
    let px = |x: usize, y: usize| src.data[y * src.stride + x] as u32;
    let mut write = |x: usize, y: usize, rgb: [u32; 3]| {
        let rgb = rgb.map(|c| c.min(255) as u8);
        if mono {
            dst[y * w + x] = luma(rgb[0], rgb[1], rgb[2]);
        } else {
            dst[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&rgb);
        }
    };
    // The neighbour pattern at each of the four parities, per channel: (dx, dy) lists.
    let mut plan: [[Vec<(isize, isize)>; 3]; 4] = Default::default();
    for (p, slot) in plan.iter_mut().enumerate() {
        let (px0, py0) = (p & 1, p >> 1);
        let own = cfa.channel(px0 + 2, py0 + 2);
        for dy in -1..=1isize {
            for dx in -1..=1isize {
                let c = cfa.channel(
                    (px0 as isize + 2 + dx) as usize,
                    (py0 as isize + 2 + dy) as usize,
                );
                if (dx, dy) == (0, 0) {
                    slot[own] = vec![(0, 0)];
                } else if c != own {
                    slot[c].push((dx, dy));
                }
            }
        }
    }
    let mean = |x: usize, y: usize, offs: &[(isize, isize)], interior: bool| -> u32 {
        let n = offs.len() as u32;
        let mut s = 0;
        for &(dx, dy) in offs {
            let (xx, yy) = if interior {
                ((x as isize + dx) as usize, (y as isize + dy) as usize)
            } else {
                (reflect(x as isize + dx, w), reflect(y as isize + dy, h))
            };
            s += px(xx, yy);
        }
        (s + n / 2) / n
    };
    // The site kinds at the four parities, for the interior's fixed formulas: 0 R, 2 B, and a
    // green site whose horizontal neighbours are red (1) or blue (3).
    let kind: [u8; 4] = core::array::from_fn(|p| {
        let (x, y) = (2 + (p & 1), 2 + (p >> 1));
        match cfa.channel(x, y) {
            1 if cfa.channel(x + 1, y) == 0 => 1,
            1 => 3,
            c => c as u8,
        }
    });
    for y in 1..h.saturating_sub(1) {
        let (up, row, down) = (
            &src.data[(y - 1) * src.stride..(y - 1) * src.stride + w],
            &src.data[y * src.stride..y * src.stride + w],
            &src.data[(y + 1) * src.stride..(y + 1) * src.stride + w],
        );
        let k = [kind[(y & 1) << 1], kind[((y & 1) << 1) | 1]];
        for x in 1..w - 1 {
            let c = row[x] as u32;
            let h2 = (row[x - 1] as u32 + row[x + 1] as u32 + 1) >> 1;
            let v2 = (up[x] as u32 + down[x] as u32 + 1) >> 1;
            let rgb = match k[x & 1] {
                0 | 2 => {
                    let cross =
                        (row[x - 1] as u32 + row[x + 1] as u32 + up[x] as u32 + down[x] as u32 + 2)
                            >> 2;
                    let diag = (up[x - 1] as u32
                        + up[x + 1] as u32
                        + down[x - 1] as u32
                        + down[x + 1] as u32
                        + 2)
                        >> 2;
                    if k[x & 1] == 0 {
                        [c, cross, diag]
                    } else {
                        [diag, cross, c]
                    }
                }
                1 => [h2, c, v2],
                _ => [v2, c, h2],
            };
            write(x, y, rgb);
        }
    }
    for y in 0..h {
        let edge_row = y == 0 || y + 1 == h;
        for x in 0..w {
            let interior = !edge_row && x > 0 && x + 1 < w;
            if interior {
                continue;
            }
            let p = &plan[(x & 1) | ((y & 1) << 1)];
            write(
                x,
                y,
                [
                    mean(x, y, &p[0], interior),
                    mean(x, y, &p[1], interior),
                    mean(x, y, &p[2], interior),
                ],
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(data: &[u8], w: usize, h: usize, format: SourceFormat) -> RawImage<'_> {
        RawImage {
            data,
            width: w,
            height: h,
            stride: format.row_bytes(w),
            format,
        }
    }

    #[test]
    fn names_round_trip_and_aliases_parse() {
        for f in ALL_FORMATS {
            assert_eq!(SourceFormat::from_genicam(f.genicam()), Some(f));
            assert_eq!(SourceFormat::from_fourcc(&f.fourcc()), Some(f));
        }
        assert_eq!(
            SourceFormat::from_genicam("RGB8Packed"),
            Some(SourceFormat::Rgb8)
        );
        assert_eq!(
            SourceFormat::from_genicam("YUV422Packed"),
            Some(SourceFormat::Uyvy)
        );
        assert_eq!(SourceFormat::from_genicam("Mono12"), None);
        assert_eq!(SourceFormat::from_fourcc(b"MJPG"), None);
    }

    #[test]
    fn yuv_matches_the_bt601_formula() {
        // The reference: BT.601 limited range in f64 (ITU-R BT.601-7, table 3).
        for y in (0..=255).step_by(5) {
            for u in (0..=255).step_by(15) {
                for v in (0..=255).step_by(15) {
                    let (yf, uf, vf) = (y as f64 - 16.0, u as f64 - 128.0, v as f64 - 128.0);
                    let k = 255.0 / 219.0;
                    let kc = 255.0 / 224.0;
                    let r = k * yf + kc * 1.402 * vf;
                    let g =
                        k * yf - kc * 1.772 * 0.114 / 0.587 * uf - kc * 1.402 * 0.299 / 0.587 * vf;
                    let b = k * yf + kc * 1.772 * uf;
                    let want = [r, g, b].map(|c| c.round().clamp(0.0, 255.0));
                    let got = yuv_to_rgb(y as u8, u as u8, v as u8);
                    for c in 0..3 {
                        assert!(
                            (got[c] as f64 - want[c]).abs() <= 1.0,
                            "y {y} u {u} v {v}: {got:?} vs {want:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn yuyv_and_uyvy_decode_to_the_same_pixels() {
        let yuyv = [81u8, 90, 145, 240, 41, 240, 210, 110];
        let uyvy = [90u8, 81, 240, 145, 240, 41, 110, 210];
        let mut a = [0u8; 12];
        let mut b = [0u8; 12];
        convert(
            &img(&yuyv, 4, 1, SourceFormat::Yuyv),
            msgs::pixel_format::RGB8,
            &mut a,
        )
        .unwrap();
        convert(
            &img(&uyvy, 4, 1, SourceFormat::Uyvy),
            msgs::pixel_format::RGB8,
            &mut b,
        )
        .unwrap();
        assert_eq!(a, b);
        assert_eq!(&a[..3], &yuv_to_rgb(81, 90, 240));
        assert_eq!(&a[3..6], &yuv_to_rgb(145, 90, 240));
        let mut g = [0u8; 4];
        convert(
            &img(&yuyv, 4, 1, SourceFormat::Yuyv),
            msgs::pixel_format::MONO8,
            &mut g,
        )
        .unwrap();
        assert_eq!(
            g,
            [yuv_grey(81), yuv_grey(145), yuv_grey(41), yuv_grey(210)]
        );
        assert_eq!((yuv_grey(16), yuv_grey(235)), (0, 255));
    }

    /// A mosaic sampled from an RGB image.
    fn mosaic(rgb: &dyn Fn(usize, usize) -> [u8; 3], w: usize, h: usize, cfa: Cfa) -> Vec<u8> {
        let mut m = vec![0; w * h];
        for y in 0..h {
            for x in 0..w {
                m[y * w + x] = rgb(x, y)[cfa.channel(x, y)];
            }
        }
        m
    }

    #[test]
    fn demosaic_is_exact_on_flat_colour_and_on_linear_ramps() {
        for cfa in [Cfa::Rggb, Cfa::Gbrg, Cfa::Grbg, Cfa::Bggr] {
            let (w, h) = (12, 8);
            let flat = |_: usize, _: usize| [200u8, 90, 30];
            let m = mosaic(&flat, w, h, cfa);
            let mut out = vec![0; w * h * 3];
            convert(
                &img(&m, w, h, SourceFormat::Bayer(cfa)),
                msgs::pixel_format::RGB8,
                &mut out,
            )
            .unwrap();
            assert!(out.chunks(3).all(|p| p == [200, 90, 30]), "{cfa:?}");
            // Bilinear interpolation reproduces a plane exactly away from the borders.
            let ramp = |x: usize, y: usize| {
                [
                    (10 + 6 * x + 4 * y) as u8,
                    (20 + 2 * x + 8 * y) as u8,
                    (100 + 3 * x) as u8,
                ]
            };
            let m = mosaic(&ramp, w, h, cfa);
            convert(
                &img(&m, w, h, SourceFormat::Bayer(cfa)),
                msgs::pixel_format::RGB8,
                &mut out,
            )
            .unwrap();
            for y in 1..h - 1 {
                for x in 1..w - 1 {
                    let want = ramp(x, y);
                    let got = &out[(y * w + x) * 3..(y * w + x) * 3 + 3];
                    for c in 0..3 {
                        assert!(
                            (got[c] as i32 - want[c] as i32).abs() <= 1,
                            "{cfa:?} ({x}, {y}): {got:?} vs {want:?}"
                        );
                    }
                }
            }
            // Grey is the luma of the demosaiced colour.
            let mut grey = vec![0; w * h];
            convert(
                &img(&m, w, h, SourceFormat::Bayer(cfa)),
                msgs::pixel_format::MONO8,
                &mut grey,
            )
            .unwrap();
            for (g, p) in grey.iter().zip(out.chunks(3)) {
                assert_eq!(*g, luma(p[0], p[1], p[2]));
            }
        }
    }

    #[test]
    fn packed_formats_convert_and_strides_are_honoured() {
        // 3x2 RGB with 2 padding bytes a row.
        let rgb = [
            10u8, 20, 30, 40, 50, 60, 70, 80, 90, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 0, 0,
        ];
        let src = RawImage {
            data: &rgb,
            width: 3,
            height: 2,
            stride: 11,
            format: SourceFormat::Rgb8,
        };
        let mut out = [0u8; 18];
        convert(&src, msgs::pixel_format::RGB8, &mut out).unwrap();
        assert_eq!(
            out,
            [
                10, 20, 30, 40, 50, 60, 70, 80, 90, 1, 2, 3, 4, 5, 6, 7, 8, 9
            ]
        );
        let mut grey = [0u8; 6];
        convert(&src, msgs::pixel_format::MONO8, &mut grey).unwrap();
        assert_eq!(grey[0], luma(10, 20, 30));
        let bgr = [30u8, 20, 10];
        let mut o = [0u8; 3];
        convert(
            &img(&bgr, 1, 1, SourceFormat::Bgr8),
            msgs::pixel_format::RGB8,
            &mut o,
        )
        .unwrap();
        assert_eq!(o, [10, 20, 30]);
        assert_eq!(luma(255, 255, 255), 255);
        let m16 = [0x34u8, 0x12, 0xff, 0xab];
        let mut g = [0u8; 2];
        convert(
            &img(&m16, 2, 1, SourceFormat::Mono16),
            msgs::pixel_format::MONO8,
            &mut g,
        )
        .unwrap();
        assert_eq!(g, [0x12, 0xab]);
        let mut c = [0u8; 6];
        convert(
            &img(&[7, 9], 2, 1, SourceFormat::Mono8),
            msgs::pixel_format::RGB8,
            &mut c,
        )
        .unwrap();
        assert_eq!(c, [7, 7, 7, 9, 9, 9]);
    }

    #[test]
    fn bad_frames_are_errors_and_write_nothing() {
        let mut out = [0xeeu8; 4];
        let short = [1u8, 2, 3];
        let e = convert(
            &img(&short, 2, 2, SourceFormat::Mono8),
            msgs::pixel_format::MONO8,
            &mut out,
        )
        .unwrap_err();
        assert!(
            matches!(
                e,
                FormatError::Short {
                    need: 4,
                    have: 3,
                    ..
                }
            ),
            "{e}"
        );
        let e = convert(
            &RawImage {
                data: &[0; 8],
                width: 2,
                height: 2,
                stride: 1,
                format: SourceFormat::Mono8,
            },
            msgs::pixel_format::MONO8,
            &mut out,
        )
        .unwrap_err();
        assert!(matches!(e, FormatError::Stride { .. }), "{e}");
        let e = convert(
            &img(&[0; 6], 3, 1, SourceFormat::Yuyv),
            msgs::pixel_format::MONO8,
            &mut out,
        )
        .unwrap_err();
        assert!(matches!(e, FormatError::Size { .. }), "{e}");
        let e = convert(&img(&[0; 4], 2, 2, SourceFormat::Mono8), 9, &mut out).unwrap_err();
        assert_eq!(e, FormatError::Destination(9));
        let e = convert(
            &img(&[0; 4], 2, 2, SourceFormat::Mono8),
            msgs::pixel_format::RGB8,
            &mut out,
        )
        .unwrap_err();
        assert!(matches!(e, FormatError::Mismatch { .. }), "{e}");
        assert_eq!(out, [0xee; 4]);
    }
}
