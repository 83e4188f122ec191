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
    let eye = Eye::new(camera, cam_from_world);
    for p in 0..(camera.width * camera.height) as usize {
        let (d, n, f) = eye
            .pixel_ray(p, near, far, bound)
            .unwrap_or(([0.0, 0.0, 1.0], 0.0, 0.0));
        rays.origins.push(eye.origin);
        rays.dirs.push(d);
        rays.near.push(n);
        rays.far.push(f);
    }
}

/// A camera placed in the world: what the ray of any of its pixels needs.
struct Eye {
    camera: Camera,
    world_from_cam: Matrix3<f64>,
    origin: [f32; 3],
}

impl Eye {
    fn new(camera: &Camera, cam_from_world: &Rigid3) -> Self {
        let c = cam_from_world.center();
        Self {
            camera: camera.clone(),
            world_from_cam: cam_from_world
                .inverse()
                .rotation
                .to_rotation_matrix()
                .into_inner(),
            origin: [c.x as f32, c.y as f32, c.z as f32],
        }
    }

    /// Direction and interval (clipped to the box `bound`) of the ray through the centre of row-major
    /// pixel `p`; `None` where the camera model cannot unproject it.
    fn pixel_ray(
        &self,
        p: usize,
        near: f32,
        far: f32,
        bound: Option<f32>,
    ) -> Option<([f32; 3], f32, f32)> {
        let w = self.camera.width as usize;
        let px = Vector2::new((p % w) as f64 + 0.5, (p / w) as f64 + 0.5);
        let uv = self.camera.cam_from_img(&px)?;
        let d = self.world_from_cam * Vector3::new(uv.x, uv.y, 1.0).normalize();
        let d = [d.x as f32, d.y as f32, d.z as f32];
        let (n, f) = match bound {
            Some(b) => clip_to_box(self.origin, d, near, far, b),
            None => (near, far),
        };
        Some((d, n, f))
    }
}

/// One training ray and the colour its pixel saw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainRay {
    pub origin: [f32; 3],
    pub dir: [f32; 3],
    pub near: f32,
    pub far: f32,
    /// The colour composited on the data's background.
    pub color: [f32; 3],
    /// The pixel's opacity (1 for opaque images): with it, a trainer can composite on another background
    /// (`color + (1 - alpha) · (bg - data_bg)`).
    pub alpha: f32,
}

/// Where a trainer draws its rays from: `len()` rays crossing the scene (`near < far`), by index.
pub trait RaySource: Sync {
    fn len(&self) -> usize;
    fn ray(&self, i: usize) -> TrainRay;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Precomputed rays with their colours.
pub struct StoredRays<'a> {
    pub rays: &'a Rays,
    pub colors: &'a [[f32; 3]],
}

impl RaySource for StoredRays<'_> {
    fn len(&self) -> usize {
        self.rays.len()
    }

    fn ray(&self, i: usize) -> TrainRay {
        TrainRay {
            origin: self.rays.origins[i],
            dir: self.rays.dirs[i],
            near: self.rays.near[i],
            far: self.rays.far[i],
            color: self.colors[i],
            alpha: 1.0,
        }
    }
}

/// The pixels of posed images whose rays cross the scene, each ray made when it is drawn: memory is the
/// images and one index per pixel, not eight floats per ray (800 × 800 Blender scenes hold 64 M rays).
pub struct PixelRays {
    views: Vec<PixelView>,
    /// `starts[v]`: the index of view `v`'s first kept pixel; `starts[views]` the total.
    starts: Vec<usize>,
    near: f32,
    far: f32,
    bound: Option<f32>,
}

struct PixelView {
    eye: Eye,
    rgb: Vec<f32>,
    /// Row-major opacity, when the image has any.
    alpha: Option<Vec<f32>>,
    /// Row-major pixel indices whose ray crosses the scene.
    pixels: Vec<u32>,
}

impl PixelRays {
    /// `views`: camera, pose and row-major RGB (`width × height × 3`) of each image.
    pub fn new(
        views: Vec<(Camera, Rigid3, Vec<f32>)>,
        near: f32,
        far: f32,
        bound: Option<f32>,
    ) -> Self {
        let mut out = Self {
            views: Vec::with_capacity(views.len()),
            starts: vec![0],
            near,
            far,
            bound,
        };
        for (camera, cam_from_world, rgb) in views {
            let eye = Eye::new(&camera, &cam_from_world);
            let pixels = (0..(camera.width * camera.height) as usize)
                .filter(|&p| {
                    eye.pixel_ray(p, near, far, bound)
                        .is_some_and(|(_, n, f)| n < f)
                })
                .map(|p| p as u32)
                .collect();
            let view = PixelView {
                eye,
                rgb,
                alpha: None,
                pixels,
            };
            out.starts
                .push(out.starts.last().unwrap() + view.pixels.len());
            out.views.push(view);
        }
        out
    }

    /// Gives each view its opacity (row-major, one per pixel; `None` for opaque images).
    pub fn with_alpha(mut self, alpha: Vec<Option<Vec<f32>>>) -> Self {
        for (view, a) in self.views.iter_mut().zip(alpha) {
            view.alpha = a;
        }
        self
    }

    /// The indices of the rays in the central half of their image (NeRF's `precrop`).
    pub fn central(&self) -> Vec<u32> {
        let mut out = Vec::new();
        for (v, view) in self.views.iter().enumerate() {
            let (w, h) = (
                view.eye.camera.width as usize,
                view.eye.camera.height as usize,
            );
            for (k, &p) in view.pixels.iter().enumerate() {
                let (x, y) = (p as usize % w, p as usize / w);
                if x >= w / 4 && x < w - w / 4 && y >= h / 4 && y < h - h / 4 {
                    out.push((self.starts[v] + k) as u32);
                }
            }
        }
        out
    }
}

impl RaySource for PixelRays {
    fn len(&self) -> usize {
        *self.starts.last().unwrap()
    }

    fn ray(&self, i: usize) -> TrainRay {
        // The view whose range holds i: the last start ≤ i.
        let v = self.starts.partition_point(|&s| s <= i) - 1;
        let view = &self.views[v];
        let p = view.pixels[i - self.starts[v]] as usize;
        let (dir, near, far) = view
            .eye
            .pixel_ray(p, self.near, self.far, self.bound)
            .expect("kept pixels unproject (checked in new)");
        TrainRay {
            origin: view.eye.origin,
            dir,
            near,
            far,
            color: [view.rgb[3 * p], view.rgb[3 * p + 1], view.rgb[3 * p + 2]],
            alpha: view.alpha.as_ref().map_or(1.0, |a| a[p]),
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

    /// Rays made on demand are the precomputed ones of the pixels that cross the box, with their colours.
    #[test]
    fn pixel_rays_equal_camera_rays_of_the_kept_pixels() {
        let cam = Camera::new(
            CameraId(1),
            CameraModel::SimpleRadial,
            9,
            7,
            vec![6.0, 4.5, 3.5, 0.05],
        )
        .unwrap();
        let poses = [
            look_at(
                &Vector3::new(0.0, -3.0, 1.0),
                &Vector3::zeros(),
                &Vector3::z(),
            )
            .unwrap(),
            look_at(
                &Vector3::new(2.5, 1.0, 0.5),
                &Vector3::new(0.5, 0.0, 0.0),
                &Vector3::z(),
            )
            .unwrap(),
        ];
        let rgb: Vec<Vec<f32>> = (0..2)
            .map(|v| (0..9 * 7 * 3).map(|i| (i + v * 1000) as f32).collect())
            .collect();
        let views = poses
            .iter()
            .zip(&rgb)
            .map(|(p, c)| (cam.clone(), *p, c.clone()))
            .collect();
        let source = PixelRays::new(views, 0.5, 6.0, Some(1.0));
        let mut want = Vec::new();
        for (v, pose) in poses.iter().enumerate() {
            let mut rays = Rays::default();
            camera_rays(&cam, pose, 0.5, 6.0, Some(1.0), &mut rays);
            for p in 0..rays.len() {
                if rays.near[p] < rays.far[p] {
                    want.push((
                        rays.origins[p],
                        rays.dirs[p],
                        rays.near[p],
                        rays.far[p],
                        v,
                        p,
                    ));
                }
            }
        }
        assert!(
            want.len() > 20 && want.len() < 2 * 63,
            "some pixels miss the box"
        );
        assert_eq!(source.len(), want.len());
        for (i, &(o, d, n, f, v, p)) in want.iter().enumerate() {
            let r = source.ray(i);
            assert_eq!(r.origin, o);
            for (a, b) in r.dir.iter().zip(d) {
                assert!((a - b).abs() < 1e-6, "ray {i}");
            }
            assert!(
                (r.near - n).abs() < 1e-5 && (r.far - f).abs() < 1e-5,
                "ray {i}"
            );
            assert_eq!(
                r.color,
                [rgb[v][3 * p], rgb[v][3 * p + 1], rgb[v][3 * p + 2]]
            );
        }
        let central = source.central();
        assert!(!central.is_empty() && central.len() < want.len());
        for &i in &central {
            let (_, _, _, _, _, p) = want[i as usize];
            let (x, y) = (p % 9, p / 9);
            assert!(
                (2..7).contains(&x) && (1..6).contains(&y),
                "pixel {p} is central"
            );
        }
    }
}
