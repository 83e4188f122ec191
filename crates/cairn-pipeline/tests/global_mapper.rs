//! The global mapper on seeded synthetic scenes (1 px noise, 20 % outlier observations): every camera
//! registered, rotations within 0.2° of the truth after Sim(3) alignment, as the incremental mapper's
//! tests ask; and the view graphs it cannot use for a model are reported, not turned into a wrong one.

use cairn_core::{Camera, CameraId, CameraModel, ImageId, Rigid3};
use cairn_geometry::{RansacOptions, TwoViewOptions};
use cairn_pipeline::demo::keypoint_graph;
use cairn_sfm::{InputImage, MapperKind, MapperOptions, MatchGraph, PairInput};
use cairn_sfm::{Mapper, MapperOutput};
use cairn_testkit::{CameraLayout, SceneConfig, SyntheticScene, compare};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

fn options() -> MapperOptions {
    MapperOptions {
        kind: MapperKind::Global,
        two_view: TwoViewOptions {
            ransac: RansacOptions {
                max_trials: 2000,
                ..RansacOptions::default()
            },
            ..TwoViewOptions::default()
        },
        ..MapperOptions::default()
    }
}

fn config(num_cameras: usize, layout: CameraLayout, num_points: usize, seed: u64) -> SceneConfig {
    SceneConfig {
        num_cameras,
        layout,
        num_points,
        noise_px: 1.0,
        outlier_fraction: 0.2,
        seed,
        camera_distance: 3.0,
        ..Default::default()
    }
}

/// Runs the global mapper on the pairs `near` keeps and checks the model against the truth: rotations
/// within `max_rotation_error_deg`.
fn check(
    config: SceneConfig,
    near: impl Fn(usize, usize) -> bool,
    max_rotation_error_deg: f64,
) -> MapperOutput {
    let scene = SyntheticScene::generate(&config).unwrap();
    let out = Mapper::new(options())
        .unwrap()
        .run(&keypoint_graph(&scene, near))
        .unwrap();
    let s = &out.summary;
    assert_eq!(s.mapper, MapperKind::Global);
    assert_eq!(
        s.num_registered_images,
        config.num_cameras,
        "{:?}: {:?} {:?}",
        config.layout,
        s.unregistered_images.first(),
        s.global
    );
    let cmp = compare(&out.reconstruction, &scene.truth).unwrap();
    let after = s.mean_reprojection_error_after_final_ba_px.unwrap();
    eprintln!(
        "{} cameras {:?}: max rotation error {:.4}°, points {}, error {after:.3} px, {:?}",
        config.num_cameras, config.layout, cmp.max_rotation_error_deg, s.num_points, s.global
    );
    for im in &cmp.images {
        eprintln!(
            "  {} rot {:.4}° centre {:.4}",
            im.name, im.rotation_error_deg, im.relative_center_error
        );
    }
    assert!(
        cmp.max_rotation_error_deg < max_rotation_error_deg,
        "{}",
        cmp.max_rotation_error_deg
    );
    assert!(after < 1.5, "{after}");
    let g = s.global.as_ref().unwrap();
    assert_eq!(g.num_connected_images, config.num_cameras);
    assert!(g.positioning_median_angle_deg < 0.5, "{g:?}");
    out
}

#[test]
fn twelve_cameras_random() {
    let out = check(config(12, CameraLayout::Random, 400, 2), |_, _| true, 0.2);
    assert!(out.summary.global.unwrap().num_independent_loops > 0);
}

#[test]
fn thirty_cameras_ring_neighbours() {
    let n = 30;
    check(
        config(n, CameraLayout::Ring, 400, 3),
        |a, b| {
            let d = a.abs_diff(b);
            d.min(n - d) <= 3
        },
        0.2,
    );
}

/// A path: each image matched only with the next one (a sideways sweep). No loop checks any rotation,
/// the tracks alone carry the scale from pair to pair, and the report says that the graph is a tree.
/// The rotations drift along the chain and bundle adjustment does not take all of it out: within 2°
/// here, where the incremental mapper gets 0.31° (the global mapper's weak case, BENCHMARKS.md).
#[test]
fn a_chain_of_pairs() {
    let out = check(
        config(10, CameraLayout::Line, 600, 4),
        |a, b| a.abs_diff(b) == 1,
        2.0,
    );
    assert_eq!(out.summary.global.unwrap().num_independent_loops, 0);
}

#[test]
fn deterministic() {
    let scene = SyntheticScene::generate(&config(8, CameraLayout::Ring, 300, 5)).unwrap();
    let g = keypoint_graph(&scene, |_, _| true);
    let mapper = Mapper::new(options()).unwrap();
    let mut a = mapper.run(&g).unwrap();
    let mut b = mapper.run(&g).unwrap();
    assert_eq!(a.reconstruction, b.reconstruction);
    a.summary.seconds = Default::default();
    b.summary.seconds = Default::default();
    assert_eq!(a.summary, b.summary);
}

/// Two scenes in one input, with no pair between them: the first run builds the larger, names the
/// others as a separate group, and `run_models` builds that group as the second model.
#[test]
fn two_components_give_two_models() {
    let a = SyntheticScene::generate(&config(7, CameraLayout::Ring, 300, 6)).unwrap();
    let b = SyntheticScene::generate(&config(5, CameraLayout::Ring, 300, 7)).unwrap();
    let mut graph = keypoint_graph(&a, |_, _| true);
    let second = keypoint_graph(&b, |_, _| true);
    let offset = 100;
    let camera = CameraId(2);
    graph.cameras.extend(second.cameras.iter().map(|c| {
        let mut c = c.clone();
        c.id = camera;
        c
    }));
    graph
        .images
        .extend(second.images.iter().map(|i| InputImage {
            id: ImageId(i.id.0 + offset),
            name: format!("b-{}", i.name),
            camera_id: camera,
            ..i.clone()
        }));
    graph.pairs.extend(second.pairs.iter().map(|p| PairInput {
        image_a: ImageId(p.image_a.0 + offset),
        image_b: ImageId(p.image_b.0 + offset),
        ..p.clone()
    }));
    let mapper = Mapper::new(options()).unwrap();
    let first = mapper.run(&graph).unwrap();
    assert_eq!(first.summary.num_registered_images, 7);
    assert_eq!(first.summary.unregistered_images.len(), 5);
    for u in &first.summary.unregistered_images {
        assert!(u.image.starts_with("b-"), "{u:?}");
        assert!(u.reason.contains("separate model"), "{u:?}");
    }
    let models = mapper.run_models(&graph, 10).unwrap();
    let sizes: Vec<usize> = models
        .iter()
        .map(|m| m.reconstruction.num_reg_images())
        .collect();
    assert_eq!(sizes, vec![7, 5]);
}

/// A camera that only turns: every pair is a rotation, with no baseline to place anything. Nothing is
/// registered, and each image says why.
#[test]
fn a_pure_rotation_is_reported_not_reconstructed() {
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        640,
        480,
        vec![500.0, 500.0, 320.0, 240.0],
    )
    .unwrap();
    // Points on a sphere of radius 10 about the camera centre, in front of all views.
    let mut s = 11u64;
    let mut unit = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let points: Vec<Vector3<f64>> = (0..600)
        .map(|_| {
            let (x, y) = (unit() * 2.0 - 1.0, unit() * 1.2 - 0.6);
            Vector3::new(x, y, 1.0).normalize() * 10.0
        })
        .collect();
    let poses: Vec<Rigid3> = (0..6)
        .map(|k| {
            let yaw = (k as f64 * 6.0 - 15.0).to_radians();
            Rigid3::new(
                UnitQuaternion::from_euler_angles(0.02 * k as f64, yaw, 0.0),
                Vector3::zeros(),
            )
        })
        .collect();
    let mut images = Vec::new();
    // Per image, the keypoint index of each point it sees.
    let mut seen: Vec<Vec<Option<u32>>> = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let mut keypoints = Vec::new();
        let mut index = vec![None; points.len()];
        for (p, x) in points.iter().enumerate() {
            let in_cam = pose.apply(x);
            if in_cam.z <= 0.0 {
                continue;
            }
            let Some(px) = camera.img_from_cam(&in_cam) else {
                continue;
            };
            if px.x < 0.0 || px.y < 0.0 || px.x > 640.0 || px.y > 480.0 {
                continue;
            }
            index[p] = Some(keypoints.len() as u32);
            keypoints.push(px + Vector2::new(unit() - 0.5, unit() - 0.5));
        }
        images.push(InputImage {
            id: ImageId(k as u32 + 1),
            name: format!("turn{k}.png"),
            camera_id: camera.id,
            keypoints,
            colors: Vec::new(),
        });
        seen.push(index);
    }
    let mut pairs = Vec::new();
    for a in 0..poses.len() {
        for b in a + 1..poses.len() {
            let matches: Vec<(u32, u32)> = (0..points.len())
                .filter_map(|p| seen[a][p].zip(seen[b][p]))
                .collect();
            pairs.push(PairInput {
                image_a: ImageId(a as u32 + 1),
                image_b: ImageId(b as u32 + 1),
                matches,
                geometry: None,
            });
        }
    }
    let graph = MatchGraph {
        cameras: vec![camera],
        images,
        pairs,
    };
    let out = Mapper::new(options()).unwrap().run(&graph).unwrap();
    let s = &out.summary;
    assert!(s.num_registered_images < 2, "{s}");
    assert_eq!(s.unregistered_images.len(), 6);
    for u in &s.unregistered_images {
        assert!(
            u.reason.contains("baseline") || u.reason.contains("relative pose"),
            "{u:?}"
        );
    }
    eprintln!("{}", s.unregistered_images[0].reason);
}
