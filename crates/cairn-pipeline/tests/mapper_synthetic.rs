//! The mapper on seeded synthetic scenes: 1 px noise, 20 % outlier observations (so that about a third
//! of the matches are wrong), 5 to 30 cameras. Every camera registers, rotations within 0.2° of the truth
//! after Sim(3) alignment.

use cairn_geometry::{RansacOptions, TwoViewOptions};
use cairn_pipeline::demo::keypoint_graph;
use cairn_sfm::{Mapper, MapperOptions, MatchGraph};

/// The default options with at most 2000 RANSAC trials per model: the homography of a non-planar pair
/// never reaches the adaptive bound and would run all 10 000 trials; E and F need a few hundred at the
/// outlier rates here. Keeps the tests quick on CI's two cores.
fn options() -> MapperOptions {
    MapperOptions {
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
use cairn_testkit::{CameraLayout, SceneConfig, SyntheticScene, compare};

/// The mapper's input from a scene; with `ring_neighbours`, only pairs at most that many positions apart
/// on the ring (what a sequential matcher would give, and far fewer pairs to verify).
fn graph(scene: &SyntheticScene, ring_neighbours: Option<usize>) -> MatchGraph {
    let n = scene.images.len();
    keypoint_graph(scene, |a, b| {
        ring_neighbours.is_none_or(|k| {
            let d = a.abs_diff(b);
            d.min(n - d) <= k
        })
    })
}

fn check(config: SceneConfig, ring_neighbours: Option<usize>) {
    let t0 = std::time::Instant::now();
    let scene = SyntheticScene::generate(&config).unwrap();
    let out = Mapper::new(options())
        .unwrap()
        .run(&graph(&scene, ring_neighbours))
        .unwrap();
    let s = &out.summary;
    assert_eq!(
        s.num_registered_images, config.num_cameras,
        "{:?}: {:#?}",
        config.layout, s.unregistered_images
    );
    let cmp = compare(&out.reconstruction, &scene.truth).unwrap();
    let after = s.mean_reprojection_error_after_final_ba_px.unwrap();
    eprintln!(
        "{} cameras {:?}: max rotation error {:.4}°, points {}, error {:.3} -> {:.3} px",
        config.num_cameras,
        config.layout,
        cmp.max_rotation_error_deg,
        s.num_points,
        s.mean_reprojection_error_before_final_ba_px.unwrap(),
        after
    );
    for im in &cmp.images {
        eprintln!(
            "  {} rot {:.4}° centre {:.4}",
            im.name, im.rotation_error_deg, im.relative_center_error
        );
    }
    eprintln!("time {:.1} s", t0.elapsed().as_secs_f64());
    assert!(
        cmp.max_rotation_error_deg < 0.2,
        "{}",
        cmp.max_rotation_error_deg
    );
    // 1 px noise per coordinate gives a mean error norm of about 1.25 px before fitting.
    assert!(after < 1.5, "{after}");
}

fn config(num_cameras: usize, layout: CameraLayout, num_points: usize, seed: u64) -> SceneConfig {
    SceneConfig {
        num_cameras,
        layout,
        num_points,
        noise_px: 1.0,
        outlier_fraction: 0.2,
        seed,
        // Close enough that the points fill a good part of the image: far away, a small rotation and a
        // sideways shift of the camera look alike and 1 px of noise would blur them together.
        camera_distance: 3.0,
        ..Default::default()
    }
}

#[test]
fn five_cameras_ring() {
    check(config(5, CameraLayout::Ring, 400, 1), None);
}

#[test]
fn twelve_cameras_random() {
    check(config(12, CameraLayout::Random, 400, 2), None);
}

#[test]
fn thirty_cameras_ring() {
    check(config(30, CameraLayout::Ring, 400, 3), Some(3));
}

#[test]
fn deterministic() {
    let scene = SyntheticScene::generate(&config(6, CameraLayout::Ring, 200, 4)).unwrap();
    let g = graph(&scene, None);
    let mapper = Mapper::new(options()).unwrap();
    let mut a = mapper.run(&g).unwrap();
    let mut b = mapper.run(&g).unwrap();
    assert_eq!(a.reconstruction, b.reconstruction);
    // Everything but the clock.
    a.summary.seconds = Default::default();
    b.summary.seconds = Default::default();
    assert_eq!(a.summary, b.summary);
}

/// A pair with too few matches and an image that cannot be registered are reported, not errors, and the
/// rest is still reconstructed.
#[test]
fn bad_pairs_and_unregistrable_images_are_reported() {
    let scene = SyntheticScene::generate(&config(6, CameraLayout::Ring, 200, 5)).unwrap();
    let mut g = graph(&scene, None);
    // Image 6 keeps a single pair, with 6 matches: too few to verify, so it has no 2-D-3-D correspondences.
    g.pairs.retain(|p| p.image_b.0 != 6 || p.image_a.0 == 1);
    for p in &mut g.pairs {
        if p.image_b.0 == 6 {
            p.matches.truncate(6);
        }
    }
    let out = Mapper::new(options()).unwrap().run(&g).unwrap();
    let s = &out.summary;
    assert_eq!(s.num_registered_images, 5);
    let bad = s
        .pairs
        .iter()
        .find(|p| p.image_b == "image0006.png")
        .unwrap();
    assert!(!bad.used);
    assert!(
        bad.note.as_deref().unwrap().contains("too few matches"),
        "{bad:?}"
    );
    assert_eq!(s.unregistered_images.len(), 1);
    assert_eq!(s.unregistered_images[0].image, "image0006.png");
    assert!(
        s.unregistered_images[0]
            .reason
            .contains("triangulated points"),
        "{:?}",
        s.unregistered_images
    );
    assert!(s.num_points > 100);
}
