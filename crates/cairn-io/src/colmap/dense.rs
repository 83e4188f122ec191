//! COLMAP's dense workspace files (`src/colmap/mvs/{mat,fusion,patch_match}.cc`, COLMAP 3.8 and later):
//! depth and normal maps, the fused cloud's visibility `fused.ply.vis`, and the configuration files
//! `stereo/patch-match.cfg` and `stereo/fusion.cfg` that COLMAP's stereo tools read.

use std::fmt::Display;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use super::binary::Reader;
use super::plausible_count;
use crate::{IoError, write_atomic};

/// How much of a file may hold the header `width&height&channels&`: a garbage file is not scanned whole.
const MAX_HEADER_LEN: usize = 64;
/// COLMAP writes 1 channel for depth maps and 3 for normal maps.
const MAX_CHANNELS: usize = 4;

/// A depth map (1 channel) or normal map (3 channels), as COLMAP's `mvs::Mat<float>`.
///
/// `data` holds one plane per channel, each plane row-major: the value at (`col`, `row`, `channel`) is
/// `data[channel * width * height + row * width + col]`. The file (`stereo/depth_maps/NAME.{photometric,
/// geometric}.bin`, `stereo/normal_maps/…`) is the ASCII header `width&height&channels&` (e.g.
/// `1416&1064&1&`) followed by `data` as little-endian `f32`. COLMAP writes 0 where there is no value.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseMap {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

impl DenseMap {
    /// A map of zeros ("no value").
    pub fn new(width: usize, height: usize, channels: usize) -> Self {
        Self {
            width,
            height,
            channels,
            data: vec![0.0; width * height * channels],
        }
    }

    fn index(&self, col: usize, row: usize, channel: usize) -> usize {
        debug_assert!(
            col < self.width && row < self.height && channel < self.channels,
            "({col}, {row}, {channel}) is outside a {}×{}×{} map",
            self.width,
            self.height,
            self.channels
        );
        (channel * self.height + row) * self.width + col
    }

    pub fn get(&self, col: usize, row: usize, channel: usize) -> f32 {
        self.data[self.index(col, row, channel)]
    }

    pub fn set(&mut self, col: usize, row: usize, channel: usize, value: f32) {
        let i = self.index(col, row, channel);
        self.data[i] = value;
    }
}

/// (column, row, channel) of the value at `index` in a `width`×`height` map.
fn position(index: usize, width: usize, height: usize) -> (usize, usize, usize) {
    (
        index % width,
        index / width % height,
        index / (width * height),
    )
}

/// Writes `map` to `path` atomically (a restarted run never finds a half-written map under its name).
/// Refuses empty sizes, more than 4 channels, a `data` length other than `width * height * channels`,
/// and non-finite values.
pub fn write_dense_map(path: &Path, map: &DenseMap) -> Result<(), IoError> {
    let invalid = |message: String| IoError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let &DenseMap {
        width,
        height,
        channels,
        ref data,
    } = map;
    if width == 0 || height == 0 || channels == 0 || channels > MAX_CHANNELS {
        return Err(invalid(format!(
            "a {width}×{height}×{channels} map: sizes must be positive, with at most {MAX_CHANNELS} channels"
        )));
    }
    if width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels))
        != Some(data.len())
    {
        return Err(invalid(format!(
            "a {width}×{height}×{channels} map holds {} values",
            data.len()
        )));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        let (col, row, channel) = position(i, width, height);
        return Err(invalid(format!(
            "the value at column {col}, row {row}, channel {channel} is {}, not a finite number",
            data[i]
        )));
    }
    write_atomic(path, |w| {
        let io = |e| IoError::io(path, e);
        write!(w, "{width}&{height}&{channels}&").map_err(io)?;
        for v in data {
            w.write_all(&v.to_le_bytes()).map_err(io)?;
        }
        Ok(())
    })
}

/// Reads a map written by COLMAP or [`write_dense_map`]. Every fault names the byte it starts at: a header
/// that is not three `&`-terminated decimal integers within its first 64 bytes, a zero size, more than 4
/// channels, a body longer or shorter than the header says (checked before anything is allocated), and
/// non-finite values.
pub fn read_dense_map(path: &Path) -> Result<DenseMap, IoError> {
    let io = |e| IoError::io(path, e);
    let mut file = File::open(path).map_err(io)?;
    let ([width, height, channels], header_len) = read_header(path, &file)?;
    file.seek(SeekFrom::Start(header_len as u64)).map_err(io)?;
    let n = width * height * channels;
    let mut data = Vec::with_capacity(n);
    let mut chunk = vec![0u8; (n * 4).min(1 << 16)];
    while data.len() < n {
        let len = ((n - data.len()) * 4).min(chunk.len());
        file.read_exact(&mut chunk[..len]).map_err(io)?;
        for b in chunk[..len].chunks_exact(4) {
            let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            if !v.is_finite() {
                let (col, row, channel) = position(data.len(), width, height);
                return Err(IoError::Binary {
                    path: path.to_path_buf(),
                    offset: (header_len + 4 * data.len()) as u64,
                    message: format!(
                        "the value at column {col}, row {row}, channel {channel} is {v}, not a finite number"
                    ),
                });
            }
            data.push(v);
        }
    }
    Ok(DenseMap {
        width,
        height,
        channels,
        data,
    })
}

/// The (width, height, channels) of a map file, checked as [`read_dense_map`] does (the file's length
/// included) but without reading the body: a cheap test that a finished map is whole.
pub fn read_dense_map_header(path: &Path) -> Result<(usize, usize, usize), IoError> {
    let file = File::open(path).map_err(|e| IoError::io(path, e))?;
    let ([width, height, channels], _) = read_header(path, &file)?;
    Ok((width, height, channels))
}

/// The sizes in the header and the header's length, checked against the file's length.
fn read_header(path: &Path, file: &File) -> Result<([usize; 3], usize), IoError> {
    let io = |e| IoError::io(path, e);
    let err = |offset: usize, message: String| IoError::Binary {
        path: path.to_path_buf(),
        offset: offset as u64,
        message,
    };
    let file_len = file.metadata().map_err(io)?.len();
    let mut head = Vec::with_capacity(MAX_HEADER_LEN);
    file.take(MAX_HEADER_LEN as u64)
        .read_to_end(&mut head)
        .map_err(io)?;
    let mut sizes = [0; 3];
    let mut pos = 0;
    for (size, name) in sizes.iter_mut().zip(["width", "height", "channels"]) {
        let start = pos;
        pos += head[pos..]
            .iter()
            .take_while(|b| b.is_ascii_digit())
            .count();
        match head.get(pos) {
            Some(b'&') if pos > start => {}
            Some(&b) => {
                let found = if b.is_ascii_graphic() {
                    format!("'{}'", b as char)
                } else {
                    format!("byte 0x{b:02x}")
                };
                return Err(err(
                    pos,
                    format!(
                        "expected the {name} in the header `width&height&channels&`, found {found}"
                    ),
                ));
            }
            None if head.len() == MAX_HEADER_LEN => {
                return Err(err(
                    0,
                    format!(
                        "no header `width&height&channels&` in the first {MAX_HEADER_LEN} bytes"
                    ),
                ));
            }
            None => {
                return Err(err(
                    pos,
                    format!(
                        "the file ends in the header `width&height&channels&`, reading the {name}"
                    ),
                ));
            }
        }
        // Only ASCII digits: the slice is UTF-8, and the parse fails on overflow alone.
        *size = std::str::from_utf8(&head[start..pos])
            .ok()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| err(start, format!("the {name} is too large")))?;
        if *size == 0 {
            return Err(err(start, format!("the {name} is 0")));
        }
        if name == "channels" && *size > MAX_CHANNELS {
            return Err(err(
                start,
                format!(
                    "{size} channels: COLMAP's maps have 1 (depth) or 3 (normals), at most {MAX_CHANNELS}"
                ),
            ));
        }
        pos += 1;
    }
    let [width, height, channels] = sizes;
    let have = file_len.saturating_sub(pos as u64);
    let need = sizes.iter().try_fold(4u64, |n, &s| n.checked_mul(s as u64));
    match need {
        Some(need) if need == have => Ok((sizes, pos)),
        Some(need) if need < have => Err(err(
            pos + need as usize,
            format!("{} bytes follow the last value", have - need),
        )),
        _ => Err(err(
            pos,
            format!(
                "a {width}×{height}×{channels} map needs {} bytes of values, but {have} follow the header",
                need.map_or("more than 2^64".to_string(), |n| n.to_string())
            ),
        )),
    }
}

/// Writes `fused.ply.vis` atomically, as COLMAP's `WritePointsVisibility`: a `u64` number of points, then
/// per point a `u32` count and that many `u32` image indices, all little-endian. An index is the position
/// of an image in the dense model's image list, in the order of `dense/0/sparse` (as COLMAP's meshers
/// read them).
pub fn write_fusion_visibility(path: &Path, visibility: &[Vec<u32>]) -> Result<(), IoError> {
    if let Some(i) = visibility.iter().position(|v| v.len() > u32::MAX as usize) {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            message: format!("point {i} lists more than 2^32 - 1 images"),
        });
    }
    write_atomic(path, |w| {
        let io = |e| IoError::io(path, e);
        w.write_all(&(visibility.len() as u64).to_le_bytes())
            .map_err(io)?;
        for v in visibility {
            w.write_all(&(v.len() as u32).to_le_bytes()).map_err(io)?;
            for index in v {
                w.write_all(&index.to_le_bytes()).map_err(io)?;
            }
        }
        Ok(())
    })
}

/// Reads `fused.ply.vis` (see [`write_fusion_visibility`]). Counts are checked against the bytes left before
/// anything is allocated; every fault names its byte offset.
pub fn read_fusion_visibility(path: &Path) -> Result<Vec<Vec<u32>>, IoError> {
    let data = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let mut r = Reader {
        path,
        data: &data,
        pos: 0,
    };
    let n = r.count("the number of points", 4)?;
    let mut visibility = Vec::with_capacity(n);
    for i in 0..n {
        let at = r.pos;
        let k = r.u32(format_args!("point {i}'s number of images"))?;
        let remaining = (data.len() - r.pos) as u64;
        if !plausible_count(k as u64, 4, remaining) {
            return Err(r.err_at(
                at,
                format!("point {i} lists {k} images, but only {remaining} bytes follow"),
            ));
        }
        visibility.push(
            (0..k)
                .map(|_| r.u32(format_args!("an image index of point {i}")))
                .collect::<Result<_, _>>()?,
        );
    }
    r.finish()?;
    Ok(visibility)
}

/// C's `isspace`, which COLMAP's `StringTrim` strips from both ends of a line and of each listed name.
fn c_trim(s: &str) -> &str {
    s.trim_matches([' ', '\t', '\n', '\x0b', '\x0c', '\r'])
}

/// Refuses a name that COLMAP would not read back as written: empty, with a line break, `,` or `;`
/// (list separators) or NUL, with space at either end, starting with `#` (a comment), or a keyword.
fn check_name(path: &Path, name: &str, what: impl Display) -> Result<(), IoError> {
    if name.is_empty()
        || c_trim(name) != name
        || name.starts_with('#')
        || name.contains(['\n', '\r', ',', ';', '\0'])
        || name == "__auto__"
        || name == "__all__"
    {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "{what} {name:?}: a name must be non-empty, hold no line break, ',', ';' or NUL, \
                 not start with '#' or space, not end with space, and not be __auto__ or __all__"
            ),
        });
    }
    Ok(())
}

/// Writes `stereo/patch-match.cfg` atomically: per reference image a line with its name and a line with
/// its source images, comma-separated (`img2.jpg, img3.jpg`). Every entry needs at least one source.
pub fn write_patch_match_config(
    path: &Path,
    entries: &[(String, Vec<String>)],
) -> Result<(), IoError> {
    for (i, (name, sources)) in entries.iter().enumerate() {
        check_name(path, name, format_args!("entry {i}: the reference image"))?;
        if sources.is_empty() {
            return Err(IoError::Invalid {
                path: path.to_path_buf(),
                message: format!("entry {i}: reference image {name:?} has no source images"),
            });
        }
        for s in sources {
            check_name(
                path,
                s,
                format_args!("entry {i} ({name}): the source image"),
            )?;
        }
    }
    write_atomic(path, |w| {
        for (name, sources) in entries {
            writeln!(w, "{name}\n{}", sources.join(", ")).map_err(|e| IoError::io(path, e))?;
        }
        Ok(())
    })
}

/// Writes `stereo/fusion.cfg` atomically: one image name per line.
pub fn write_fusion_config(path: &Path, names: &[String]) -> Result<(), IoError> {
    for (i, name) in names.iter().enumerate() {
        check_name(path, name, format_args!("entry {i}"))?;
    }
    write_atomic(path, |w| {
        for name in names {
            writeln!(w, "{name}").map_err(|e| IoError::io(path, e))?;
        }
        Ok(())
    })
}

/// The trimmed non-empty lines of a text file with their 1-based numbers (COLMAP's `ReadTextFileLines`).
fn config_lines(path: &Path) -> Result<Vec<(usize, String)>, IoError> {
    let data = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    data.split(|&b| b == b'\n')
        .enumerate()
        .filter_map(|(i, raw)| match std::str::from_utf8(raw) {
            Err(_) => Some(Err(IoError::Text {
                path: path.to_path_buf(),
                line: i + 1,
                message: "not UTF-8 text".into(),
            })),
            Ok(s) => {
                let s = c_trim(s);
                (!s.is_empty()).then(|| Ok((i + 1, s.to_string())))
            }
        })
        .collect()
}

/// Reads `stereo/patch-match.cfg` as COLMAP does: lines are trimmed, and blank lines and `#` comments
/// skipped; sources are separated by `,` or `;`. A `__all__` or `__auto__, N` line (COLMAP picks the
/// sources) gives an empty source list.
pub fn read_patch_match_config(path: &Path) -> Result<Vec<(String, Vec<String>)>, IoError> {
    let err = |line: usize, message: String| IoError::Text {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut entries = Vec::new();
    let mut reference: Option<(usize, String)> = None;
    for (line, text) in config_lines(path)? {
        if text.starts_with('#') {
            continue;
        }
        let Some((_, name)) = reference.take() else {
            reference = Some((line, text));
            continue;
        };
        let sources: Vec<&str> = text
            .split([',', ';'])
            .map(c_trim)
            .filter(|s| !s.is_empty())
            .collect();
        let keyword = |s: &&str| *s == "__auto__" || *s == "__all__";
        let sources = match sources[..] {
            ["__all__"] => Vec::new(),
            ["__auto__", n] if n.parse::<u32>().is_ok_and(|n| n > 0) => Vec::new(),
            [] => return Err(err(line, format!("{name}: no source images"))),
            _ if sources.iter().any(keyword) => {
                return Err(err(
                    line,
                    format!(
                        "{name}: expected source names, `__all__` or `__auto__, N`, found {text:?}"
                    ),
                ));
            }
            _ => sources.into_iter().map(String::from).collect(),
        };
        entries.push((name, sources));
    }
    if let Some((line, name)) = reference {
        return Err(err(
            line,
            format!("reference image {name:?} has no line of source images"),
        ));
    }
    Ok(entries)
}

/// Reads `stereo/fusion.cfg` as COLMAP does: one image name per line, trimmed, blank lines skipped.
pub fn read_fusion_config(path: &Path) -> Result<Vec<String>, IoError> {
    Ok(config_lines(path)?.into_iter().map(|(_, s)| s).collect())
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;
    use std::time::Instant;

    use super::*;

    fn f32s(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    /// The offset and message of a `Binary` error, after checking that it names `path`.
    fn at_byte(e: IoError, path: &Path) -> (u64, String) {
        match e {
            IoError::Binary {
                path: p,
                offset,
                message,
            } if p == path => (offset, message),
            other => panic!(
                "expected a byte error naming {}, got {other:?}",
                path.display()
            ),
        }
    }

    fn at_line(e: IoError, path: &Path) -> (usize, String) {
        match e {
            IoError::Text {
                path: p,
                line,
                message,
            } if p == path => (line, message),
            other => panic!(
                "expected a line error naming {}, got {other:?}",
                path.display()
            ),
        }
    }

    fn is_invalid(r: Result<(), IoError>) -> bool {
        matches!(r, Err(IoError::Invalid { .. }))
    }

    /// Writes `bytes` to a file and reads it as a map, expecting a byte error.
    fn map_err(bytes: &[u8]) -> (u64, String) {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("x.geometric.bin");
        std::fs::write(&path, bytes).unwrap();
        let (offset, message) = at_byte(read_dense_map(&path).unwrap_err(), &path);
        // The cheap header check sees the same faults, except in the values themselves.
        if !message.contains("finite") {
            let again = at_byte(read_dense_map_header(&path).unwrap_err(), &path);
            assert_eq!(again, (offset, message.clone()));
        }
        (offset, message)
    }

    #[test]
    fn dense_maps_round_trip_with_colmaps_layout() {
        let tmp = tempfile::tempdir().unwrap();
        for channels in [1, 3] {
            let mut map = DenseMap::new(5, 4, channels);
            for (i, v) in map.data.iter_mut().enumerate() {
                *v = i as f32 * 0.25 - 3.0;
            }
            map.set(4, 3, channels - 1, -7.5);
            assert_eq!(map.get(4, 3, channels - 1), -7.5);
            assert_eq!(map.data[(channels - 1) * 20 + 3 * 5 + 4], -7.5);
            assert_eq!(map.get(1, 2, 0), map.data[11]);
            let path = tmp.path().join(format!("m{channels}.bin"));
            write_dense_map(&path, &map).unwrap();
            assert_eq!(read_dense_map(&path).unwrap(), map);
            assert_eq!(read_dense_map_header(&path).unwrap(), (5, 4, channels));
            // The temporary file was renamed: the folder holds the maps alone.
            let mut names: Vec<_> = std::fs::read_dir(tmp.path())
                .unwrap()
                .map(|e| e.unwrap().file_name().into_string().unwrap())
                .collect();
            names.sort();
            assert_eq!(names.last().unwrap(), &format!("m{channels}.bin"));
            assert_eq!(names.len(), if channels == 1 { 1 } else { 2 });
        }
    }

    #[test]
    fn reads_and_writes_colmaps_exact_bytes() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("a.jpg.photometric.bin");
        let mut bytes = b"3&2&1&".to_vec();
        bytes.extend(f32s(&[1.0, 2.0, 3.0, 4.0, 0.0, 6.5]));
        std::fs::write(&path, &bytes).unwrap();
        let map = read_dense_map(&path).unwrap();
        assert_eq!((map.width, map.height, map.channels), (3, 2, 1));
        assert_eq!(map.get(0, 0, 0), 1.0);
        assert_eq!(map.get(2, 0, 0), 3.0);
        assert_eq!(map.get(0, 1, 0), 4.0);
        assert_eq!(map.get(1, 1, 0), 0.0);
        assert_eq!(map.get(2, 1, 0), 6.5);
        let out = tmp.path().join("b.bin");
        write_dense_map(&out, &map).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), bytes);

        // A normal map: three planes, one after the other.
        let mut bytes = b"2&1&3&".to_vec();
        bytes.extend(f32s(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]));
        std::fs::write(&path, &bytes).unwrap();
        let map = read_dense_map(&path).unwrap();
        assert_eq!(
            [map.get(1, 0, 0), map.get(0, 0, 1), map.get(1, 0, 2)],
            [0.2, 0.3, 0.6]
        );
    }

    #[test]
    fn bad_maps_name_the_byte() {
        let body = f32s(&[1.0; 6]);
        let with = |header: &[u8], body: &[u8]| [header, body].concat();

        let (offset, m) = map_err(&with(b"3&2&1&", &body[..20]));
        assert_eq!(offset, 6, "{m}");
        assert!(m.contains("24 bytes") && m.contains("20 follow"), "{m}");
        let (offset, m) = map_err(&with(b"3&2&1&", &[&body[..], &[0, 0]].concat()));
        assert_eq!((offset, m.as_str()), (30, "2 bytes follow the last value"));

        assert_eq!(map_err(b"").0, 0);
        assert_eq!(map_err(b"3&2").0, 3);
        let (offset, m) = map_err(&with(b"3&x&1&", &body));
        assert_eq!(offset, 2);
        assert!(m.contains("height") && m.contains("'x'"), "{m}");
        assert_eq!(map_err(&with(b"3&2&1\n", &body)).0, 5);
        assert_eq!(map_err(&with(b"-3&2&1&", &body)).0, 0);
        assert_eq!(map_err(&with(b"3&&1&", &body)).0, 2);
        let (offset, m) = map_err(&[b'7'; 200]);
        assert_eq!(offset, 0);
        assert!(m.contains("first 64 bytes"), "{m}");
        let (offset, m) = map_err(b"3&99999999999999999999999&1&");
        assert_eq!(offset, 2);
        assert!(m.contains("too large"), "{m}");

        let (offset, m) = map_err(&with(b"3&0&1&", &body));
        assert_eq!((offset, m.as_str()), (2, "the height is 0"));
        let (offset, m) = map_err(&with(b"1&1&5&", &body[..20]));
        assert_eq!(offset, 4);
        assert!(m.contains("5 channels"), "{m}");

        // A header claiming 4·10^10 values fails on the file's length, before any allocation.
        let started = Instant::now();
        let (offset, m) = map_err(&with(b"100000&100000&4&", &[0; 4]));
        assert_eq!(offset, 16);
        assert!(m.contains("160000000000 bytes"), "{m}");
        assert!(started.elapsed().as_secs() < 5);
        let (_, m) = map_err(b"99999999999999999&99999999999999999&4&");
        assert!(m.contains("more than 2^64"), "{m}");

        let mut values = [1.0; 6];
        values[4] = f32::NAN;
        let (offset, m) = map_err(&with(b"3&2&1&", &f32s(&values)));
        assert_eq!(offset, 6 + 16);
        assert!(m.contains("column 1, row 1, channel 0"), "{m}");
        values[4] = 1.0;
        values[0] = f32::NEG_INFINITY;
        assert_eq!(map_err(&with(b"3&2&1&", &f32s(&values))).0, 6);
    }

    #[test]
    fn refuses_to_write_bad_maps() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("m.bin");
        let mut map = DenseMap::new(3, 2, 1);
        map.data.pop();
        assert!(is_invalid(write_dense_map(&path, &map)));
        assert!(is_invalid(write_dense_map(&path, &DenseMap::new(0, 2, 1))));
        assert!(is_invalid(write_dense_map(&path, &DenseMap::new(1, 1, 5))));
        let mut map = DenseMap::new(3, 2, 1);
        map.set(2, 1, 0, f32::INFINITY);
        assert!(is_invalid(write_dense_map(&path, &map)));
        // Nothing was left behind.
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
    }

    #[test]
    fn visibility_round_trips_in_colmaps_bytes() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("fused.ply.vis");
        let vis = vec![vec![0, 2], vec![], vec![7]];
        write_fusion_visibility(&path, &vis).unwrap();
        let mut bytes = 3u64.to_le_bytes().to_vec();
        for v in [2u32, 0, 2, 0, 1, 7] {
            bytes.extend(v.to_le_bytes());
        }
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
        assert_eq!(read_fusion_visibility(&path).unwrap(), vis);
        write_fusion_visibility(&path, &[]).unwrap();
        assert!(read_fusion_visibility(&path).unwrap().is_empty());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1);
    }

    #[test]
    fn bad_visibility_names_the_byte() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("fused.ply.vis");
        let err = |bytes: &[u8]| {
            std::fs::write(&path, bytes).unwrap();
            at_byte(read_fusion_visibility(&path).unwrap_err(), &path)
        };
        let u32s = |v: &[u32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<_>>();
        let file = |n: u64, rest: &[u32]| [&n.to_le_bytes()[..], &u32s(rest)].concat();

        assert_eq!(err(&[1, 0, 0]).0, 0);
        let (offset, m) = err(&file(1 << 60, &[1, 0]));
        assert_eq!(offset, 0);
        assert!(m.contains("number of points"), "{m}");
        let (offset, m) = err(&file(2, &[1, 5, u32::MAX, 1]));
        assert_eq!(offset, 16);
        assert!(m.contains("point 1 lists 4294967295 images"), "{m}");
        assert_eq!(err(&file(1, &[2, 5])).0, 8);
        let (offset, m) = err(&file(1, &[1, 5, 9]));
        assert_eq!((offset, m.as_str()), (16, "4 bytes follow the last record"));
    }

    #[test]
    fn configs_round_trip() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("patch-match.cfg");
        let entries = vec![
            (
                "a b.jpg".to_string(),
                vec!["c.jpg".to_string(), "d/e.jpg".into()],
            ),
            ("c.jpg".to_string(), vec!["a b.jpg".to_string()]),
        ];
        write_patch_match_config(&path, &entries).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "a b.jpg\nc.jpg, d/e.jpg\nc.jpg\na b.jpg\n"
        );
        assert_eq!(read_patch_match_config(&path).unwrap(), entries);

        let path = tmp.path().join("fusion.cfg");
        let names = vec!["a b.jpg".to_string(), "c.jpg".into()];
        write_fusion_config(&path, &names).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a b.jpg\nc.jpg\n");
        assert_eq!(read_fusion_config(&path).unwrap(), names);
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 2);
    }

    #[test]
    fn reads_configs_as_colmap_does() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("patch-match.cfg");
        let text = "# made by hand\r\n  a.jpg \r\n__auto__, 20\r\n\r\nb.jpg\n__all__\nc.jpg\n d.jpg;a.jpg ,, \n";
        std::fs::write(&path, text).unwrap();
        let expected: Vec<(String, Vec<String>)> = vec![
            ("a.jpg".into(), vec![]),
            ("b.jpg".into(), vec![]),
            ("c.jpg".into(), vec!["d.jpg".into(), "a.jpg".into()]),
        ];
        assert_eq!(read_patch_match_config(&path).unwrap(), expected);

        let fusion = tmp.path().join("fusion.cfg");
        std::fs::write(&fusion, "a.jpg\r\n\n  b.jpg\n").unwrap();
        assert_eq!(read_fusion_config(&fusion).unwrap(), ["a.jpg", "b.jpg"]);
    }

    #[test]
    fn bad_configs_name_the_line() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("patch-match.cfg");
        let err = |text: &[u8]| {
            std::fs::write(&path, text).unwrap();
            at_line(read_patch_match_config(&path).unwrap_err(), &path)
        };
        let (line, m) = err(b"a.jpg\nb.jpg\n\nc.jpg\n");
        assert_eq!(line, 4);
        assert!(m.contains("\"c.jpg\" has no line of source images"), "{m}");
        assert_eq!(err(b"a.jpg\n__auto__\n").0, 2);
        assert_eq!(err(b"a.jpg\n__auto__, x\n").0, 2);
        assert_eq!(err(b"a.jpg\nb.jpg, __all__\n").0, 2);
        assert_eq!(err(b"a.jpg\n , ;\n").0, 2);
        assert_eq!(err(b"a.jpg\nb\xff.jpg\n").0, 2);
    }

    #[test]
    fn refuses_names_colmap_would_misread() {
        let tmp = tempfile::tempdir().unwrap();
        let path: PathBuf = tmp.path().join("patch-match.cfg");
        let entry = |name: &str, source: &str| vec![(name.to_string(), vec![source.to_string()])];
        for bad in [
            "", "a,b.jpg", "a;b.jpg", "a\nb.jpg", "#a.jpg", " a.jpg", "a.jpg\t", "__all__",
        ] {
            assert!(
                is_invalid(write_patch_match_config(&path, &entry(bad, "b.jpg"))),
                "{bad:?}"
            );
            assert!(
                is_invalid(write_patch_match_config(&path, &entry("b.jpg", bad))),
                "{bad:?}"
            );
            assert!(
                is_invalid(write_fusion_config(&path, &[bad.to_string()])),
                "{bad:?}"
            );
        }
        let no_sources = vec![("a.jpg".to_string(), vec![])];
        assert!(is_invalid(write_patch_match_config(&path, &no_sources)));
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
    }
}
