//! Checkpoints: the config, the parameters and Adam's state in one self-checking binary file.
//!
//! Layout (little-endian): magic `CAIRNNRF`, format version `u32`, config JSON length `u64` and bytes,
//! parameter count `u64`, then `params`, `m`, `v` as `f32`, Adam's step `u64`, the training seconds `f64`, and an FNV-1a 64 checksum
//! of every byte before it. A truncated or altered file fails the checksum or a length check; a file for a
//! different model fails the config comparison. Writing goes through a caller-provided writer so the
//! binary can make it atomic (temporary file, then rename).

use std::io::Write;

use crate::NerfError;
use crate::adam::AdamState;
use crate::model::NerfConfig;

const MAGIC: &[u8; 8] = b"CAIRNNRF";
const VERSION: u32 = 1;

/// What a checkpoint holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub config: NerfConfig,
    pub params: Vec<f32>,
    pub adam: AdamState,
    /// Wall-clock seconds of training so far (a resumed run's time budget continues from it).
    pub elapsed_s: f64,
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
        let mut h = Fnv::new();
        h.update(&out);
        out.extend_from_slice(&h.0.to_le_bytes());
        Ok(out)
    }

    pub fn write_to(&self, w: &mut impl Write) -> Result<(), NerfError> {
        w.write_all(&self.to_bytes()?)?;
        Ok(())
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
        let mut pos = 8usize;
        let mut take = |len: usize, what: &'static str| -> Result<&[u8], NerfError> {
            let s = body.get(pos..pos + len).ok_or_else(|| {
                bad(
                    what,
                    format!("file ends at byte {} inside `{what}`", body.len()),
                )
            })?;
            pos += len;
            Ok(s)
        };
        let u64_of = |s: &[u8]| u64::from_le_bytes(s.try_into().unwrap_or([0; 8]));
        let version = u32::from_le_bytes(take(4, "version")?.try_into().unwrap_or([0; 4]));
        if version != VERSION {
            return Err(bad(
                "version",
                format!("format version {version}, this build reads {VERSION}"),
            ));
        }
        let jlen = u64_of(take(8, "config length")?) as usize;
        let config: NerfConfig = serde_json::from_slice(take(jlen, "config")?)
            .map_err(|e| bad("config", e.to_string()))?;
        let n = u64_of(take(8, "parameter count")?) as usize;
        let mut floats = |what: &'static str| -> Result<Vec<f32>, NerfError> {
            let s = take(
                n.checked_mul(4)
                    .ok_or_else(|| bad(what, "size overflow".into()))?,
                what,
            )?;
            Ok(s.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        let params = floats("params")?;
        let m = floats("adam.m")?;
        let v = floats("adam.v")?;
        let step = u64_of(take(8, "adam.step")?);
        let elapsed_s = f64::from_bits(u64_of(take(8, "elapsed_s")?));
        if pos != body.len() {
            return Err(bad(
                "trailer",
                format!("{} unexpected bytes after the data", body.len() - pos),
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
