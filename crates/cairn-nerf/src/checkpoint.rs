//! Checkpoints: the config, the parameters and Adam's state in one self-checking binary file.
//!
//! Layout (little-endian): magic `CAIRNNRF`, format version `u32`, config JSON length `u64` and bytes,
//! parameter count `u64`, then `params`, `m`, `v` as `f32`, Adam's step `u64`, the training seconds `f64`,
//! the occupancy grid's cell count `u64` and values `f32` (version 2; 0 cells without a grid), and an
//! FNV-1a 64 checksum of every byte before it. Version 1 files (no grid) still read. A truncated or altered file fails the checksum or a length check; a file for a
//! different model fails the config comparison. [`Checkpoint::write_file`] writes a temporary file and
//! renames it into place, so that a crash during a write leaves the previous checkpoint whole.

use std::io::Write;
use std::path::Path;

use crate::NerfError;
use crate::adam::AdamState;
use crate::model::NerfConfig;

const MAGIC: &[u8; 8] = b"CAIRNNRF";
const VERSION: u32 = 2;

/// What a checkpoint holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub config: NerfConfig,
    pub params: Vec<f32>,
    pub adam: AdamState,
    /// Wall-clock seconds of training so far (a resumed run's time budget continues from it).
    pub elapsed_s: f64,
    /// The occupancy grid's cell values ([`crate::OccupancyGrid::values`]), for the occupancy sampler.
    pub occupancy: Option<Vec<f32>>,
}

struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

fn f32s_to_bytes(v: &[f32], out: &mut Vec<u8>) {
    out.reserve(v.len() * 4);
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// Reads a checkpoint's body front to back, naming the part that is cut short.
struct Reader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn bytes(&mut self, len: usize, what: &'static str) -> Result<&'a [u8], NerfError> {
        let s = self
            .pos
            .checked_add(len)
            .and_then(|end| self.body.get(self.pos..end))
            .ok_or_else(|| NerfError::Checkpoint {
                what,
                message: format!("file ends at byte {} inside `{what}`", self.body.len()),
            })?;
        self.pos += len;
        Ok(s)
    }

    fn u64(&mut self, what: &'static str) -> Result<u64, NerfError> {
        Ok(u64::from_le_bytes(
            self.bytes(8, what)?.try_into().unwrap_or([0; 8]),
        ))
    }

    fn f32s(&mut self, n: usize, what: &'static str) -> Result<Vec<f32>, NerfError> {
        let len = n.checked_mul(4).ok_or_else(|| NerfError::Checkpoint {
            what,
            message: "size overflow".into(),
        })?;
        Ok(self
            .bytes(len, what)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
}

impl Checkpoint {
    /// Serialises the checkpoint.
    pub fn to_bytes(&self) -> Result<Vec<u8>, NerfError> {
        let json = serde_json::to_vec(&self.config).map_err(|e| NerfError::Checkpoint {
            what: "config",
            message: e.to_string(),
        })?;
        let n = self.params.len();
        let mut out = Vec::with_capacity(64 + json.len() + 12 * n);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(json.len() as u64).to_le_bytes());
        out.extend_from_slice(&json);
        out.extend_from_slice(&(n as u64).to_le_bytes());
        f32s_to_bytes(&self.params, &mut out);
        f32s_to_bytes(&self.adam.m, &mut out);
        f32s_to_bytes(&self.adam.v, &mut out);
        out.extend_from_slice(&self.adam.step.to_le_bytes());
        out.extend_from_slice(&self.elapsed_s.to_le_bytes());
        let grid = self.occupancy.as_deref().unwrap_or(&[]);
        out.extend_from_slice(&(grid.len() as u64).to_le_bytes());
        f32s_to_bytes(grid, &mut out);
        let mut h = Fnv::new();
        h.update(&out);
        out.extend_from_slice(&h.0.to_le_bytes());
        Ok(out)
    }

    pub fn write_to(&self, w: &mut impl Write) -> Result<(), NerfError> {
        w.write_all(&self.to_bytes()?)?;
        Ok(())
    }

    /// Writes the checkpoint to `path` atomically (a temporary file beside it, then a rename).
    pub fn write_file(&self, path: &Path) -> Result<(), NerfError> {
        crate::files::write_atomic(path, &self.to_bytes()?)
    }

    /// Reads and checks the checkpoint at `path`; errors name the file.
    pub fn read_file(path: &Path) -> Result<Self, NerfError> {
        let bytes = std::fs::read(path).map_err(|e| NerfError::file(path, e))?;
        Self::from_bytes(&bytes).map_err(|e| e.in_file(path))
    }

    /// Parses and checks a checkpoint.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, NerfError> {
        let bad = |what: &'static str, message: String| NerfError::Checkpoint { what, message };
        if bytes.len() < 8 + 4 + 8 || &bytes[..8] != MAGIC {
            return Err(bad(
                "header",
                "not a Cairn NeRF checkpoint (no CAIRNNRF magic)".into(),
            ));
        }
        if bytes.len() < 8 + 8 {
            return Err(bad("checksum", "file is truncated".into()));
        }
        let (body, sum) = bytes.split_at(bytes.len() - 8);
        let mut h = Fnv::new();
        h.update(body);
        let stored = u64::from_le_bytes(sum.try_into().unwrap_or([0; 8]));
        if h.0 != stored {
            return Err(bad(
                "checksum",
                "checksum mismatch: the file is truncated or corrupt".into(),
            ));
        }
        let mut r = Reader { body, pos: 8 };
        let version = u32::from_le_bytes(r.bytes(4, "version")?.try_into().unwrap_or([0; 4]));
        if !(1..=VERSION).contains(&version) {
            return Err(bad(
                "version",
                format!("format version {version}, this build reads 1 to {VERSION}"),
            ));
        }
        let jlen = r.u64("config length")? as usize;
        let config: NerfConfig = serde_json::from_slice(r.bytes(jlen, "config")?)
            .map_err(|e| bad("config", e.to_string()))?;
        let n = r.u64("parameter count")? as usize;
        let params = r.f32s(n, "params")?;
        let m = r.f32s(n, "adam.m")?;
        let v = r.f32s(n, "adam.v")?;
        let step = r.u64("adam.step")?;
        let elapsed_s = f64::from_bits(r.u64("elapsed_s")?);
        let occupancy = if version >= 2 {
            let cells = r.u64("occupancy cell count")? as usize;
            (cells > 0)
                .then(|| r.f32s(cells, "occupancy"))
                .transpose()?
        } else {
            None
        };
        if r.pos != body.len() {
            return Err(bad(
                "trailer",
                format!("{} unexpected bytes after the data", body.len() - r.pos),
            ));
        }
        if !params.iter().all(|x| x.is_finite()) {
            return Err(bad("params", "non-finite parameter".into()));
        }
        Ok(Self {
            config,
            params,
            adam: AdamState { m, v, step },
            elapsed_s,
            occupancy,
        })
    }

    /// Checks that this checkpoint is for the model that `expected` describes (same field, samples and
    /// sharing of the field between the passes).
    pub fn check_compatible(
        &self,
        expected: &NerfConfig,
        expected_params: usize,
    ) -> Result<(), NerfError> {
        let c = &self.config;
        if c.model != expected.model
            || c.field != expected.field
            || c.n_coarse != expected.n_coarse
            || c.n_fine != expected.n_fine
        {
            return Err(NerfError::Checkpoint {
                what: "config",
                message: format!(
                    "checkpoint is for model `{}` {:?} with {}+{} samples, not `{}` {:?} with {}+{}",
                    c.model,
                    c.field,
                    c.n_coarse,
                    c.n_fine,
                    expected.model,
                    expected.field,
                    expected.n_coarse,
                    expected.n_fine
                ),
            });
        }
        if c.sampler != expected.sampler {
            return Err(NerfError::Checkpoint {
                what: "config",
                message: format!(
                    "checkpoint samples rays with the {:?} sampler, not {:?}",
                    c.sampler, expected.sampler
                ),
            });
        }
        if c.shared_field != expected.shared_field {
            let kind = |shared: bool| {
                if shared {
                    "one field for both passes (--shared-field)"
                } else {
                    "separate coarse and fine fields"
                }
            };
            return Err(NerfError::Checkpoint {
                what: "config",
                message: format!(
                    "checkpoint is for {}, not {}",
                    kind(c.shared_field),
                    kind(expected.shared_field)
                ),
            });
        }
        if self.params.len() != expected_params {
            return Err(NerfError::Checkpoint {
                what: "params",
                message: format!(
                    "{} parameters, the model has {expected_params}",
                    self.params.len()
                ),
            });
        }
        Ok(())
    }
}
