//! The hash-grid radiance field (Instant-NGP): a [`HashGrid`] encoding of the position into a density
//! network of one hidden layer whose first output is the log-density and whose outputs together are the
//! geometry features, and a colour network of two hidden layers on those features and the spherical
//! harmonics of the direction ([`crate::sh`]). Parameters: the grid's table first, then the two networks.
//! Samples outside the scene's box `[-bound, bound]³` have zero density.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::NerfError;
use crate::fastmath::{self, sigmoid};
use crate::field::Field;
use crate::gemm::Backend;
use crate::hash_grid::{HashGrid, HashGridConfig};
use crate::mlp::{Act, LayerSpec, Mlp, MlpWorkspace, Src};
use crate::sh::{SH_DIM, sh_encode};

/// Settings of the hash-grid field; the defaults are Instant-NGP's NeRF network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HashFieldConfig {
    pub grid: HashGridConfig,
    /// Width of the hidden layers (64).
    pub hidden: usize,
    /// Outputs of the density network, the log-density included (16).
    pub geo_features: usize,
    /// Half the side of the scene's box, centred at the origin, in scene units.
    pub bound: f32,
}

impl Default for HashFieldConfig {
    fn default() -> Self {
        Self {
            grid: HashGridConfig::default(),
            hidden: 64,
            geo_features: 16,
            bound: 1.5,
        }
    }
}

#[derive(Clone, Debug)]
pub struct HashField {
    pub config: HashFieldConfig,
    pub grid: HashGrid,
    pub mlp: Mlp,
}

/// Layers of the two networks in the [`Mlp`]: the density output and the colour output.
const DENSITY_LAYER: usize = 1;
const RGB_LAYER: usize = 4;

impl HashField {
    pub fn new(config: HashFieldConfig) -> Result<Self, NerfError> {
        if !(config.bound.is_finite() && config.bound > 0.0) {
            return Err(NerfError::config("bound", "must be finite and positive"));
        }
        if config.hidden == 0 || config.geo_features == 0 {
            return Err(NerfError::config(
                "hidden",
                "hidden and geo_features must be at least 1",
            ));
        }
        let grid = HashGrid::new(config.grid.clone())?;
        let h = config.hidden;
        let layer = |sources: Vec<Src>, out, act| LayerSpec { sources, out, act };
        let mut mlp = Mlp::new(
            vec![grid.dim(), SH_DIM],
            vec![
                layer(vec![Src::Input(0)], h, Act::Relu),
                layer(vec![Src::Layer(0)], config.geo_features, Act::None),
                layer(vec![Src::Layer(1), Src::Input(1)], h, Act::Relu),
                layer(vec![Src::Layer(2)], h, Act::Relu),
                layer(vec![Src::Layer(3)], 3, Act::None),
            ],
        );
        // The 64-wide products are small next to the hash encoding, and with the AMX path the field
        // trained slower on lego (24 vs 30 steps in a minute, BENCHMARKS.md): keep them on f32.
        mlp.backend = Backend::F32;
        Ok(Self { config, grid, mlp })
    }

    fn split<'a>(&self, params: &'a [f32]) -> (&'a [f32], &'a [f32]) {
        params.split_at(self.grid.num_params())
    }

    /// The grid encoding of `n` positions into the density network's input, and which are in the box.
    fn encode_positions(
        &self,
        grid_params: &[f32],
        ws: &mut HashFieldWorkspace,
        positions: &[f32],
        n: usize,
    ) {
        let half = 0.5 / self.config.bound;
        for (u, &p) in ws.unit[..3 * n].iter_mut().zip(&positions[..3 * n]) {
            *u = p * half + 0.5;
        }
        for i in 0..n {
            ws.inside[i] = (0..3).all(|k| (0.0..=1.0).contains(&ws.unit[k * n + i]));
        }
        self.grid
            .encode(grid_params, &ws.unit, n, &mut ws.mlp.inputs[0]);
    }

    /// `σ = exp(raw)` inside the box, 0 outside, into `ws.sigma` and `sigma`.
    fn densities(ws: &mut HashFieldWorkspace, n: usize, sigma: &mut [f32]) {
        let raw = &ws.mlp.y[DENSITY_LAYER][..n];
        for i in 0..n {
            let s = if ws.inside[i] { trunc_exp(raw[i]) } else { 0.0 };
            ws.sigma[i] = s;
            sigma[i] = s;
        }
    }
}

/// Buffers of one batch: the networks' and the positions in the grid's unit cube.
#[derive(Clone, Debug)]
pub struct HashFieldWorkspace {
    mlp: MlpWorkspace,
    unit: Vec<f32>,
    inside: Vec<bool>,
    sigma: Vec<f32>,
}

/// `exp` with its argument capped, so that one large raw value cannot overflow the renderer.
#[inline]
fn trunc_exp(x: f32) -> f32 {
    fastmath::exp(x.min(15.0))
}

impl Field for HashField {
    type Workspace = HashFieldWorkspace;

    fn num_params(&self) -> usize {
        self.grid.num_params() + self.mlp.num_params()
    }

    fn init_params(&self, params: &mut [f32], rng: &mut ChaCha8Rng) {
        let (grid, mlp) = params.split_at_mut(self.grid.num_params());
        self.grid.init_params(grid, rng);
        self.mlp.init_params(mlp, rng);
    }

    fn workspace(&self, capacity: usize) -> HashFieldWorkspace {
        let mut mlp = MlpWorkspace::new(&self.mlp, capacity);
        mlp.want_input_grad[0] = true;
        HashFieldWorkspace {
            mlp,
            unit: vec![0.0; 3 * capacity],
            inside: vec![false; capacity],
            sigma: vec![0.0; capacity],
        }
    }

    fn forward(
        &self,
        params: &[f32],
        ws: &mut HashFieldWorkspace,
        positions: &[f32],
        dirs: &[f32],
        n: usize,
        sigma: &mut [f32],
        rgb: &mut [f32],
    ) {
        let (grid_params, mlp_params) = self.split(params);
        self.encode_positions(grid_params, ws, positions, n);
        sh_encode(dirs, n, &mut ws.mlp.inputs[1]);
        self.mlp.forward(mlp_params, &mut ws.mlp, n);
        Self::densities(ws, n, sigma);
        for (c, &r) in rgb[..3 * n].iter_mut().zip(&ws.mlp.y[RGB_LAYER][..3 * n]) {
            *c = sigmoid(r);
        }
    }

    fn density(
        &self,
        params: &[f32],
        ws: &mut HashFieldWorkspace,
        positions: &[f32],
        n: usize,
        sigma: &mut [f32],
    ) {
        let (grid_params, mlp_params) = self.split(params);
        self.encode_positions(grid_params, ws, positions, n);
        self.mlp
            .forward_layers(mlp_params, &mut ws.mlp, n, DENSITY_LAYER + 1);
        Self::densities(ws, n, sigma);
    }

    fn backward(
        &self,
        params: &[f32],
        ws: &mut HashFieldWorkspace,
        n: usize,
        d_sigma: &[f32],
        d_rgb: &[f32],
        grads: &mut [f32],
    ) {
        let (_, mlp_params) = self.split(params);
        ws.mlp.zero_grads(&self.mlp, n);
        {
            let raw = &ws.mlp.y[DENSITY_LAYER][..n];
            let d = &mut ws.mlp.dy[DENSITY_LAYER][..n];
            for i in 0..n {
                // exp' = exp below the cap; nothing above it or outside the box.
                d[i] = if ws.inside[i] && raw[i] < 15.0 {
                    d_sigma[i] * ws.sigma[i]
                } else {
                    0.0
                };
            }
        }
        let (ys, dys) = (&ws.mlp.y, &mut ws.mlp.dy);
        for ((d, &g), &r) in dys[RGB_LAYER][..3 * n]
            .iter_mut()
            .zip(&d_rgb[..3 * n])
            .zip(&ys[RGB_LAYER][..3 * n])
        {
            let c = sigmoid(r);
            *d = g * c * (1.0 - c);
        }
        let (grid_grads, mlp_grads) = grads.split_at_mut(self.grid.num_params());
        self.mlp.backward(mlp_params, &mut ws.mlp, n, mlp_grads);
        self.grid
            .backward(&ws.unit, n, &ws.mlp.d_inputs[0], grid_grads);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn small() -> HashField {
        let mut field = HashField::new(HashFieldConfig {
            grid: HashGridConfig {
                levels: 4,
                features_per_level: 2,
                log2_table_size: 8,
                base_resolution: 2,
                finest_resolution: 16,
            },
            hidden: 8,
            geo_features: 4,
            bound: 1.0,
        })
        .unwrap();
        // Finite differences need the f32 products.
        field.mlp.backend = Backend::F32;
        field
    }

    /// A scalar loss of the outputs with fixed random weights, and its gradients.
    fn loss(field: &HashField, params: &[f32], pos: &[f32], dirs: &[f32], n: usize) -> f64 {
        let mut ws = field.workspace(n);
        let (mut sigma, mut rgb) = (vec![0.0; n], vec![0.0; 3 * n]);
        field.forward(params, &mut ws, pos, dirs, n, &mut sigma, &mut rgb);
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let mut l = 0.0;
        for s in &sigma {
            l += rng.random_range(-1.0..1.0f64) * *s as f64;
        }
        for c in &rgb {
            l += rng.random_range(-1.0..1.0f64) * *c as f64;
        }
        l
    }

    #[test]
    fn gradients_match_finite_differences() {
        let field = small();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut params = vec![0.0f32; field.num_params()];
        field.init_params(&mut params, &mut rng);
        // Larger table values than the ±1e-4 start, so that every path carries signal.
        let g = field.grid.num_params();
        for p in &mut params[..g] {
            *p = rng.random_range(-0.5..0.5);
        }
        let n = 16;
        let pos: Vec<f32> = (0..3 * n).map(|_| rng.random_range(-0.9..0.9)).collect();
        let mut dirs = vec![0.0f32; 3 * n];
        for i in 0..n {
            let v: [f32; 3] = [rng.random(), rng.random(), rng.random()];
            let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            for k in 0..3 {
                dirs[k * n + i] = v[k] / norm;
            }
        }
        // Analytic gradient.
        let mut ws = field.workspace(n);
        let (mut sigma, mut rgb) = (vec![0.0; n], vec![0.0; 3 * n]);
        field.forward(&params, &mut ws, &pos, &dirs, n, &mut sigma, &mut rgb);
        let mut wrng = ChaCha8Rng::seed_from_u64(99);
        let d_sigma: Vec<f32> = (0..n)
            .map(|_| wrng.random_range(-1.0..1.0f64) as f32)
            .collect();
        let d_rgb: Vec<f32> = (0..3 * n)
            .map(|_| wrng.random_range(-1.0..1.0f64) as f32)
            .collect();
        let mut grads = vec![0.0f32; field.num_params()];
        field.backward(&params, &mut ws, n, &d_sigma, &d_rgb, &mut grads);
        // Central differences on table entries the samples touch and on network weights.
        let mut agree = 0;
        let touched = |r: std::ops::Range<usize>| {
            r.filter(|&i| grads[i].abs() > 1e-3)
                .step_by(3)
                .take(30)
                .collect::<Vec<_>>()
        };
        let mut picks = touched(0..g);
        picks.extend(touched(g..field.num_params()));
        assert!(picks.iter().any(|&i| i < g) && picks.iter().any(|&i| i >= g));
        for &i in &picks {
            let h = 1e-3f32;
            let mut p = params.clone();
            p[i] += h;
            let up = loss(&field, &p, &pos, &dirs, n);
            p[i] -= 2.0 * h;
            let down = loss(&field, &p, &pos, &dirs, n);
            let numeric = (up - down) / (2.0 * h as f64);
            let analytic = grads[i] as f64;
            if (numeric - analytic).abs() < 2e-2 * analytic.abs().max(0.05) {
                agree += 1;
            } else {
                eprintln!("param {i}: analytic {analytic}, numeric {numeric}");
            }
        }
        // A ReLU kink within the step can spoil a few central differences; a wrong path spoils them all.
        assert!(
            agree as f64 >= 0.9 * picks.len() as f64 && picks.len() >= 40,
            "{agree} of {} gradients agree",
            picks.len()
        );
    }

    #[test]
    fn outside_the_box_is_empty() {
        let field = small();
        let mut params = vec![0.0f32; field.num_params()];
        field.init_params(&mut params, &mut ChaCha8Rng::seed_from_u64(1));
        let n = 2;
        // x of sample 0 inside, of sample 1 outside; y = z = 0.
        let pos = vec![0.5, 1.5, 0.0, 0.0, 0.0, 0.0];
        let dirs = vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0];
        let mut ws = field.workspace(n);
        let (mut sigma, mut rgb) = (vec![0.0; n], vec![0.0; 3 * n]);
        field.forward(&params, &mut ws, &pos, &dirs, n, &mut sigma, &mut rgb);
        assert!(sigma[0] > 0.0);
        assert_eq!(sigma[1], 0.0);
        assert!(rgb.iter().all(|c| (0.0..=1.0).contains(c)));
    }
}
