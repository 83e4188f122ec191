//! The mappers at scale on a synthetic street: `N` cameras (default 1000) along a 0.3-unit-spaced line,
//! each jittered in position and orientation, looking at a slab of points (a facade with depth), each
//! image matched with its `K` neighbours on either side (default 8), as a sequential matcher would. 1 px
//! of noise, 10 % of the keypoints moved off their point (outlier matches).
//!
//! Verification runs once (its time is reported apart); both mappers then run on the same verified
//! pairs and are timed alone, with their poses compared with the truth (rotation errors after aligning
//! poses, and the relative-pose AUC of `cairn evaluate`).
//!
//! `cargo run --release -p cairn-pipeline --features demo --example street_mappers -- [N] [K] [--global-only]`

use std::collections::HashMap;
use std::time::Instant;

use cairn_core::{Camera, CameraId, CameraModel, ImageId, Rigid3};
use cairn_io::ground_truth::GroundTruthCamera;
use cairn_pipeline::evaluate::{Align, evaluate_reconstruction};
use cairn_scene::{Image, Reconstruction};
use cairn_sfm::{InputImage, MapperKind, MapperOptions, MatchGraph, PairInput};
use cairn_sfm::{Mapper, MapperOutput};
use cairn_testkit::compare;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};

struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
    fn gauss(&mut self) -> f64 {
        let (u, v) = (self.unit().max(1e-300), self.unit());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// The input graph and the true poses.
fn street(n: usize, k: usize) -> (MatchGraph, Reconstruction, Vec<GroundTruthCamera>) {
    let mut rng = Rng(2026);
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        640,
        480,
        vec![500.0, 500.0, 320.0, 240.0],
    )
    .unwrap();
    let spacing = 0.3;
    let length = spacing * n as f64;
    // Looking along +y, image x along world x, image y down (world −z).
    let base = Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0,
    ));
    let poses: Vec<Rigid3> = (0..n)
        .map(|i| {
            let center = Vector3::new(
                spacing * i as f64,
                -3.0 + rng.range(-0.1, 0.1),
                rng.range(-0.1, 0.1),
            );
            let jitter = Rotation3::from_euler_angles(
                rng.range(-2.0, 2.0).to_radians(),
                rng.range(-3.0, 3.0).to_radians(),
                rng.range(-1.0, 1.0).to_radians(),
            );
            let rotation = UnitQuaternion::from_rotation_matrix(&(jitter * base));
            Rigid3::from_center(rotation, &center)
        })
        .collect();
    // About 300 points per image: a camera sees some 5 units of the street's width.
    let num_points = (300.0 * (length + 6.0) / 5.0) as usize;
    let points: Vec<Vector3<f64>> = (0..num_points)
        .map(|_| {
            Vector3::new(
                rng.range(-3.0, length + 3.0),
                rng.range(0.0, 2.0),
                rng.range(-1.2, 1.2),
            )
        })
        .collect();
    let mut images = Vec::with_capacity(n);
    let mut keypoint_of: Vec<HashMap<usize, u32>> = Vec::with_capacity(n);
    for (i, pose) in poses.iter().enumerate() {
        let mut keypoints = Vec::new();
        let mut of = HashMap::new();
        let c = pose.center();
        for (p, x) in points.iter().enumerate() {
            // Only points near the camera's stretch of street can be in view.
            if (x.x - c.x).abs() > 6.0 {
                continue;
            }
            let in_cam = pose.apply(x);
            if in_cam.z <= 0.1 {
                continue;
            }
            let Some(px) = camera.img_from_cam(&in_cam) else {
                continue;
            };
            if !(0.0..640.0).contains(&px.x) || !(0.0..480.0).contains(&px.y) {
                continue;
            }
            let xy = if rng.unit() < 0.1 {
                Vector2::new(rng.range(0.0, 640.0), rng.range(0.0, 480.0))
            } else {
                px + Vector2::new(rng.gauss(), rng.gauss())
            };
            of.insert(p, keypoints.len() as u32);
            keypoints.push(xy);
        }
        images.push(InputImage {
            id: ImageId(i as u32 + 1),
            name: format!("street{i:04}.png"),
            camera_id: camera.id,
            keypoints,
            colors: Vec::new(),
        });
        keypoint_of.push(of);
    }
    let mut pairs = Vec::new();
    for a in 0..n {
        for b in a + 1..(a + k + 1).min(n) {
            let mut matches: Vec<(u32, u32)> = keypoint_of[a]
                .iter()
                .filter_map(|(p, &ka)| keypoint_of[b].get(p).map(|&kb| (ka, kb)))
                .collect();
            matches.sort();
            pairs.push(PairInput {
                image_a: images[a].id,
                image_b: images[b].id,
                matches,
                geometry: None,
            });
        }
    }
    let mut truth = Reconstruction::new();
    truth.add_camera(camera.clone()).unwrap();
    let mut cameras = Vec::new();
    for (image, pose) in images.iter().zip(&poses) {
        truth
            .add_image(Image::new(
                image.id,
                image.name.clone(),
                camera.id,
                *pose,
                std::iter::empty(),
            ))
            .unwrap();
        cameras.push(GroundTruthCamera {
            name: image.name.clone(),
            cam_from_world: *pose,
            k: None,
        });
    }
    let graph = MatchGraph {
        cameras: vec![camera],
        images,
        pairs,
    };
    (graph, truth, cameras)
}

fn report(
    name: &str,
    out: &MapperOutput,
    seconds: f64,
    truth: &Reconstruction,
    gt: &[GroundTruthCamera],
) {
    let s = &out.summary;
    let cmp = compare(&out.reconstruction, truth);
    let eval = evaluate_reconstruction(&out.reconstruction, gt, Align::Poses);
    println!(
        "{name}: {}/{} registered, {} points, {:.3} px, mapping {seconds:.2} s, rotation error median {:.4}° max {:.4}°, \
         centre error median {:.4} of the street, AUC@1/3/5 {:.1} / {:.1} / {:.1}",
        s.num_registered_images,
        s.num_images,
        s.num_points,
        s.mean_reprojection_error_after_final_ba_px
            .unwrap_or(f64::NAN),
        cmp.as_ref()
            .map_or(f64::NAN, |c| c.median_rotation_error_deg),
        cmp.as_ref().map_or(f64::NAN, |c| c.max_rotation_error_deg),
        cmp.as_ref()
            .map_or(f64::NAN, |c| c.median_relative_center_error),
        eval.auc_pct[0],
        eval.auc_pct[1],
        eval.auc_pct[2],
    );
    println!("  phases {:?}", s.seconds);
    if let Some(g) = &s.global {
        println!("  {g:?}");
    }
}

fn main() {
    // RUST_LOG=cairn_sfm=debug shows the phases.
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let numbers: Vec<usize> = args.iter().filter_map(|a| a.parse().ok()).collect();
    let n = numbers.first().copied().unwrap_or(1000);
    let k = numbers.get(1).copied().unwrap_or(8);
    let global_only = args.iter().any(|a| a == "--global-only");
    let t = Instant::now();
    let (graph, truth, gt) = street(n, k);
    let observations: usize = graph.images.iter().map(|i| i.keypoints.len()).sum();
    println!(
        "street: {n} images, {} pairs, {observations} keypoints, generated in {:.1} s",
        graph.pairs.len(),
        t.elapsed().as_secs_f64()
    );
    let global_options = MapperOptions {
        kind: MapperKind::Global,
        ..MapperOptions::default()
    };
    let global = Mapper::new(global_options).unwrap();
    // Verification once: the first run's verified pairs are both mappers' input.
    let t = Instant::now();
    let first = global.run(&graph).unwrap();
    println!(
        "verification {:.1} s (first run {:.1} s in all)",
        first.summary.seconds.verification,
        t.elapsed().as_secs_f64()
    );
    let verified = MatchGraph {
        pairs: first
            .verified_pairs
            .iter()
            .filter(|vp| vp.used)
            .map(|vp| {
                let g = vp.geometry.clone().unwrap();
                PairInput {
                    image_a: vp.image_a,
                    image_b: vp.image_b,
                    matches: g.inlier_matches.clone(),
                    geometry: Some(g),
                }
            })
            .collect(),
        ..graph
    };
    let t = Instant::now();
    let out = global.run(&verified).unwrap();
    report("global", &out, t.elapsed().as_secs_f64(), &truth, &gt);
    if !global_only {
        let incremental = Mapper::new(MapperOptions::default()).unwrap();
        let t = Instant::now();
        let out = incremental.run(&verified).unwrap();
        report("incremental", &out, t.elapsed().as_secs_f64(), &truth, &gt);
    }
}
