//! Rays through pixel centres, in the world, with their near and far distances.

use cairn_core::{Camera, Matrix3, Rigid3, UnitQuaternion, Vector2, Vector3};
use nalgebra::Rotation3;

/// A set of rays as arrays: `origins`/`dirs` are `[x, y, z]` per ray (directions of unit length),
/// `near`/`far` are distances along them. A ray with `near >= far` sees only the background.
#[derive(Clone, Debug, Default)]
pub struct Rays {
    pub origins: Vec<[f32; 3]>,
    pub dirs: Vec<[f32; 3]>,
    pub near: Vec<f32>,
    pub far: Vec<f32>,
}

impl Rays {
    pub fn len(&self) -> usize {
        self.origins.len()
    }

    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }
}

/// Clips `[near, far]` to the box `[-bound, bound]³` (slab method); returns `near >= far` when it misses.
pub fn clip_to_box(o: [f32; 3], d: [f32; 3], near: f32, far: f32, bound: f32) -> (f32, f32) {
    let (mut t0, mut t1) = (near, far);
    for a in 0..3 {
        let inv = 1.0 / d[a];
        let (mut ta, mut tb) = ((-bound - o[a]) * inv, (bound - o[a]) * inv);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        // NaN (d = 0 with the origin on a face) leaves the interval as it is.
        if ta > t0 {
            t0 = ta;
        }
        if tb < t1 {
            t1 = tb;
        }
    }
    (t0, t1)
}

/// The ray of every pixel centre `(x + 0.5, y + 0.5)`, row by row, through [`Camera::cam_from_img`] so that
/// distorted cameras give straight rays through the right points. Pixels the model cannot unproject get an
/// empty interval. With `bound`, intervals are clipped to the scene box.
pub fn camera_rays(
    camera: &Camera,
    cam_from_world: &Rigid3,
    near: f32,
    far: f32,
    bound: Option<f32>,
    rays: &mut Rays,
) {
    let world_from_cam = cam_from_world.inverse();
    let c = cam_from_world.center();
    let o = [c.x as f32, c.y as f32, c.z as f32];
    for y in 0..camera.height {
        for x in 0..camera.width {
            let px = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
            let (d, ok) = match camera.cam_from_img(&px) {
                Some(uv) => {
                    let d = world_from_cam.rotation * Vector3::new(uv.x, uv.y, 1.0).normalize();
                    ([d.x as f32, d.y as f32, d.z as f32], true)
                }
                None => ([0.0, 0.0, 1.0], false),
            };
            let (n, f) = match (ok, bound) {
                (false, _) => (0.0, 0.0),
                (true, Some(b)) => clip_to_box(o, d, near, far, b),
                (true, None) => (near, far),
            };
            rays.origins.push(o);
            rays.dirs.push(d);
            rays.near.push(n);
            rays.far.push(f);
        }
    }
}

/// `cam_from_world` of a camera at `center` looking at `target`, with `up` pointing up in the image.
/// `None` when the viewing direction is parallel to `up`.
pub fn look_at(center: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Option<Rigid3> {
    let forward = (target - center).try_normalize(1e-12)?;
    let right = forward.cross(up).try_normalize(1e-12)?;
    // Camera y points down: forward × right.
    let down = forward.cross(&right);
    let world_from_cam = Matrix3::from_columns(&[right, down, forward]);
    // Orthonormal by construction: Shepperd's conversion, exact at every angle.
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        world_from_cam.transpose(),
    ));
    Some(Rigid3::from_center(q, center))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_core::{CameraId, CameraModel};

    #[test]
    fn look_at_puts_target_at_principal_point_and_up_at_top() {
        let c = Vector3::new(3.0, 1.0, 2.0);
        let pose = look_at(&c, &Vector3::zeros(), &Vector3::z()).unwrap();
        let cam = Camera::new(
            CameraId(1),
            CameraModel::Pinhole,
            40,
            30,
            vec![30.0, 30.0, 20.0, 15.0],
        )
        .unwrap();
        let uv = cam.img_from_cam(&pose.apply(&Vector3::zeros())).unwrap();
        assert!((uv.x - 20.0).abs() < 1e-9 && (uv.y - 15.0).abs() < 1e-9);
        let above = cam
            .img_from_cam(&pose.apply(&Vector3::new(0.0, 0.0, 0.5)))
            .unwrap();
        assert!(above.y < 15.0, "up is toward row 0");
    }

    #[test]
    fn rays_pass_through_their_pixels() {
        let pose = look_at(
            &Vector3::new(0.0, -4.0, 1.0),
            &Vector3::zeros(),
            &Vector3::z(),
        )
        .unwrap();
        let cam = Camera::new(
            CameraId(1),
            CameraModel::SimpleRadial,
            8,
            6,
            vec![7.0, 4.0, 3.0, 0.1],
        )
        .unwrap();
        let mut rays = Rays::default();
        camera_rays(&cam, &pose, 1.0, 6.0, Some(1.5), &mut rays);
        assert_eq!(rays.len(), 48);
        for (i, (o, d)) in rays.origins.iter().zip(&rays.dirs).enumerate() {
            let p = Vector3::new(
                (o[0] + 3.0 * d[0]) as f64,
                (o[1] + 3.0 * d[1]) as f64,
                (o[2] + 3.0 * d[2]) as f64,
            );
            let uv = cam.img_from_cam(&pose.apply(&p)).unwrap();
            let (x, y) = ((i % 8) as f64 + 0.5, (i / 8) as f64 + 0.5);
            assert!(
                (uv.x - x).abs() < 1e-3 && (uv.y - y).abs() < 1e-3,
                "pixel {i}: {uv:?}"
            );
            let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            assert!((norm - 1.0).abs() < 1e-5);
        }
        let (n, f) = clip_to_box([0.0, -4.0, 0.0], [0.0, 1.0, 0.0], 1.0, 6.0, 1.5);
        assert!((n - 2.5).abs() < 1e-6 && (f - 5.5).abs() < 1e-6);
        let (n, f) = clip_to_box([0.0, -4.0, 3.0], [0.0, 1.0, 0.0], 1.0, 6.0, 1.5);
        assert!(n >= f, "misses the box");
    }
}
