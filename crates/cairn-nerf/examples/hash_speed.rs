//! Throughput of the hash-grid field on one thread: the encoding's forward and backward alone, then the
//! whole field (encoding and both networks) forward + backward, on batches of samples laid out like
//! marched rays (runs of nearby points), with the GFLOP/s of the networks' products.
//! `cargo run --release -p cairn-nerf --example hash_speed -- [n] [iters]`.
use cairn_nerf::{Field, HashField, HashFieldConfig};
use rand::{Rng, SeedableRng};
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(2048);
    let iters = args.get(1).copied().unwrap_or(200);
    let field = HashField::new(HashFieldConfig::default()).expect("default config");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut params = vec![0.0; field.num_params()];
    field.init_params(&mut params, &mut rng);
    let mut grads = vec![0.0; field.num_params()];
    // Rays of 32 samples 0.005 apart, starting anywhere in the box, as the marcher gives them.
    let mut pos = vec![0.0f32; 3 * n];
    let mut dir = vec![0.0f32; 3 * n];
    let mut i = 0;
    while i < n {
        let o: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.2..1.2));
        let d: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        for s in 0..32.min(n - i) {
            for a in 0..3 {
                pos[a * n + i] = o[a] + 0.005 * s as f32 * d[a] / l;
                dir[a * n + i] = d[a] / l;
            }
            i += 1;
        }
    }
    let grid = &field.grid;
    let unit: Vec<f32> = pos.iter().map(|p| p / 3.0 + 0.5).collect();
    let mut enc = vec![0.0f32; grid.dim() * n];
    let d_enc = vec![0.01f32; grid.dim() * n];
    let time = |label: &str, f: &mut dyn FnMut()| {
        f();
        let t = Instant::now();
        for _ in 0..iters {
            f();
        }
        let s = t.elapsed().as_secs_f64() / iters as f64;
        println!(
            "{label}: {:.3} ms per {n} samples, {:.2} M samples/s",
            1e3 * s,
            n as f64 / s / 1e6
        );
        s
    };
    time("encode forward", &mut || {
        grid.encode(&params[..grid.num_params()], &unit, n, &mut enc)
    });
    time("encode backward", &mut || {
        grid.backward(&unit, n, &d_enc, &mut grads[..grid.num_params()])
    });
    let mut ws = field.workspace(n);
    let (mut sigma, mut rgb) = (vec![0.0; n], vec![0.0; 3 * n]);
    let (ds, dc) = (vec![0.1; n], vec![0.1; 3 * n]);
    time("density only", &mut || {
        field.density(&params, &mut ws, &pos, n, &mut sigma)
    });
    let s = time("field forward + backward", &mut || {
        field.forward(&params, &mut ws, &pos, &dir, n, &mut sigma, &mut rgb);
        field.backward(&params, &mut ws, n, &ds, &dc, &mut grads);
    });
    // Forward + backward of the products: 3 × 2 · weights · n.
    let weights = (field.mlp.num_params()) as f64;
    println!(
        "networks: {:.0} k weights, {:.1} GFLOP/s over the whole field step",
        weights / 1e3,
        6.0 * weights * n as f64 / s / 1e9
    );
}
