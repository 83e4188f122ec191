//! End to end on a procedural scene: a sphere coloured by its normal, seen by a ring of small cameras
//! over a white background, trained for a few hundred steps; PSNR on a view between the training ones.

use std::time::Instant;

use cairn_core::{Camera, CameraId, CameraModel, Rigid3, Vector3};
use cairn_nerf::{
    Engine, Field, HashFieldConfig, HashGridConfig, MarchConfig, ModelKind, NerfConfig, NerfModel,
    OccupancyConfig, Rays, SamplerKind, VanillaConfig, camera_rays, look_at, metrics,
};

const RADIUS: f32 = 0.7;
const SIZE: u64 = 24;

/// The exact image: the first hit of each pixel-centre ray on the sphere, coloured `0.5 + 0.4 n`.
fn render_truth(rays: &Rays) -> Vec<f32> {
    let mut out = Vec::with_capacity(3 * rays.len());
    for (o, d) in rays.origins.iter().zip(&rays.dirs) {
        let b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2];
        let c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - RADIUS * RADIUS;
        let disc = b * b - c;
        if disc > 0.0 {
            let t = -b - disc.sqrt();
            for k in 0..3 {
                out.push(0.5 + 0.4 * (o[k] + t * d[k]) / RADIUS);
            }
        } else {
            out.extend_from_slice(&[1.0, 1.0, 1.0]);
        }
    }
    out
}

fn view(az_deg: f64, el_deg: f64) -> (Camera, Rigid3) {
    let (az, el) = (az_deg.to_radians(), el_deg.to_radians());
    let c = 3.0 * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    let pose = look_at(&c, &Vector3::zeros(), &Vector3::z()).unwrap();
    let f = 30.0;
    let cam = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        SIZE,
        SIZE,
        vec![f, f, SIZE as f64 / 2.0, SIZE as f64 / 2.0],
    )
    .unwrap();
    (cam, pose)
}

fn config() -> NerfConfig {
    let mut cfg = NerfConfig {
        field: VanillaConfig {
            width: 32,
            pos_bands: 4,
            dir_bands: 2,
            ..VanillaConfig::default()
        },
        n_coarse: 16,
        n_fine: 16,
        near: 1.0,
        far: 5.0,
        scene_bound: Some(1.0),
        batch_rays: 128,
        chunk_rays: 64,
        seed: 7,
        ..NerfConfig::default()
    };
    cfg.adam.lr = 3e-3;
    cfg.adam.decay_steps = 1000;
    cfg
}

/// Training rays from a ring of 16 views (with their colours and the rays that cross the box) and one
/// held-out view between them.
struct Scene {
    rays: Rays,
    colors: Vec<[f32; 3]>,
    keep: Vec<u32>,
    test_rays: Rays,
    test_truth: Vec<f32>,
}

impl Scene {
    fn new(cfg: &NerfConfig) -> Self {
        let mut rays = Rays::default();
        for k in 0..16 {
            let (cam, pose) = view(k as f64 * 22.5, if k % 2 == 0 { 20.0 } else { -15.0 });
            camera_rays(&cam, &pose, cfg.near, cfg.far, cfg.scene_bound, &mut rays);
        }
        let truth = render_truth(&rays);
        let colors = truth.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        // Rays that miss the box are pure background; train on the others, as the CLI does.
        let keep = (0..rays.len() as u32)
            .filter(|&i| rays.near[i as usize] < rays.far[i as usize])
            .collect();
        let (cam, pose) = view(33.0, 5.0);
        let mut test_rays = Rays::default();
        camera_rays(
            &cam,
            &pose,
            cfg.near,
            cfg.far,
            cfg.scene_bound,
            &mut test_rays,
        );
        let test_truth = render_truth(&test_rays);
        Self {
            rays,
            colors,
            keep,
            test_rays,
            test_truth,
        }
    }
}

impl Scene {
    /// Trains `engine` for `steps` steps on the training rays, then returns the PSNR of its render of the
    /// held-out view against the exact image, and the training seconds.
    fn train_and_score<F: Field>(&self, engine: &mut Engine<F>, steps: usize) -> (f64, f64) {
        let t0 = Instant::now();
        for _ in 0..steps {
            engine.train_step(&self.rays, &self.colors, Some(&self.keep));
        }
        let seconds = t0.elapsed().as_secs_f64();
        let img: Vec<f32> = engine
            .render(&self.test_rays)
            .iter()
            .flat_map(|o| o.rgb)
            .collect();
        (metrics::psnr(&img, &self.test_truth), seconds)
    }
}

#[test]
fn procedural_sphere_trains_to_psnr_threshold() {
    let cfg = config();
    let scene = Scene::new(&cfg);
    let truth = &scene.test_truth;
    // The best constant image, the floor any learning must clear.
    let mean: Vec<f32> = (0..3)
        .map(|c| truth.iter().skip(c).step_by(3).sum::<f32>() / (SIZE * SIZE) as f32)
        .collect();
    let constant: Vec<f32> = (0..truth.len()).map(|i| mean[i % 3]).collect();
    let floor = metrics::psnr(&constant, truth);

    let model = NerfModel::vanilla(cfg).unwrap();
    let mut engine = Engine::new(model);
    let (psnr, seconds) = scene.train_and_score(&mut engine, 300);
    eprintln!("constant image {floor:.2} dB, trained {psnr:.2} dB after {seconds:.1} s");
    assert!(
        psnr > 24.0,
        "PSNR {psnr:.2} dB (constant image: {floor:.2} dB)"
    );

    // Same seed, same thread count: the same parameters.
    let mut again = Engine::new(NerfModel::vanilla(config()).unwrap());
    scene.train_and_score(&mut again, 3);
    let mut third = Engine::new(NerfModel::vanilla(config()).unwrap());
    scene.train_and_score(&mut third, 3);
    assert_eq!(again.model.params, third.model.params);
}

/// The hash-grid field of the sphere test, small enough for a unit test.
fn hash_config() -> NerfConfig {
    let mut cfg = config();
    cfg.model = ModelKind::Hash;
    cfg.hash = HashFieldConfig {
        grid: HashGridConfig {
            levels: 8,
            features_per_level: 2,
            log2_table_size: 14,
            base_resolution: 4,
            finest_resolution: 64,
        },
        hidden: 32,
        geo_features: 8,
        bound: 1.0,
    };
    cfg.adam.lr = 1e-2;
    cfg.adam.beta2 = 0.99;
    cfg.adam.eps = 1e-15;
    cfg
}

#[test]
fn procedural_sphere_trains_with_the_hash_grid_field() {
    let cfg = hash_config();
    let scene = Scene::new(&cfg);
    let mut engine = Engine::new(NerfModel::hash(cfg).unwrap());
    let (psnr, seconds) = scene.train_and_score(&mut engine, 300);
    eprintln!("hash grid: {psnr:.2} dB after {seconds:.1} s");
    // The vanilla field reaches about 27 dB in these 300 steps.
    assert!(psnr > 28.0, "PSNR {psnr:.2} dB");
}

#[test]
fn procedural_sphere_trains_with_one_field_for_both_passes() {
    let cfg = NerfConfig {
        shared_field: true,
        ..config()
    };
    let scene = Scene::new(&cfg);
    let model = NerfModel::vanilla(cfg).unwrap();
    // 16 + 16 evaluations per ray instead of 16 + 32.
    assert_eq!(model.samples_per_ray(), 32);
    let mut engine = Engine::new(model);
    let (psnr, _) = scene.train_and_score(&mut engine, 300);
    eprintln!("shared field: {psnr:.2} dB");
    // Same threshold as the two-field model in the same 300 steps.
    assert!(psnr > 24.0, "PSNR {psnr:.2} dB");
}

/// Instant-NGP's sampler: the occupancy grid learns the sphere, so rays stop at its surface and a step's
/// fixed sample budget spreads over many more rays than the box's full length would allow.
#[test]
fn procedural_sphere_trains_with_occupancy_marching() {
    let cfg = NerfConfig {
        sampler: SamplerKind::Occupancy,
        shared_field: true,
        march: MarchConfig {
            samples_per_step: 4096,
            ..MarchConfig::default()
        },
        occupancy: OccupancyConfig {
            resolution: 32,
            cells_per_update: 4096,
            ..OccupancyConfig::default()
        },
        ..hash_config()
    };
    let scene = Scene::new(&cfg);
    let mut engine = Engine::new(NerfModel::hash(cfg.clone()).unwrap());
    let first = engine.train_step(&scene.rays, &scene.colors, Some(&scene.keep));
    let (psnr, seconds) = scene.train_and_score(&mut engine, 299);
    let last = engine.train_step(&scene.rays, &scene.colors, Some(&scene.keep));
    let grid = engine.occupancy.as_ref().unwrap();
    let occupied = grid.occupied_fraction();
    eprintln!(
        "occupancy marching: {psnr:.2} dB after {seconds:.1} s; {} rays at the first step, {} at the \
         last; {:.1} % of the grid occupied",
        first.rays,
        last.rays,
        100.0 * occupied
    );
    assert!(psnr > 28.0, "PSNR {psnr:.2} dB");
    // The budget is met (to within the last ray's samples) whatever the rays' lengths.
    for st in [first, last] {
        assert!(
            st.samples >= 4096 && st.samples < 4096 + 2 * 1024,
            "{} samples",
            st.samples
        );
    }
    // An untrained grid is all occupied: rays cross the whole box. Trained, they stop at the sphere.
    assert!(
        last.rays > 4 * first.rays,
        "{} vs {} rays",
        last.rays,
        first.rays
    );
    // The sphere fills 18 % of the box [-1, 1]³; the grid keeps at most that and a shell.
    assert!(occupied < 0.4, "{:.1} % occupied", 100.0 * occupied);
    // Cells just inside the seen surface stay, empty space goes.
    for (p, want) in [
        ([RADIUS - 0.05, 0.0, 0.0], true),
        ([0.0, 0.05 - RADIUS, 0.0], true),
        ([0.95, 0.0, 0.0], false),
        ([0.0, -0.9, 0.1], false),
    ] {
        assert_eq!(grid.occupied(p), want, "at {p:?}");
    }

    // A checkpoint's grid restores the same renders.
    let mut again = Engine::new(NerfModel::hash(cfg).unwrap());
    again.model.params = engine.model.params.clone();
    again
        .occupancy
        .as_mut()
        .unwrap()
        .set_values(grid.values())
        .unwrap();
    let a: Vec<_> = engine.render(&scene.test_rays);
    let b: Vec<_> = again.render(&scene.test_rays);
    assert_eq!(a, b);
}
