//! Throughput of the hash-grid field on one thread: the encoding's forward and backward alone, then the
//! whole field (encoding and both networks) forward + backward, on batches of samples laid out like
//! marched rays (runs of nearby points), with the GFLOP/s of the networks' products, against the peak
//! f32 FLOP/s of this machine measured with independent FMA chains (AVX-512 where the CPU has it, else
//! AVX2 + FMA), on one core and on all.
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
    // Forward + backward of the products: 3 × 2 · weights; the encoding: 8 corners × L × F
    // multiply-adds forward and as many backward, plus the 8 weights' products.
    let weights = (field.mlp.num_params()) as f64;
    let levels = grid.config().levels as f64;
    let feats = grid.config().features_per_level as f64;
    let flop_per_sample = 6.0 * weights + levels * (2.0 * 2.0 * 8.0 * feats + 2.0 * 16.0);
    let core_peak = peak_gflops(1);
    let machine_peak = peak_gflops(std::thread::available_parallelism().map_or(1, |p| p.get()));
    let achieved = flop_per_sample * n as f64 / s / 1e9;
    println!(
        "field step: {:.0} FLOP per sample ({:.0} k network weights), {achieved:.1} GFLOP/s on one core = \
         {:.1} % of its measured peak {core_peak:.0} GFLOP/s (machine peak {machine_peak:.0})",
        flop_per_sample,
        weights / 1e3,
        100.0 * achieved / core_peak
    );
}

/// Peak f32 GFLOP/s of `threads` cores: 12 independent FMA chains per core on the widest vectors.
fn peak_gflops(threads: usize) -> f64 {
    const ITERS: usize = 20_000_000;
    let t = Instant::now();
    let flops: f64 = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..threads)
            .map(|_| sc.spawn(|| fma_chains(ITERS)))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
    });
    flops / t.elapsed().as_secs_f64() / 1e9
}

/// Runs the chains and returns the FLOPs done.
fn fma_chains(iters: usize) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked above).
            let (flops, sink) = unsafe { chains_avx512(iters) };
            std::hint::black_box(sink);
            return flops;
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            let (flops, sink) = unsafe { chains_avx2(iters) };
            std::hint::black_box(sink);
            return flops;
        }
    }
    let mut acc = [0.0f32; 8];
    for _ in 0..iters / 8 {
        for a in acc.iter_mut() {
            *a = a.mul_add(0.999, 1e-3);
        }
    }
    std::hint::black_box(acc);
    (iters / 8 * 8 * 2) as f64
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn chains_avx512(iters: usize) -> (f64, f32) {
    use std::arch::x86_64::*;
    let (a, b) = (_mm512_set1_ps(0.999), _mm512_set1_ps(1e-3));
    let mut acc = [_mm512_setzero_ps(); 12];
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let sink = acc.iter().map(|&x| _mm512_reduce_add_ps(x)).sum();
    ((iters * 12 * 16 * 2) as f64, sink)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chains_avx2(iters: usize) -> (f64, f32) {
    use std::arch::x86_64::*;
    let (a, b) = (_mm256_set1_ps(0.999), _mm256_set1_ps(1e-3));
    let mut acc = [_mm256_setzero_ps(); 12];
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut lanes = [0.0f32; 8];
    let mut sink = 0.0;
    for &x in &acc {
        // SAFETY: `lanes` holds the 8 floats the store writes.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), x) };
        sink += lanes.iter().sum::<f32>();
    }
    ((iters * 12 * 8 * 2) as f64, sink)
}
