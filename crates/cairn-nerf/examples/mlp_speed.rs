//! Throughput of one vanilla field's forward + backward on a batch, single thread, on the f32 (faer) and
//! the bf16 AMX kernels: GFLOP/s of the layer products and samples per second, then the three dense
//! products of a 256 × 256 layer alone.
//! `cargo run --release -p cairn-nerf --example mlp_speed -- [n] [iters]`.
use cairn_nerf::gemm::{self, Backend, Out, Scratch, View};
use cairn_nerf::{Field, VanillaConfig, VanillaField};
use faer::{Accum, MatMut, MatRef, Par, linalg::matmul::matmul};
use rand::SeedableRng;
use std::time::Instant;

fn field_speed(backend: Backend, n: usize, iters: usize) {
    let mut field = VanillaField::new(VanillaConfig::default());
    field.mlp.backend = backend;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut params = vec![0.0; field.num_params()];
    field.init_params(&mut params, &mut rng);
    let mut grads = vec![0.0; field.num_params()];
    let mut ws = field.workspace(n);
    let pos: Vec<f32> = (0..3 * n).map(|i| (i as f32 * 0.001).sin()).collect();
    let dir = pos.clone();
    let (mut sigma, mut rgb) = (vec![0.0; n], vec![0.0; 3 * n]);
    let (ds, dc) = (vec![0.1; n], vec![0.1; 3 * n]);
    let flops_fwd = 2.0 * (field.num_params() as f64) * n as f64;
    // Warm-up (first-use allocations, page faults).
    field.forward(&params, &mut ws, &pos, &dir, n, &mut sigma, &mut rgb);
    field.backward(&params, &mut ws, n, &ds, &dc, &mut grads);
    let t = Instant::now();
    for _ in 0..iters {
        field.forward(&params, &mut ws, &pos, &dir, n, &mut sigma, &mut rgb);
    }
    let f = t.elapsed().as_secs_f64() / iters as f64;
    let t = Instant::now();
    for _ in 0..iters {
        field.forward(&params, &mut ws, &pos, &dir, n, &mut sigma, &mut rgb);
        field.backward(&params, &mut ws, n, &ds, &dc, &mut grads);
    }
    let fb = t.elapsed().as_secs_f64() / iters as f64;
    println!(
        "{:>10} field n {n}: forward {:.2} ms ({:.1} GFLOP/s, {:.0} samples/s); forward+backward {:.2} ms ({:.1} GFLOP/s, {:.0} samples/s)",
        backend.name(),
        f * 1e3,
        flops_fwd / f / 1e9,
        n as f64 / f,
        fb * 1e3,
        3.0 * flops_fwd / fb / 1e9,
        n as f64 / fb
    );
}

/// The three products of a `k → m` layer on `n` samples: Y = X W, dX = dY Wᵀ, dW = Xᵀ dY.
fn product_speed(n: usize, k: usize, m: usize, iters: usize) {
    let x: Vec<f32> = (0..n * k)
        .map(|i| ((i * 7919) % 1000) as f32 * 1e-3 - 0.5)
        .collect();
    let w: Vec<f32> = (0..k * m)
        .map(|i| ((i * 104729) % 1000) as f32 * 1e-3 - 0.5)
        .collect();
    let dy: Vec<f32> = (0..n * m)
        .map(|i| ((i * 31) % 1000) as f32 * 1e-3 - 0.5)
        .collect();
    let mut y = vec![0.0f32; n * m];
    let mut dx = vec![0.0f32; n * k];
    let mut dw = vec![0.0f32; k * m];
    let flops = 2.0 * (n * k * m) as f64;
    let time = |f: &mut dyn FnMut()| {
        f();
        let t = Instant::now();
        for _ in 0..iters {
            f();
        }
        t.elapsed().as_secs_f64() / iters as f64
    };
    let faer = [
        time(&mut || {
            let xm = MatRef::from_column_major_slice(&x, n, k);
            let wm = MatRef::from_column_major_slice(&w, k, m);
            let ym = MatMut::from_column_major_slice_mut(&mut y, n, m);
            matmul(ym, Accum::Replace, xm, wm, 1.0f32, Par::Seq);
        }),
        time(&mut || {
            let dym = MatRef::from_column_major_slice(&dy, n, m);
            let wm = MatRef::from_column_major_slice(&w, k, m);
            let dxm = MatMut::from_column_major_slice_mut(&mut dx, n, k);
            matmul(dxm, Accum::Add, dym, wm.transpose(), 1.0f32, Par::Seq);
        }),
        time(&mut || {
            let xm = MatRef::from_column_major_slice(&x, n, k);
            let dym = MatRef::from_column_major_slice(&dy, n, m);
            let dwm = MatMut::from_column_major_slice_mut(&mut dw, k, m);
            matmul(dwm, Accum::Add, xm.transpose(), dym, 1.0f32, Par::Seq);
        }),
    ];
    let line = |name: &str, t: [f64; 3]| {
        println!(
            "{name:>10} {n}×{k}×{m}: XW {:.1} GFLOP/s, dY·Wᵀ {:.1} GFLOP/s, Xᵀ·dY {:.1} GFLOP/s",
            flops / t[0] / 1e9,
            flops / t[1] / 1e9,
            flops / t[2] / 1e9
        );
    };
    line("f32 (faer)", faer);
    if !gemm::amx_available() {
        println!("  (no AMX on this machine)");
        return;
    }
    let mut s = Scratch::default();
    let amx = [
        time(&mut || {
            let segs = [(
                View::col_major(&w, k, m, k).transpose(),
                View::col_major(&x, n, k, n).transpose(),
            )];
            let out = Out {
                dst: &mut y,
                ldc: n,
                accumulate: false,
                bias: None,
                relu: false,
            };
            gemm::product_n(&segs, m, n, out, &mut s);
        }),
        time(&mut || {
            let segs = [(
                View::col_major(&w, k, m, k),
                View::col_major(&dy, n, m, n).transpose(),
            )];
            let out = Out {
                dst: &mut dx,
                ldc: n,
                accumulate: true,
                bias: None,
                relu: false,
            };
            gemm::product_n(&segs, k, n, out, &mut s);
        }),
        time(&mut || {
            let segs = [(
                View::col_major(&dy, n, m, n).transpose(),
                View::col_major(&x, n, k, n),
            )];
            gemm::product_k(&segs, m, k, &mut dw, k, None, &mut s);
        }),
    ];
    line("bf16 AMX", amx);
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = *args.first().unwrap_or(&4096);
    let iters = *args.get(1).unwrap_or(&20);
    println!("AMX available: {}", gemm::amx_available());
    // MLP_SPEED_ONLY=amx|f32 times that field alone (for `perf`).
    let only = std::env::var("MLP_SPEED_ONLY").unwrap_or_default();
    if only != "amx" {
        field_speed(Backend::F32, n, iters);
    }
    if gemm::amx_available() && only != "f32" {
        field_speed(Backend::Amx, n, iters);
    }
    if !only.is_empty() {
        return;
    }
    product_speed(n, 256, 256, iters);
    product_speed(n, 63, 256, iters);
    product_speed(n, 64, 64, iters);
}
