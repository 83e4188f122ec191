//! Moving and disturbing whole reconstructions: the inputs of alignment, bundle-adjustment and comparison
//! tests.

use cairn_core::{Point3DId, Rigid3, Sim3, UnitQuaternion, Vector3};
use cairn_scene::Reconstruction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// `rec` expressed in the frame `b` of `b_from_a`: points mapped by the similarity, poses by
/// [`Sim3::transform_pose`]. Every projection is unchanged, so the result is the same reconstruction up
/// to the gauge that SfM cannot fix.
pub fn transform_reconstruction(rec: &Reconstruction, b_from_a: &Sim3) -> Reconstruction {
    let mut out = rec.clone();
    for image in rec.images() {
        out.set_pose(image.id(), b_from_a.transform_pose(&image.cam_from_world));
    }
    for (id, point) in rec.points3d() {
        if let Some((xyz, _, _)) = out.point3d_attrs_mut(id) {
            *xyz = b_from_a.apply(&point.xyz);
        }
    }
    out
}

/// Exact-size disturbances for [`perturb`]: each one moves by exactly its amount in a random direction, so
/// a test knows what error to expect.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Perturbation {
    /// Each registered image's orientation turns by this angle about a random axis through its centre,
    /// in degrees.
    pub rotation_deg: f64,
    /// Each registered image's centre moves by this distance.
    pub center_offset: f64,
    /// Each point moves by this distance.
    pub point_offset: f64,
}

/// A copy of `rec` with every registered pose and every point disturbed as `perturbation` says, the
/// directions drawn from `ChaCha8Rng::seed_from_u64(seed)` (same seed, same result).
pub fn perturb(rec: &Reconstruction, perturbation: &Perturbation, seed: u64) -> Reconstruction {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = rec.clone();
    for image in rec.registered_images() {
        let axis = random_unit_vector(&mut rng);
        let offset = random_unit_vector(&mut rng);
        let turn = UnitQuaternion::from_scaled_axis(perturbation.rotation_deg.to_radians() * axis);
        let pose = &image.cam_from_world;
        let moved = Rigid3::from_center(
            turn * pose.rotation,
            &(pose.center() + perturbation.center_offset * offset),
        );
        out.set_pose(image.id(), moved);
    }
    let ids: Vec<Point3DId> = rec.points3d().map(|(id, _)| id).collect();
    for id in ids {
        let offset = random_unit_vector(&mut rng);
        if let Some((xyz, _, _)) = out.point3d_attrs_mut(id) {
            *xyz += perturbation.point_offset * offset;
        }
    }
    out
}

/// A direction uniform on the unit sphere (normalised rejection sample from the unit ball).
pub fn random_unit_vector(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v: Vector3<f64> = Vector3::new(
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
        );
        let n2 = v.norm_squared();
        // Away from zero so the normalisation is accurate.
        if (1e-6..=1.0).contains(&n2) {
            return v / n2.sqrt();
        }
    }
}

/// A random similarity for gauge tests: scale in `[0.2, 5]` (log-uniform), a uniformly random rotation and
/// a translation of up to `max_translation` in each coordinate.
pub fn random_sim3(rng: &mut impl Rng, max_translation: f64) -> Sim3 {
    let scale = rng.random_range(0.2f64.ln()..=5.0f64.ln()).exp();
    // A uniform rotation: a uniform unit quaternion (normalised 4-D Gaussian; Box–Muller twice).
    let q = loop {
        let (a, b) = crate::scene::gaussian_pair(rng);
        let (c, d) = crate::scene::gaussian_pair(rng);
        let q = nalgebra::Quaternion::new(a, b, c, d);
        if q.norm() > 1e-6 {
            break UnitQuaternion::from_quaternion(q);
        }
    };
    let t = max_translation
        * Vector3::new(
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
            rng.random_range(-1.0..=1.0),
        );
    Sim3::new(scale, q, t)
}
