//! Training speed of the default hash + occupancy model against the number of logical workers and of
//! threads: steps per second on a procedural sphere seen by 16 cameras of 100 × 100 pixels.
//! On a shared machine the wall-clock figure moves with the other load; the CPU seconds per step (from
//! `/proc/self/stat`, Linux) move less.
//! `cargo run --release -p cairn-nerf --example worker_speed -- [workers] [threads] [steps]`.
use std::time::Instant;

use cairn_core::{Camera, CameraId, CameraModel, Vector3};
use cairn_nerf::{
    Engine, MarchConfig, ModelKind, NerfConfig, NerfModel, PixelRays, SamplerKind, look_at,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let workers = args.first().copied().unwrap_or(8);
    let threads = args.get(1).copied().unwrap_or(2);
    let steps = args.get(2).copied().unwrap_or(40);
    let cfg = NerfConfig {
        model: ModelKind::Hash,
        sampler: SamplerKind::Occupancy,
        shared_field: true,
        scene_bound: Some(1.0),
        near: 1.0,
        far: 5.0,
        march: MarchConfig::default(),
        workers,
        ..NerfConfig::default()
    };
    let size = 100u64;
    let mut views = Vec::new();
    for k in 0..16 {
        let az = (k as f64 * 22.5).to_radians();
        let c = 3.0 * Vector3::new(az.cos(), az.sin(), 0.3);
        let pose = look_at(&c, &Vector3::zeros(), &Vector3::z()).ok_or("pose")?;
        let f = 120.0;
        let cam = Camera::new(
            CameraId(1),
            CameraModel::Pinhole,
            size,
            size,
            vec![f, f, 50.0, 50.0],
        )?;
        // A sphere-ish blob: colour by pixel, so the field has something to fit.
        let rgb: Vec<f32> = (0..size * size)
            .flat_map(|p| {
                let (x, y) = ((p % size) as f32 / 100.0, (p / size) as f32 / 100.0);
                let r = ((x - 0.5).powi(2) + (y - 0.5).powi(2)).sqrt();
                if r < 0.3 {
                    [x, y, 0.5]
                } else {
                    [1.0, 1.0, 1.0]
                }
            })
            .collect();
        views.push((cam, pose, rgb));
    }
    let rays = PixelRays::new(views, cfg.near, cfg.far, cfg.scene_bound);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    pool.install(|| -> Result<(), cairn_nerf::NerfError> {
        let mut engine = Engine::new(NerfModel::hash(cfg)?);
        // Warm up past the occupancy grid's full updates.
        for _ in 0..10 {
            engine.train_step_from(&rays, None);
        }
        let (t, cpu0) = (Instant::now(), cpu_seconds());
        for _ in 0..steps {
            engine.train_step_from(&rays, None);
        }
        let s = t.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu0;
        println!(
            "{workers} workers, {threads} threads: {:.2} steps/s ({steps} steps in {s:.1} s), {:.3} CPU s per step",
            steps as f64 / s,
            cpu / steps as f64
        );
        Ok(())
    })?;
    Ok(())
}

/// User + system CPU seconds of this process so far (NaN where `/proc/self/stat` is unreadable).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th of them.
    let after = stat.rsplit(')').next().unwrap_or("");
    let ticks: Vec<f64> = after
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|x| x.parse().ok())
        .collect();
    // Linux reports clock ticks of 1/100 s.
    ticks.iter().sum::<f64>() / 100.0
}
