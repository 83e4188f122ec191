//! Radiance fields: position and direction in, density and colour out.
//!
//! [`Field`] is what the sampler, renderer and trainer see, so a different field (the hash grid) plugs into
//! the same trainer. All batches are column-major: `positions` and `dirs` are `n × 3` (x of all samples,
//! then y, then z), `sigma` is `n`, `rgb` is `n × 3`.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::encoding::FrequencyEncoding;
use crate::fastmath::{sigmoid, softplus};
use crate::mlp::{Act, LayerSpec, Mlp, MlpWorkspace, Src};

/// A differentiable radiance field with its parameters kept outside (a flat `&[f32]`).
pub trait Field: Send + Sync {
    type Workspace: Send;
    fn num_params(&self) -> usize;
    fn init_params(&self, params: &mut [f32], rng: &mut ChaCha8Rng);
    /// Buffers for up to `capacity` samples, allocated once.
    fn workspace(&self, capacity: usize) -> Self::Workspace;
    /// Density (≥ 0) and colour (in (0, 1)) of `n` samples; keeps what [`Field::backward`] needs.
    #[allow(clippy::too_many_arguments)]
    fn forward(
        &self,
        params: &[f32],
        ws: &mut Self::Workspace,
        positions: &[f32],
        dirs: &[f32],
        n: usize,
        sigma: &mut [f32],
        rgb: &mut [f32],
    );
    /// The density alone of `n` samples, keeping nothing for a backward pass: what an occupancy grid
    /// and early ray termination need, at a fraction of [`Field::forward`]'s cost.
    fn density(
        &self,
        params: &[f32],
        ws: &mut Self::Workspace,
        positions: &[f32],
        n: usize,
        sigma: &mut [f32],
    );
    /// Accumulates `dL/dθ` into `grads` from `dL/dσ` and `dL/drgb` of the last forward pass.
    fn backward(
        &self,
        params: &[f32],
        ws: &mut Self::Workspace,
        n: usize,
        d_sigma: &[f32],
        d_rgb: &[f32],
        grads: &mut [f32],
    );
}

/// The MLP architectures of the vanilla field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MlpPreset {
    /// The course's network: 5 layers × 256; density from the third layer, the direction joins at the
    /// fourth, colour from the fifth.
    Course,
    /// The paper's: 8 layers × 256 with the encoded position fed again to the fifth; density and a
    /// 256-wide feature from the eighth; a 128-wide view branch on (feature, direction) gives the colour.
    Paper,
}

/// Settings of the vanilla field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VanillaConfig {
    pub preset: MlpPreset,
    pub width: usize,
    pub pos_bands: usize,
    pub dir_bands: usize,
}

impl Default for VanillaConfig {
    fn default() -> Self {
        Self {
            preset: MlpPreset::Course,
            width: 256,
            pos_bands: 10,
            dir_bands: 4,
        }
    }
}

/// Frequency encodings and an MLP. Density is `softplus(raw)`: unlike the paper's ReLU it never has a zero
/// gradient, so a ray that starts empty can still learn (no dead-density restarts); colour is `sigmoid`.
#[derive(Clone, Debug)]
pub struct VanillaField {
    pub config: VanillaConfig,
    pos_enc: FrequencyEncoding,
    dir_enc: FrequencyEncoding,
    pub mlp: Mlp,
    sigma_layer: usize,
    rgb_layer: usize,
}

impl VanillaField {
    pub fn new(config: VanillaConfig) -> Self {
        let pos_enc = FrequencyEncoding::new(config.pos_bands);
        let dir_enc = FrequencyEncoding::new(config.dir_bands);
        let w = config.width;
        let relu = |sources: Vec<Src>, out| LayerSpec {
            sources,
            out,
            act: Act::Relu,
        };
        let linear = |sources: Vec<Src>, out| LayerSpec {
            sources,
            out,
            act: Act::None,
        };
        let (pos, dir) = (Src::Input(0), Src::Input(1));
        let (layers, sigma_layer, rgb_layer) = match config.preset {
            MlpPreset::Course => (
                vec![
                    relu(vec![pos], w),
                    relu(vec![Src::Layer(0)], w),
                    relu(vec![Src::Layer(1)], w),
                    linear(vec![Src::Layer(2)], 1),
                    relu(vec![Src::Layer(2), dir], w),
                    relu(vec![Src::Layer(4)], w),
                    linear(vec![Src::Layer(5)], 3),
                ],
                3,
                6,
            ),
            MlpPreset::Paper => (
                vec![
                    relu(vec![pos], w),
                    relu(vec![Src::Layer(0)], w),
                    relu(vec![Src::Layer(1)], w),
                    relu(vec![Src::Layer(2)], w),
                    relu(vec![Src::Layer(3), pos], w),
                    relu(vec![Src::Layer(4)], w),
                    relu(vec![Src::Layer(5)], w),
                    relu(vec![Src::Layer(6)], w),
                    linear(vec![Src::Layer(7)], 1),
                    linear(vec![Src::Layer(7)], w),
                    relu(vec![Src::Layer(9), dir], w / 2),
                    linear(vec![Src::Layer(10)], 3),
                ],
                8,
                11,
            ),
        };
        let mlp = Mlp::new(vec![pos_enc.dim(), dir_enc.dim()], layers);
        Self {
            config,
            pos_enc,
            dir_enc,
            mlp,
            sigma_layer,
            rgb_layer,
        }
    }
}

impl Field for VanillaField {
    type Workspace = MlpWorkspace;

    fn num_params(&self) -> usize {
        self.mlp.num_params()
    }

    fn init_params(&self, params: &mut [f32], rng: &mut ChaCha8Rng) {
        self.mlp.init_params(params, rng);
    }

    fn workspace(&self, capacity: usize) -> MlpWorkspace {
        MlpWorkspace::new(&self.mlp, capacity)
    }

    fn forward(
        &self,
        params: &[f32],
        ws: &mut MlpWorkspace,
        positions: &[f32],
        dirs: &[f32],
        n: usize,
        sigma: &mut [f32],
        rgb: &mut [f32],
    ) {
        self.pos_enc.encode(positions, n, &mut ws.inputs[0]);
        self.dir_enc.encode(dirs, n, &mut ws.inputs[1]);
        self.mlp.forward(params, ws, n);
        for (s, &r) in sigma[..n].iter_mut().zip(&ws.y[self.sigma_layer][..n]) {
            *s = softplus(r);
        }
        for (c, &r) in rgb[..3 * n].iter_mut().zip(&ws.y[self.rgb_layer][..3 * n]) {
            *c = sigmoid(r);
        }
    }

    fn density(
        &self,
        params: &[f32],
        ws: &mut MlpWorkspace,
        positions: &[f32],
        n: usize,
        sigma: &mut [f32],
    ) {
        self.pos_enc.encode(positions, n, &mut ws.inputs[0]);
        // Both presets compute the density from layers before it alone.
        self.mlp.forward_layers(params, ws, n, self.sigma_layer + 1);
        for (s, &r) in sigma[..n].iter_mut().zip(&ws.y[self.sigma_layer][..n]) {
            *s = softplus(r);
        }
    }

    fn backward(
        &self,
        params: &[f32],
        ws: &mut MlpWorkspace,
        n: usize,
        d_sigma: &[f32],
        d_rgb: &[f32],
        grads: &mut [f32],
    ) {
        ws.zero_grads(&self.mlp, n);
        let (sl, rl) = (self.sigma_layer, self.rgb_layer);
        let (ys, dys) = (&ws.y, &mut ws.dy);
        // softplus' = sigmoid(raw).
        for ((d, &g), &r) in dys[sl][..n].iter_mut().zip(&d_sigma[..n]).zip(&ys[sl][..n]) {
            *d = g * sigmoid(r);
        }
        for ((d, &g), &r) in dys[rl][..3 * n]
            .iter_mut()
            .zip(&d_rgb[..3 * n])
            .zip(&ys[rl][..3 * n])
        {
            let c = sigmoid(r);
            *d = g * c * (1.0 - c);
        }
        self.mlp.backward(params, ws, n, grads);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The whole field (encodings, both presets' MLPs, softplus and sigmoid) against central differences
    /// of `L = Σ a σ + Σ b rgb`, on a narrow network so every parameter is checked.
    #[test]
    fn field_gradients_match_finite_differences() {
        for preset in [MlpPreset::Course, MlpPreset::Paper] {
            let mut field = VanillaField::new(VanillaConfig {
                preset,
                width: 6,
                pos_bands: 3,
                dir_bands: 2,
            });
            // Finite differences need the f32 products.
            field.mlp.backend = crate::gemm::Backend::F32;
            let n = 5;
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            let mut params = vec![0.0; field.num_params()];
            field.init_params(&mut params, &mut rng);
            for p in params.iter_mut() {
                *p += rng.random_range(-0.2..0.2);
            }
            let pos: Vec<f32> = (0..3 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let dir: Vec<f32> = (0..3 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f32> = (0..3 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut ws = field.workspace(n);
            let (mut s, mut c) = (vec![0.0; n], vec![0.0; 3 * n]);
            let mut loss = |p: &[f32], ws: &mut MlpWorkspace| {
                field.forward(p, ws, &pos, &dir, n, &mut s, &mut c);
                s.iter().zip(&a).map(|(x, y)| (x * y) as f64).sum::<f64>()
                    + c.iter().zip(&b).map(|(x, y)| (x * y) as f64).sum::<f64>()
            };
            loss(&params, &mut ws);
            let mut grads = vec![0.0; field.num_params()];
            field.backward(&params, &mut ws, n, &a, &b, &mut grads);
            let mut ws2 = field.workspace(n);
            let h = 1e-3f32;
            for i in 0..params.len() {
                let (mut pp, mut pm) = (params.clone(), params.clone());
                pp[i] += h;
                pm[i] -= h;
                let fd = (loss(&pp, &mut ws2) - loss(&pm, &mut ws2)) / (2.0 * h as f64);
                assert!(
                    (fd - grads[i] as f64).abs() < 3e-3 * (1.0 + fd.abs()),
                    "{preset:?} param {i}: {} vs {fd}",
                    grads[i]
                );
            }
        }
    }
}
