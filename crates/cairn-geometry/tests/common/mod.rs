//! Shared helpers of the integration tests: image pairs and 2D-3D sets drawn from testkit scenes.
#![allow(dead_code)]

use cairn_core::{Rigid3, Vector2, Vector3};
use cairn_testkit::{CameraLayout, PointLayout, SceneConfig, SyntheticScene};
use nalgebra::Matrix3;

/// The matches of one image pair of a synthetic scene.
pub struct Pair {
    pub x1: Vec<Vector2<f64>>,
    pub x2: Vec<Vector2<f64>>,
    /// Noise-free pixels (outliers keep their true projection here).
    pub x1_true: Vec<Vector2<f64>>,
    pub x2_true: Vec<Vector2<f64>>,
    pub x1n: Vec<Vector2<f64>>,
    pub x2n: Vec<Vector2<f64>>,
    pub x1n_true: Vec<Vector2<f64>>,
    pub x2n_true: Vec<Vector2<f64>>,
    pub is_outlier: Vec<bool>,
    pub cam2_from_cam1: Rigid3,
    pub k: Matrix3<f64>,
    pub focal_px: f64,
}

/// The per-observation outlier fraction that makes `target` of the *matches* outliers (a match is an outlier
/// when either keypoint is).
pub fn observation_outlier_fraction(target: f64) -> f64 {
    1.0 - (1.0 - target).sqrt()
}

pub fn scene_config(
    seed: u64,
    noise_px: f64,
    match_outliers: f64,
    points: PointLayout,
) -> SceneConfig {
    SceneConfig {
        // A deep scene (depths 3..7 for a centre at 5) so that rotation and translation are told apart: with a
        // shallow one the maximum-likelihood rotation itself wanders by tenths of a degree at 0.5 px.
        num_points: 600,
        num_cameras: 6,
        layout: CameraLayout::Ring,
        points,
        scene_radius: 2.0,
        camera_distance: 5.0,
        noise_px,
        outlier_fraction: observation_outlier_fraction(match_outliers),
        seed,
        ..SceneConfig::default()
    }
}

pub fn pair_from_scene(scene: &SyntheticScene, a: usize, b: usize) -> Pair {
    let ia = &scene.images[a];
    let ib = &scene.images[b];
    let cam = scene.camera_of(ia).expect("camera");
    let focal = cam.mean_focal_px();
    let pp = cam.principal_point();
    let k = Matrix3::new(focal, 0.0, pp.x, 0.0, focal, pp.y, 0.0, 0.0, 1.0);
    let mut pair = Pair {
        x1: vec![],
        x2: vec![],
        x1_true: vec![],
        x2_true: vec![],
        x1n: vec![],
        x2n: vec![],
        x1n_true: vec![],
        x2n_true: vec![],
        is_outlier: vec![],
        cam2_from_cam1: ib.cam_from_world * ia.cam_from_world.inverse(),
        k,
        focal_px: focal,
    };
    let pairs = scene.correspondences_by_pair();
    let Some(matches) = pairs.get(&(ia.id, ib.id)) else {
        return pair;
    };
    for m in matches {
        let ka = &ia.keypoints[m.point2d_idx_a as usize];
        let kb = &ib.keypoints[m.point2d_idx_b as usize];
        let n = |p: &Vector2<f64>| cam.cam_from_img(p).expect("pinhole unprojects");
        pair.x1.push(ka.xy);
        pair.x2.push(kb.xy);
        pair.x1_true.push(ka.xy_true);
        pair.x2_true.push(kb.xy_true);
        pair.x1n.push(n(&ka.xy));
        pair.x2n.push(n(&kb.xy));
        pair.x1n_true.push(n(&ka.xy_true));
        pair.x2n_true.push(n(&kb.xy_true));
        pair.is_outlier.push(m.is_outlier);
    }
    pair
}

pub fn make_pair(seed: u64, noise_px: f64, match_outliers: f64, points: PointLayout) -> Pair {
    let scene = SyntheticScene::generate(&scene_config(seed, noise_px, match_outliers, points))
        .expect("scene");
    pair_from_scene(&scene, 0, 1)
}

/// 2D-3D correspondences of one image of a scene.
pub struct Absolute {
    pub points_in_world: Vec<Vector3<f64>>,
    pub xy: Vec<Vector2<f64>>,
    pub xy_true: Vec<Vector2<f64>>,
    pub xn: Vec<Vector2<f64>>,
    pub xn_true: Vec<Vector2<f64>>,
    pub is_outlier: Vec<bool>,
    pub cam_from_world: Rigid3,
    pub focal_px: f64,
}

pub fn make_absolute(seed: u64, noise_px: f64, outliers: f64) -> Absolute {
    let scene = SyntheticScene::generate(&SceneConfig {
        num_points: 300,
        num_cameras: 4,
        layout: CameraLayout::Random,
        noise_px,
        outlier_fraction: outliers,
        seed,
        ..SceneConfig::default()
    })
    .expect("scene");
    let image = &scene.images[0];
    let cam = scene.camera_of(image).expect("camera");
    let mut out = Absolute {
        points_in_world: vec![],
        xy: vec![],
        xy_true: vec![],
        xn: vec![],
        xn_true: vec![],
        is_outlier: vec![],
        cam_from_world: image.cam_from_world,
        focal_px: cam.mean_focal_px(),
    };
    for kp in &image.keypoints {
        out.points_in_world
            .push(scene.points[kp.point3d_id.0 as usize]);
        out.xy.push(kp.xy);
        out.xy_true.push(kp.xy_true);
        out.xn.push(cam.cam_from_img(&kp.xy).expect("unproject"));
        out.xn_true
            .push(cam.cam_from_img(&kp.xy_true).expect("unproject"));
        out.is_outlier.push(kp.is_outlier);
    }
    out
}

/// Precision and recall of an estimated inlier mask against the truth (`!is_outlier`).
pub fn precision_recall(mask: &[bool], is_outlier: &[bool]) -> (f64, f64) {
    let tp = mask
        .iter()
        .zip(is_outlier)
        .filter(|(m, o)| **m && !**o)
        .count() as f64;
    let predicted = mask.iter().filter(|m| **m).count() as f64;
    let actual = is_outlier.iter().filter(|o| !**o).count() as f64;
    (tp / predicted.max(1.0), tp / actual.max(1.0))
}

/// The angle between two rotations in degrees.
pub fn rotation_error_deg(a: &Rigid3, b: &Rigid3) -> f64 {
    a.rotation.angle_to(&b.rotation).to_degrees()
}

/// Distance between two matrices up to scale and sign (both normalised to unit Frobenius norm).
pub fn projective_distance(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let a = a / a.norm();
    let b = b / b.norm();
    (a - b).norm().min((a + b).norm())
}

/// Indices `k` distinct values drawn with a small LCG (the tests need no more randomness than that).
pub fn pick(n: usize, k: usize, state: &mut u64) -> Vec<usize> {
    let mut out = Vec::with_capacity(k);
    while out.len() < k {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let i = ((*state >> 33) as usize) % n;
        if !out.contains(&i) {
            out.push(i);
        }
    }
    out
}
