//! Throughput of one vanilla field's forward + backward on a batch, single thread: GFLOP/s of the layer
//! products and samples per second. `cargo run --release -p cairn-nerf --example mlp_speed -- [n] [iters]`.
use cairn_nerf::{Field, VanillaConfig, VanillaField};
use rand::SeedableRng;
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = *args.first().unwrap_or(&4096);
    let iters = *args.get(1).unwrap_or(&20);
    let field = VanillaField::new(VanillaConfig::default());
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
        "n {n}: forward {:.2} ms ({:.1} GFLOP/s, {:.0} samples/s); forward+backward {:.2} ms ({:.1} GFLOP/s, {:.0} samples/s)",
        f * 1e3,
        flops_fwd / f / 1e9,
        n as f64 / f,
        fb * 1e3,
        3.0 * flops_fwd / fb / 1e9,
        n as f64 / fb
    );
}
