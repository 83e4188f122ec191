//! Fully connected networks with hand-written forward and backward passes on column-major `f32` batches.
//!
//! A network is a list of layers evaluated in order; each layer reads one or more sources (the network's
//! inputs or earlier layers' outputs), so skip connections and late inputs (the viewing direction) are a
//! sum of products `Y = Σ_s X_s W_s + b` with no concatenation copies. Every buffer is column-major
//! `n × width` with leading dimension `n`: matrix products go to faer's GEMM (`Par::Seq`: parallelism is
//! one batch share per logical worker, above this level), bias, activations and column sums are contiguous loops.
//!
//! Parameters are one flat `&[f32]` (per layer: each source's `in_s × out` column-major weight block, then
//! the bias) and gradients another of the same layout; the workspace holds activations only. Nothing here
//! allocates after [`MlpWorkspace::new`].

use faer::{Accum, MatMut, MatRef, Par, linalg::matmul::matmul};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::gemm::{self, Backend, Out, View};

/// Layers narrower than this stay on the f32 path (a 1- or 3-wide head would be mostly tile padding).
const AMX_MIN_OUT: usize = 16;
/// Sources per layer the AMX path takes in one product.
const MAX_SOURCES: usize = 4;

const EMPTY: View<'static> = View {
    data: &[],
    mask: None,
    rows: 0,
    cols: 0,
    rs: 1,
    cs: 1,
};

/// Where a layer reads from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Src {
    /// The network's input `i`.
    Input(usize),
    /// The output of an earlier layer.
    Layer(usize),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    None,
    Relu,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LayerSpec {
    pub sources: Vec<Src>,
    pub out: usize,
    pub act: Act,
}

/// A network: input widths and layers, with the parameter offsets worked out.
#[derive(Clone, Debug)]
pub struct Mlp {
    pub inputs: Vec<usize>,
    pub layers: Vec<LayerSpec>,
    /// Per layer: the offset of each source's weight block, then of the bias.
    offsets: Vec<(Vec<usize>, usize)>,
    num_params: usize,
    /// The products' kernels: [`Backend::auto`] unless set.
    pub backend: Backend,
}

impl Mlp {
    /// # Panics
    /// When a layer reads a later layer or a missing input (a programmer error in a preset).
    pub fn new(inputs: Vec<usize>, layers: Vec<LayerSpec>) -> Self {
        let mut offsets = Vec::with_capacity(layers.len());
        let mut off = 0;
        for (k, l) in layers.iter().enumerate() {
            let mut w = Vec::with_capacity(l.sources.len());
            for s in &l.sources {
                let width = match *s {
                    Src::Input(i) => inputs[i],
                    Src::Layer(j) => {
                        assert!(j < k, "layer {k} reads later layer {j}");
                        layers[j].out
                    }
                };
                w.push(off);
                off += width * l.out;
            }
            offsets.push((w, off));
            off += l.out;
        }
        Self {
            inputs,
            layers,
            offsets,
            num_params: off,
            backend: Backend::auto(),
        }
    }

    pub fn num_params(&self) -> usize {
        self.num_params
    }

    fn src_width(&self, s: Src) -> usize {
        match s {
            Src::Input(i) => self.inputs[i],
            Src::Layer(j) => self.layers[j].out,
        }
    }

    /// He-uniform weights (right for ReLU), zero biases.
    pub fn init_params(&self, params: &mut [f32], rng: &mut ChaCha8Rng) {
        for (l, (w_offs, b_off)) in self.layers.iter().zip(&self.offsets) {
            let fan_in: usize = l.sources.iter().map(|&s| self.src_width(s)).sum();
            let bound = (6.0 / fan_in as f32).sqrt();
            for (&s, &o) in l.sources.iter().zip(w_offs) {
                let len = self.src_width(s) * l.out;
                for p in &mut params[o..o + len] {
                    *p = rng.random_range(-bound..bound);
                }
            }
            params[*b_off..*b_off + l.out].fill(0.0);
        }
    }

    /// Forward pass over `n ≤ ws.capacity` samples whose inputs are in `ws.inputs`.
    pub fn forward(&self, params: &[f32], ws: &mut MlpWorkspace, n: usize) {
        self.forward_layers(params, ws, n, self.layers.len());
    }

    /// The forward pass of the first `count` layers only (a density head that does not need the
    /// colour layers after it).
    pub fn forward_layers(&self, params: &[f32], ws: &mut MlpWorkspace, n: usize, count: usize) {
        debug_assert!(n <= ws.capacity);
        for (k, l) in self.layers.iter().enumerate().take(count) {
            let (w_offs, b_off) = &self.offsets[k];
            let (done, rest) = ws.y.split_at_mut(k);
            let y = &mut rest[0][..l.out * n];
            let bias = &params[*b_off..*b_off + l.out];
            if self.use_amx(l) {
                let mut segs = [(EMPTY, EMPTY); MAX_SOURCES];
                for ((seg, &s), &o) in segs.iter_mut().zip(&l.sources).zip(w_offs) {
                    let width = self.src_width(s);
                    let x: &[f32] = match s {
                        Src::Input(i) => &ws.inputs[i][..width * n],
                        Src::Layer(j) => &done[j][..width * n],
                    };
                    let w = &params[o..o + width * l.out];
                    *seg = (
                        View::col_major(w, width, l.out, width).transpose(),
                        View::col_major(x, n, width, n).transpose(),
                    );
                }
                let out = Out {
                    dst: y,
                    ldc: n,
                    accumulate: false,
                    bias: Some(bias),
                    relu: l.act == Act::Relu,
                };
                gemm::product_n(&segs[..l.sources.len()], l.out, n, out, &mut ws.scratch);
                continue;
            }
            for (j, col) in y.chunks_exact_mut(n).enumerate() {
                col.fill(bias[j]);
            }
            for (&s, &o) in l.sources.iter().zip(w_offs) {
                let width = self.src_width(s);
                let x: &[f32] = match s {
                    Src::Input(i) => &ws.inputs[i][..width * n],
                    Src::Layer(j) => &done[j][..width * n],
                };
                let w =
                    MatRef::from_column_major_slice(&params[o..o + width * l.out], width, l.out);
                let xm = MatRef::from_column_major_slice(x, n, width);
                let ym = MatMut::from_column_major_slice_mut(y, n, l.out);
                matmul(ym, Accum::Add, xm, w, 1.0f32, Par::Seq);
            }
            if l.act == Act::Relu {
                for v in y.iter_mut() {
                    *v = v.max(0.0);
                }
            }
        }
    }

    fn use_amx(&self, l: &LayerSpec) -> bool {
        self.backend == Backend::Amx && l.out >= AMX_MIN_OUT && l.sources.len() <= MAX_SOURCES
    }

    /// Backward pass: `ws.dy[k]` of the output layers must hold `dL/dy`, every other `dy` zero (see
    /// [`MlpWorkspace::zero_grads`]). Accumulates `dL/dθ` into `grads` and, for inputs marked in
    /// `ws.want_input_grad`, `dL/dx` into `ws.d_inputs`.
    pub fn backward(&self, params: &[f32], ws: &mut MlpWorkspace, n: usize, grads: &mut [f32]) {
        for k in (0..self.layers.len()).rev() {
            let l = &self.layers[k];
            let (w_offs, b_off) = &self.offsets[k];
            let mut dz = std::mem::take(&mut ws.dy[k]);
            let dzs = &mut dz[..l.out * n];
            if self.use_amx(l) {
                let y = &ws.y[k][..l.out * n];
                let mask = (l.act == Act::Relu).then_some(y);
                let mut dzv = View::col_major(dzs, n, l.out, n);
                if let Some(m) = mask {
                    dzv = dzv.masked(m);
                }
                for (si, (&s, &o)) in l.sources.iter().zip(w_offs).enumerate() {
                    let width = self.src_width(s);
                    let x: &[f32] = match s {
                        Src::Input(i) => &ws.inputs[i][..width * n],
                        Src::Layer(j) => &ws.y[j][..width * n],
                    };
                    let segs = [(dzv.transpose(), View::col_major(x, n, width, n))];
                    // The weight block comes before the bias: split to borrow both.
                    let (head, tail) = grads.split_at_mut(*b_off);
                    let gw = &mut head[o..o + width * l.out];
                    // The bias gradient (Σ over samples of dz) is read in the first source's pass.
                    let gb = (si == 0).then(|| &mut tail[..l.out]);
                    gemm::product_k(&segs, l.out, width, gw, width, gb, &mut ws.scratch);
                    let dx: Option<&mut [f32]> = match s {
                        Src::Layer(j) => Some(&mut ws.dy[j][..width * n]),
                        Src::Input(i) if ws.want_input_grad[i] => {
                            Some(&mut ws.d_inputs[i][..width * n])
                        }
                        Src::Input(_) => None,
                    };
                    if let Some(dx) = dx {
                        let w = &params[o..o + width * l.out];
                        let segs = [(View::col_major(w, width, l.out, width), dzv.transpose())];
                        let out = Out {
                            dst: dx,
                            ldc: n,
                            accumulate: true,
                            bias: None,
                            relu: false,
                        };
                        gemm::product_n(&segs, width, n, out, &mut ws.scratch);
                    }
                }
                ws.dy[k] = dz;
                continue;
            }
            if l.act == Act::Relu {
                let y = &ws.y[k][..l.out * n];
                for (d, &v) in dzs.iter_mut().zip(y) {
                    if v <= 0.0 {
                        *d = 0.0;
                    }
                }
            }
            let gb = &mut grads[*b_off..*b_off + l.out];
            for (j, col) in dzs.chunks_exact(n).enumerate() {
                gb[j] += gemm::col_sum(col, None);
            }
            let dzm = MatRef::from_column_major_slice(&dzs[..], n, l.out);
            for (&s, &o) in l.sources.iter().zip(w_offs) {
                let width = self.src_width(s);
                let x: &[f32] = match s {
                    Src::Input(i) => &ws.inputs[i][..width * n],
                    Src::Layer(j) => &ws.y[j][..width * n],
                };
                let xm = MatRef::from_column_major_slice(x, n, width);
                let gw = MatMut::from_column_major_slice_mut(
                    &mut grads[o..o + width * l.out],
                    width,
                    l.out,
                );
                matmul(gw, Accum::Add, xm.transpose(), dzm, 1.0f32, Par::Seq);
                let w =
                    MatRef::from_column_major_slice(&params[o..o + width * l.out], width, l.out);
                let dx: Option<&mut [f32]> = match s {
                    Src::Layer(j) => Some(&mut ws.dy[j][..width * n]),
                    Src::Input(i) if ws.want_input_grad[i] => {
                        Some(&mut ws.d_inputs[i][..width * n])
                    }
                    Src::Input(_) => None,
                };
                if let Some(dx) = dx {
                    let dxm = MatMut::from_column_major_slice_mut(dx, n, width);
                    matmul(dxm, Accum::Add, dzm, w.transpose(), 1.0f32, Par::Seq);
                }
            }
            ws.dy[k] = dz;
        }
    }
}

/// Activations and their gradients for up to `capacity` samples.
#[derive(Clone, Debug)]
pub struct MlpWorkspace {
    pub capacity: usize,
    pub inputs: Vec<Vec<f32>>,
    pub d_inputs: Vec<Vec<f32>>,
    pub want_input_grad: Vec<bool>,
    /// Layer outputs (after the activation).
    pub y: Vec<Vec<f32>>,
    pub dy: Vec<Vec<f32>>,
    /// Packing buffers of the AMX products.
    pub scratch: gemm::Scratch,
}

impl MlpWorkspace {
    pub fn new(mlp: &Mlp, capacity: usize) -> Self {
        Self {
            capacity,
            inputs: mlp
                .inputs
                .iter()
                .map(|&w| vec![0.0; w * capacity])
                .collect(),
            d_inputs: mlp
                .inputs
                .iter()
                .map(|&w| vec![0.0; w * capacity])
                .collect(),
            want_input_grad: vec![false; mlp.inputs.len()],
            y: mlp
                .layers
                .iter()
                .map(|l| vec![0.0; l.out * capacity])
                .collect(),
            dy: mlp
                .layers
                .iter()
                .map(|l| vec![0.0; l.out * capacity])
                .collect(),
            scratch: gemm::Scratch::default(),
        }
    }

    /// Zeroes the first `n` rows of every gradient buffer.
    pub fn zero_grads(&mut self, mlp: &Mlp, n: usize) {
        for (d, l) in self.dy.iter_mut().zip(&mlp.layers) {
            d[..l.out * n].fill(0.0);
        }
        for ((d, &w), &want) in self
            .d_inputs
            .iter_mut()
            .zip(&mlp.inputs)
            .zip(&self.want_input_grad)
        {
            if want {
                d[..w * n].fill(0.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Every parameter and input gradient of a network with a skip connection and two inputs, against
    /// central differences of `L = Σ g ⊙ y_out` (in f64 accumulation of the f32 network).
    #[test]
    fn gradients_match_finite_differences() {
        let mut mlp = Mlp::new(
            vec![4, 3],
            vec![
                LayerSpec {
                    sources: vec![Src::Input(0)],
                    out: 6,
                    act: Act::Relu,
                },
                LayerSpec {
                    sources: vec![Src::Layer(0), Src::Input(0)],
                    out: 5,
                    act: Act::Relu,
                },
                LayerSpec {
                    sources: vec![Src::Layer(1)],
                    out: 1,
                    act: Act::None,
                },
                LayerSpec {
                    sources: vec![Src::Layer(1), Src::Input(1)],
                    out: 2,
                    act: Act::None,
                },
            ],
        );
        mlp.backend = Backend::F32;
        let n = 7;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut params = vec![0.0; mlp.num_params()];
        mlp.init_params(&mut params, &mut rng);
        for p in params.iter_mut() {
            *p += rng.random_range(-0.1..0.1);
        }
        let mut ws = MlpWorkspace::new(&mlp, n);
        ws.want_input_grad = vec![true, true];
        let x0: Vec<f32> = (0..4 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let x1: Vec<f32> = (0..3 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let g2: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let g3: Vec<f32> = (0..2 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let loss = |p: &[f32], a: &[f32], b: &[f32], ws: &mut MlpWorkspace| {
            ws.inputs[0].copy_from_slice(a);
            ws.inputs[1].copy_from_slice(b);
            mlp.forward(p, ws, n);
            let l2: f64 = ws.y[2].iter().zip(&g2).map(|(y, g)| (y * g) as f64).sum();
            let l3: f64 = ws.y[3].iter().zip(&g3).map(|(y, g)| (y * g) as f64).sum();
            l2 + l3
        };
        loss(&params, &x0, &x1, &mut ws);
        ws.zero_grads(&mlp, n);
        ws.dy[2].copy_from_slice(&g2);
        ws.dy[3].copy_from_slice(&g3);
        let mut grads = vec![0.0; mlp.num_params()];
        mlp.backward(&params, &mut ws, n, &mut grads);
        let (dx0, dx1) = (ws.d_inputs[0].clone(), ws.d_inputs[1].clone());
        let h = 1e-3f32;
        let mut ws2 = MlpWorkspace::new(&mlp, n);
        for i in 0..params.len() {
            let (mut pp, mut pm) = (params.clone(), params.clone());
            pp[i] += h;
            pm[i] -= h;
            let fd =
                (loss(&pp, &x0, &x1, &mut ws2) - loss(&pm, &x0, &x1, &mut ws2)) / (2.0 * h as f64);
            assert!(
                (fd - grads[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                "param {i}: {} vs {fd}",
                grads[i]
            );
        }
        for i in 0..x0.len() {
            let (mut a, mut b) = (x0.clone(), x0.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (loss(&params, &a, &x1, &mut ws2) - loss(&params, &b, &x1, &mut ws2))
                / (2.0 * h as f64);
            assert!(
                (fd - dx0[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                "x0 {i}: {} vs {fd}",
                dx0[i]
            );
        }
        for i in 0..x1.len() {
            let (mut a, mut b) = (x1.clone(), x1.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (loss(&params, &x0, &a, &mut ws2) - loss(&params, &x0, &b, &mut ws2))
                / (2.0 * h as f64);
            assert!(
                (fd - dx1[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                "x1 {i}: {} vs {fd}",
                dx1[i]
            );
        }
    }

    /// The AMX path against the f32 path on a course-like network (two sources, 63/27-wide inputs, a
    /// 1-wide and a 3-wide head on the f32 path, ReLU masks): no further from it than the f32 path itself
    /// moves when the parameters are perturbed at bf16's precision.
    #[test]
    fn amx_matches_f32_path() {
        if !gemm::amx_available() {
            eprintln!("no AMX on this machine: skipping");
            return;
        }
        let relu = |sources, out| LayerSpec {
            sources,
            out,
            act: Act::Relu,
        };
        let mut mlp = Mlp::new(
            vec![63, 27],
            vec![
                relu(vec![Src::Input(0)], 64),
                relu(vec![Src::Layer(0)], 48),
                LayerSpec {
                    sources: vec![Src::Layer(1)],
                    out: 1,
                    act: Act::None,
                },
                relu(vec![Src::Layer(1), Src::Input(1)], 64),
                LayerSpec {
                    sources: vec![Src::Layer(3)],
                    out: 3,
                    act: Act::None,
                },
            ],
        );
        let n = 300;
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut params = vec![0.0; mlp.num_params()];
        mlp.init_params(&mut params, &mut rng);
        for p in params.iter_mut() {
            *p += rng.random_range(-0.05..0.05);
        }
        let x0: Vec<f32> = (0..63 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let x1: Vec<f32> = (0..27 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let g2: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let g4: Vec<f32> = (0..3 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let params0 = params.clone();
        let mut run = |backend, noise: f32| {
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let params: Vec<f32> = params0
                .iter()
                .map(|p| p * (1.0 + noise * rng.random_range(-1.0..1.0f32)))
                .collect();
            mlp.backend = backend;
            let mut ws = MlpWorkspace::new(&mlp, n);
            ws.want_input_grad = vec![true, true];
            ws.inputs[0].copy_from_slice(&x0);
            ws.inputs[1].copy_from_slice(&x1);
            mlp.forward(&params, &mut ws, n);
            ws.zero_grads(&mlp, n);
            ws.dy[2].copy_from_slice(&g2);
            ws.dy[4].copy_from_slice(&g4);
            let mut grads = vec![0.0; mlp.num_params()];
            mlp.backward(&params, &mut ws, n, &mut grads);
            (
                ws.y[2].clone(),
                ws.y[4].clone(),
                grads,
                ws.d_inputs[0].clone(),
            )
        };
        let (s32, c32, g32, d32) = run(Backend::F32, 0.0);
        let (s16, c16, g16, d16) = run(Backend::Amx, 0.0);
        let (sp, cp, gp, dp) = run(Backend::F32, 1.0 / 256.0);
        // Relative RMS difference. Gradients through ReLUs and sums with cancellation are ill-conditioned
        // (the first layers' weight gradients move by ~10 % when the parameters move by 2^-8), so the
        // yardstick is the f32 path on parameters perturbed by a relative 2^-8 (bf16's rounding).
        let rel = |a: &[f32], b: &[f32]| {
            let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
            let den: f64 = a.iter().map(|x| (*x as f64).powi(2)).sum();
            (num / den.max(1e-30)).sqrt()
        };
        for (name, a, b, p) in [
            ("sigma", &s32, &s16, &sp),
            ("rgb", &c32, &c16, &cp),
            ("grads", &g32, &g16, &gp),
            ("d_input", &d32, &d16, &dp),
        ] {
            let (e, e_ref) = (rel(a, b), rel(a, p));
            assert!(
                e < 1.5 * e_ref + 1e-3,
                "{name}: AMX differs by {e} (relative RMS), perturbed f32 by {e_ref}"
            );
        }
    }
}
