//! The few EXIF tags a focal-length prior needs, read from a JPEG's APP1 segment by a small TIFF parser
//! (IFD0 and the Exif IFD only; every offset is bounds-checked, and anything malformed reads as "absent").
//!
//! The focal length in pixels follows COLMAP (`Bitmap::ExifFocalLength`), in its order:
//! 1. `FocalLengthIn35mmFilm`: the 35 mm equivalent scales by the diagonals (CIPA), so
//!    `f_px = f35 / 43.27 · √(w² + h²)` (43.27 mm is the 36 x 24 mm frame's diagonal);
//! 2. `FocalLength` with `FocalPlaneXResolution` and `FocalPlaneResolutionUnit` (inch, cm, mm or µm):
//!    `f_px = f_mm · pixels per mm`;
//! 3. `FocalLength` with a sensor width the caller knows: `f_px = f_mm / sensor_width_mm · max(w, h)`.
//!    (COLMAP looks the sensor width up in its camera database by make and model; Cairn has no such
//!    database, so this case needs the width given.)
//!
//! Unlike COLMAP, a result is kept only when `f_px / max(w, h)` lies in [`PLAUSIBLE_FOCAL_RATIO`]
//! (horizontal fields of view of about 11° to 127°): resized photos often keep the original's
//! `FocalPlaneXResolution` (Balbianello's 640 px Canon images give 3767 px, 5.9 · max(w, h), for an 18 mm
//! lens whose true value is about 510 px), and a wrong prior marked as known would make verification
//! estimate E with the wrong intrinsics.

use std::path::Path;

/// The focal-length tags of one image (each `None` when absent or unusable).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExifFocal {
    pub make: Option<String>,
    pub model: Option<String>,
    /// `FocalLength`, millimetres.
    pub focal_mm: Option<f64>,
    /// `FocalLengthIn35mmFilm`, millimetres.
    pub focal_35mm: Option<f64>,
    /// `FocalPlaneXResolution`, pixels per [`Self::focal_plane_unit_mm`].
    pub focal_plane_x_res: Option<f64>,
    /// `FocalPlaneResolutionUnit` in millimetres (2: inch, 3: cm, 4: mm, 5: µm).
    pub focal_plane_unit_mm: Option<f64>,
    /// `PixelXDimension`: the width the focal-plane resolution refers to.
    pub pixel_x_dimension: Option<f64>,
}

/// Accepted range of `focal_px / max(width, height)`.
pub const PLAUSIBLE_FOCAL_RATIO: std::ops::RangeInclusive<f64> = 0.25..=5.0;

impl ExifFocal {
    /// The focal length in pixels of a `width x height` image, when the tags give one (module docs).
    pub fn focal_px(
        &self,
        width: usize,
        height: usize,
        sensor_width_mm: Option<f64>,
    ) -> Option<f64> {
        let (w, h) = (width as f64, height as f64);
        self.focal_px_unchecked(w, h, sensor_width_mm)
            .filter(|f| PLAUSIBLE_FOCAL_RATIO.contains(&(f / w.max(h))))
    }

    fn focal_px_unchecked(&self, w: f64, h: f64, sensor_width_mm: Option<f64>) -> Option<f64> {
        let positive = |v: Option<f64>| v.filter(|v| v.is_finite() && *v > 0.0);
        if let Some(f35) = positive(self.focal_35mm) {
            return Some(f35 / 43.27 * (w * w + h * h).sqrt());
        }
        let f_mm = positive(self.focal_mm)?;
        if let (Some(res), Some(unit)) = (
            positive(self.focal_plane_x_res),
            positive(self.focal_plane_unit_mm),
        ) {
            return Some(f_mm * res / unit);
        }
        positive(sensor_width_mm).map(|sw| f_mm / sw * w.max(h))
    }
}

/// The focal-length tags of a JPEG file; `None` for other files, files without EXIF, and unreadable ones.
pub fn read_exif_focal(path: &Path) -> Option<ExifFocal> {
    let bytes = std::fs::read(path).ok()?;
    parse_jpeg_exif(&bytes)
}

/// The focal-length tags of JPEG bytes (see [`read_exif_focal`]).
pub fn parse_jpeg_exif(jpeg: &[u8]) -> Option<ExifFocal> {
    if jpeg.get(..2)? != [0xFF, 0xD8] {
        return None;
    }
    let mut at = 2;
    loop {
        // Markers may be preceded by fill bytes 0xFF.
        while *jpeg.get(at)? == 0xFF && *jpeg.get(at + 1)? == 0xFF {
            at += 1;
        }
        if *jpeg.get(at)? != 0xFF {
            return None;
        }
        let marker = *jpeg.get(at + 1)?;
        // Start of scan or end of image: the metadata segments all come before.
        if marker == 0xDA || marker == 0xD9 {
            return None;
        }
        let len = u16::from_be_bytes([*jpeg.get(at + 2)?, *jpeg.get(at + 3)?]) as usize;
        if len < 2 {
            return None;
        }
        let seg = jpeg.get(at + 4..at + 2 + len)?;
        if marker == 0xE1 && seg.starts_with(b"Exif\0\0") {
            return parse_tiff(&seg[6..]);
        }
        at += 2 + len;
    }
}

#[derive(Clone, Copy)]
struct Tiff<'a> {
    data: &'a [u8],
    little: bool,
}

impl<'a> Tiff<'a> {
    fn u16(&self, at: usize) -> Option<u16> {
        let b = self.data.get(at..at + 2)?;
        Some(if self.little {
            u16::from_le_bytes([b[0], b[1]])
        } else {
            u16::from_be_bytes([b[0], b[1]])
        })
    }
    fn u32(&self, at: usize) -> Option<u32> {
        let b = self.data.get(at..at + 4)?;
        let b = [b[0], b[1], b[2], b[3]];
        Some(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    /// The entries of the IFD at `offset`: (tag, type, count, where the value is).
    fn ifd(&self, offset: usize) -> Vec<Entry> {
        let Some(n) = self.u16(offset) else {
            return Vec::new();
        };
        (0..n as usize)
            .map_while(|k| {
                let e = offset + 2 + 12 * k;
                let (tag, typ, count) = (self.u16(e)?, self.u16(e + 2)?, self.u32(e + 4)? as usize);
                let size = type_size(typ)?.checked_mul(count)?;
                let value_at = if size <= 4 {
                    e + 8
                } else {
                    self.u32(e + 8)? as usize
                };
                Some(Entry {
                    tag,
                    typ,
                    count,
                    value_at,
                    size,
                })
            })
            .collect()
    }

    fn number(&self, e: &Entry) -> Option<f64> {
        if e.count == 0 {
            return None;
        }
        let at = e.value_at;
        match e.typ {
            1 => self.data.get(at).map(|&v| v as f64),
            3 => self.u16(at).map(f64::from),
            4 => self.u32(at).map(f64::from),
            9 => self.u32(at).map(|v| v as i32 as f64),
            5 | 10 => {
                let (n, d) = (self.u32(at)?, self.u32(at + 4)?);
                let (n, d) = if e.typ == 10 {
                    (n as i32 as f64, d as i32 as f64)
                } else {
                    (n as f64, d as f64)
                };
                (d != 0.0).then(|| n / d)
            }
            _ => None,
        }
    }

    fn ascii(&self, e: &Entry) -> Option<String> {
        if e.typ != 2 {
            return None;
        }
        let raw = self.data.get(e.value_at..e.value_at + e.size)?;
        let s = String::from_utf8_lossy(raw.split(|&b| b == 0).next().unwrap_or(raw));
        let s = s.trim();
        (!s.is_empty()).then(|| s.to_string())
    }
}

struct Entry {
    tag: u16,
    typ: u16,
    count: usize,
    value_at: usize,
    size: usize,
}

fn type_size(typ: u16) -> Option<usize> {
    Some(match typ {
        1 | 2 | 6 | 7 => 1,
        3 | 8 => 2,
        4 | 9 | 11 => 4,
        5 | 10 | 12 => 8,
        _ => return None,
    })
}

const MAKE: u16 = 0x010F;
const MODEL: u16 = 0x0110;
const EXIF_IFD: u16 = 0x8769;
const FOCAL_LENGTH: u16 = 0x920A;
const FOCAL_35MM: u16 = 0xA405;
const FOCAL_PLANE_X_RES: u16 = 0xA20E;
const FOCAL_PLANE_UNIT: u16 = 0xA210;
const PIXEL_X_DIMENSION: u16 = 0xA002;

/// The focal-length tags of a TIFF structure (the body of an `Exif\0\0` APP1 segment).
pub fn parse_tiff(data: &[u8]) -> Option<ExifFocal> {
    let little = match data.get(..2)? {
        b"II" => true,
        b"MM" => false,
        _ => return None,
    };
    let t = Tiff { data, little };
    if t.u16(2)? != 42 {
        return None;
    }
    let ifd0 = t.ifd(t.u32(4)? as usize);
    let mut out = ExifFocal::default();
    let mut exif_at = None;
    for e in &ifd0 {
        match e.tag {
            MAKE => out.make = t.ascii(e),
            MODEL => out.model = t.ascii(e),
            EXIF_IFD => exif_at = t.number(e).map(|v| v as usize),
            _ => {}
        }
    }
    for e in exif_at.map(|at| t.ifd(at)).unwrap_or_default() {
        match e.tag {
            FOCAL_LENGTH => out.focal_mm = t.number(&e),
            FOCAL_35MM => out.focal_35mm = t.number(&e),
            FOCAL_PLANE_X_RES => out.focal_plane_x_res = t.number(&e),
            PIXEL_X_DIMENSION => out.pixel_x_dimension = t.number(&e),
            FOCAL_PLANE_UNIT => {
                out.focal_plane_unit_mm = match t.number(&e).map(|v| v as i64) {
                    Some(2) => Some(25.4),
                    Some(3) => Some(10.0),
                    Some(4) => Some(1.0),
                    Some(5) => Some(0.001),
                    _ => None,
                }
            }
            _ => {}
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A JPEG prefix with an APP1 Exif segment holding IFD0 (Make, Exif pointer) and an Exif IFD with the
    /// given (tag, type, value) entries; rationals are written as value·1000/1000.
    fn jpeg_with(little: bool, entries: &[(u16, u16, f64)]) -> Vec<u8> {
        let w16 = |v: u16| {
            if little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            }
        };
        let w32 = |v: u32| {
            if little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            }
        };
        let mut t = Vec::new();
        t.extend_from_slice(if little { b"II" } else { b"MM" });
        t.extend_from_slice(&w16(42));
        t.extend_from_slice(&w32(8));
        // IFD0 at 8: 2 entries (Make inline, 4 bytes; the Exif IFD pointer), next-IFD 0, 4 bytes of padding.
        let exif_at = 42u32;
        t.extend_from_slice(&w16(2));
        t.extend_from_slice(&w16(MAKE));
        t.extend_from_slice(&w16(2));
        t.extend_from_slice(&w32(4));
        t.extend_from_slice(b"Cam\0");
        t.extend_from_slice(&w16(EXIF_IFD));
        t.extend_from_slice(&w16(4));
        t.extend_from_slice(&w32(1));
        t.extend_from_slice(&w32(exif_at));
        t.extend_from_slice(&w32(0));
        t.extend_from_slice(&[0; 4]);
        assert_eq!(t.len(), exif_at as usize);
        let data_at = exif_at as usize + 2 + 12 * entries.len() + 4;
        let mut extra = Vec::new();
        t.extend_from_slice(&w16(entries.len() as u16));
        for &(tag, typ, v) in entries {
            t.extend_from_slice(&w16(tag));
            t.extend_from_slice(&w16(typ));
            t.extend_from_slice(&w32(1));
            match typ {
                3 => {
                    t.extend_from_slice(&w16(v as u16));
                    t.extend_from_slice(&[0; 2]);
                }
                5 => {
                    t.extend_from_slice(&w32((data_at + extra.len()) as u32));
                    extra.extend_from_slice(&w32((v * 1000.0).round() as u32));
                    extra.extend_from_slice(&w32(1000));
                }
                _ => unreachable!(),
            }
        }
        t.extend_from_slice(&w32(0));
        t.extend_from_slice(&extra);
        let mut j = vec![0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x04, 0, 0, 0xFF, 0xE1];
        j.extend_from_slice(&((t.len() + 8) as u16).to_be_bytes());
        j.extend_from_slice(b"Exif\0\0");
        j.extend_from_slice(&t);
        j.extend_from_slice(&[0xFF, 0xDA, 0, 2]);
        j
    }

    #[test]
    fn focal_from_35mm_equivalent_and_from_focal_plane_resolution() {
        for little in [true, false] {
            let e = parse_jpeg_exif(&jpeg_with(
                little,
                &[(FOCAL_35MM, 3, 28.0), (FOCAL_LENGTH, 5, 4.5)],
            ))
            .unwrap();
            assert_eq!(e.make.as_deref(), Some("Cam"));
            assert_eq!(e.focal_35mm, Some(28.0));
            assert_eq!(e.focal_mm, Some(4.5));
            let f = e.focal_px(4000, 3000, None).unwrap();
            assert!((f - 28.0 / 43.27 * 5000.0).abs() < 1e-9, "{f}");

            // 7.4 mm at 5000 px per inch.
            let e = parse_jpeg_exif(&jpeg_with(
                little,
                &[
                    (FOCAL_LENGTH, 5, 7.4),
                    (FOCAL_PLANE_X_RES, 5, 5000.0),
                    (FOCAL_PLANE_UNIT, 3, 2.0),
                ],
            ))
            .unwrap();
            let f = e.focal_px(3072, 2304, None).unwrap();
            assert!((f - 7.4 * 5000.0 / 25.4).abs() < 1e-9, "{f}");

            // Only the focal length: needs a sensor width.
            let e = parse_jpeg_exif(&jpeg_with(little, &[(FOCAL_LENGTH, 5, 5.0)])).unwrap();
            assert_eq!(e.focal_px(1000, 800, None), None);
            let f = e.focal_px(1000, 800, Some(6.17)).unwrap();
            assert!((f - 5.0 / 6.17 * 1000.0).abs() < 1e-9);
            // A resized photo that kept the original's focal-plane resolution: implausible, dropped.
            let e = parse_jpeg_exif(&jpeg_with(
                little,
                &[
                    (FOCAL_LENGTH, 5, 18.0),
                    (FOCAL_PLANE_X_RES, 5, 5315.0),
                    (FOCAL_PLANE_UNIT, 3, 2.0),
                ],
            ))
            .unwrap();
            assert_eq!(e.focal_px(640, 427, None), None);
            assert!(e.focal_px(4752, 3168, None).is_some());
        }
    }

    #[test]
    fn malformed_or_missing_exif_reads_as_absent() {
        assert_eq!(parse_jpeg_exif(b""), None);
        assert_eq!(parse_jpeg_exif(b"\x89PNG\r\n"), None);
        assert_eq!(parse_jpeg_exif(&[0xFF, 0xD8, 0xFF, 0xDA, 0, 2]), None);
        let full = jpeg_with(true, &[(FOCAL_35MM, 3, 28.0)]);
        // Every truncation either parses or gives None; none panics.
        for n in 0..full.len() {
            let _ = parse_jpeg_exif(&full[..n]);
        }
        // Offsets pointing past the end.
        let mut bad = full.clone();
        let at = bad.len() - 10;
        bad[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let _ = parse_jpeg_exif(&bad);
        // A zero 35 mm value and no focal length: no focal length in pixels.
        let e = parse_jpeg_exif(&jpeg_with(true, &[(FOCAL_35MM, 3, 0.0)])).unwrap();
        assert_eq!(e.focal_px(100, 100, None), None);
    }
}
