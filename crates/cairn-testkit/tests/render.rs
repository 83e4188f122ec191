//! The ray-caster: depth that re-projects between views, normals of known surfaces, determinism, an
//! analytic plane and sphere, lens distortion, the demo's photos (written as PNG when
//! `CAIRN_RENDER_DIR` is set) and how fast they render.

use std::path::Path;
use std::time::Instant;

use cairn_core::{Camera, CameraId, CameraModel, Rigid3, UnitQuaternion, Vector2, Vector3};
use cairn_testkit::{
    Light, Material, NO_PRIMITIVE, Primitive, RenderOptions, RenderScene, RenderedView, Shape,
    TestkitError, View, compare, demo_views, views_reconstruction,
};

fn write_png(view: &RenderedView, path: &Path) {
    image::save_buffer(
        path,
        &view.rgb,
        view.width as u32,
        view.height as u32,
        image::ColorType::Rgb8,
    )
    .expect("write png");
}

/// The world point of pixel `(col, row)` from its depth.
fn unproject(view: &View, map: &RenderedView, col: usize, row: usize) -> Option<Vector3<f64>> {
    let z = map.depth_at(col, row) as f64;
    if z <= 0.0 {
        return None;
    }
    let xy = view
        .camera
        .cam_from_img(&Vector2::new(col as f64 + 0.5, row as f64 + 0.5))?;
    let in_cam = z * Vector3::new(xy.x, xy.y, 1.0);
    Some(view.cam_from_world.inverse().apply(&in_cam))
}

fn small_views(lens: Option<(CameraModel, Vec<f64>)>) -> Vec<View> {
    demo_views(12, 256, 192, 230.0, 5, lens).expect("views")
}

/// (a) A point unprojected from one view's depth lands, in another view, on the surface that view's depth
/// and normal describe there: the ray through its projection meets the tangent plane of the nearest
/// pixel's hit at the point itself (to a small fraction of a pixel, measured back in the first view).
/// Points that the other view cannot see (found by tracing from its centre), pixels at an edge and
/// grazing views are left out.
fn check_depth_consistency(views: &[View]) {
    let scene = RenderScene::demo(5).expect("scene");
    let options = RenderOptions {
        samples_per_axis: 1,
        ..RenderOptions::default()
    };
    let maps = scene.render_views(views, &options).expect("render");
    let (mut checked, mut occluded, mut worst_px, mut worst_flat_px) = (0usize, 0usize, 0f64, 0f64);
    for (a, b) in [(0usize, 1usize), (1, 0), (3, 4), (0, 6)] {
        let (va, vb) = (&views[a], &views[b]);
        let (ma, mb) = (&maps[a], &maps[b]);
        for row in (3..ma.height - 3).step_by(7) {
            for col in (3..ma.width - 3).step_by(7) {
                let Some(x) = unproject(va, ma, col, row) else {
                    continue;
                };
                let in_b = vb.cam_from_world.apply(&x);
                let Some(pb) = vb.camera.img_from_cam(&in_b) else {
                    continue;
                };
                // A strong lens folds far off-axis points back into the image: b does not see those.
                let back = vb.camera.cam_from_img(&pb);
                if back.is_none_or(|xy| (xy - in_b.xy() / in_b.z).norm() > 1e-6) {
                    continue;
                }
                if !(pb.x >= 2.0
                    && pb.y >= 2.0
                    && pb.x < mb.width as f64 - 2.0
                    && pb.y < mb.height as f64 - 2.0)
                {
                    continue;
                }
                // Occluded in b: something lies between b's centre and the point.
                let cb = vb.cam_from_world.center();
                let hit = scene
                    .trace(&cb, &(x - cb))
                    .expect("the point itself is hit");
                if hit.t < 1.0 - 1e-6 {
                    occluded += 1;
                    continue;
                }
                let (ib, jb) = (pb.x as usize, pb.y as usize);
                // Only where b's pixel and its neighbours see the same primitive (not at an edge).
                let prim = ma.primitive_at(col, row);
                let edge = (-1i64..=1).any(|dy| {
                    (-1i64..=1).any(|dx| {
                        mb.primitive_at((ib as i64 + dx) as usize, (jb as i64 + dy) as usize)
                            != prim
                    })
                });
                // Nor across a box's edge: the same primitive but another face.
                let n_a =
                    va.cam_from_world.rotation.inverse() * ma.normal_at(col, row).cast::<f64>();
                let n_b = vb.cam_from_world.rotation.inverse() * mb.normal_at(ib, jb).cast::<f64>();
                if edge || n_a.dot(&n_b) < 0.9 {
                    continue;
                }
                // b's surface at its nearest pixel: the hit point and normal, in b's frame.
                let y = unproject(vb, mb, ib, jb).expect("b sees it");
                let y_cam = vb.cam_from_world.apply(&y);
                let n_cam = mb.normal_at(ib, jb).cast::<f64>();
                // The ray through pb, (x, y, 1), meets that tangent plane at depth s.
                let xy = vb.camera.cam_from_img(&pb).expect("invertible");
                let ray = Vector3::new(xy.x, xy.y, 1.0);
                // Not at grazing angles, where depth changes by much from one pixel to the next and no
                // local model predicts it.
                if n_cam.dot(&ray.normalize()).abs() < 0.3 {
                    continue;
                }
                let s = n_cam.dot(&y_cam) / n_cam.dot(&ray);
                let predicted = vb.cam_from_world.inverse().apply(&(s * ray));
                // Back in a, in pixels.
                let pa = va
                    .camera
                    .img_from_cam(&va.cam_from_world.apply(&predicted))
                    .expect("in front of a");
                let err = (pa - Vector2::new(col as f64 + 0.5, row as f64 + 0.5)).norm();
                worst_px = worst_px.max(err);
                // Exact but for rounding on flat surfaces; on a sphere the tangent plane departs from the
                // surface over the up to 0.7 px to the nearest pixel centre.
                let curved = matches!(
                    scene.primitives()[prim as usize].shape,
                    Shape::Sphere { .. }
                );
                let tolerance = if curved { 0.1 } else { 0.005 };
                if !curved {
                    worst_flat_px = worst_flat_px.max(err);
                }
                assert!(
                    err < tolerance,
                    "views {a}->{b} pixel ({col}, {row}) primitive {prim}: {err} px"
                );
                checked += 1;
            }
        }
    }
    assert!(
        checked > 500,
        "only {checked} checked ({occluded} occluded)"
    );
    assert!(occluded > 0, "the demo scene has occlusions");
    eprintln!(
        "depth consistency: {checked} checked, {occluded} occluded, worst {worst_px:.2e} px \
         ({worst_flat_px:.2e} px on flat surfaces)"
    );
}

#[test]
fn depth_reprojects_between_views() {
    check_depth_consistency(&small_views(None));
}

#[test]
fn depth_reprojects_between_distorted_views() {
    check_depth_consistency(&small_views(Some((CameraModel::SimpleRadial, vec![-0.08]))));
    check_depth_consistency(&small_views(Some((
        CameraModel::OpenCv,
        vec![0.05, -0.02, 0.001, -0.0015],
    ))));
}

/// (b) Normals: the ground's is +z in the world, a sphere's is `(X - c) / r`; all are unit and face the
/// camera.
#[test]
fn normals_match_the_surfaces() {
    let scene = RenderScene::demo(5).expect("scene");
    let views = small_views(None);
    let options = RenderOptions {
        samples_per_axis: 1,
        ..RenderOptions::default()
    };
    let (mut ground, mut spheres) = (0, 0);
    for (view, map) in views
        .iter()
        .zip(scene.render_views(&views, &options).expect("render"))
    {
        let world_from_cam = view.cam_from_world.rotation.inverse();
        for row in 0..map.height {
            for col in 0..map.width {
                let prim = map.primitive_at(col, row);
                if prim == NO_PRIMITIVE {
                    assert_eq!(map.normal_at(col, row), Vector3::zeros());
                    continue;
                }
                let n_cam = map.normal_at(col, row).cast::<f64>();
                assert!((n_cam.norm() - 1.0).abs() < 1e-5);
                let xy = view
                    .camera
                    .cam_from_img(&Vector2::new(col as f64 + 0.5, row as f64 + 0.5))
                    .expect("pinhole");
                assert!(
                    n_cam.dot(&Vector3::new(xy.x, xy.y, 1.0)) < 0.0,
                    "faces the camera"
                );
                let n_world = world_from_cam * n_cam;
                let x = unproject(view, &map, col, row).expect("hit has depth");
                match &scene.primitives()[prim as usize].shape {
                    Shape::Plane { .. } => {
                        assert!((n_world - Vector3::z()).norm() < 1e-5, "{n_world}");
                        // f32 depth: relative 1e-7 of a distance of ~10.
                        assert!(x.z.abs() < 1e-4, "on the ground: {x}");
                        ground += 1;
                    }
                    Shape::Sphere { center, radius } => {
                        let expected = (x - center) / *radius;
                        assert!(
                            (n_world - expected).norm() < 1e-4,
                            "{n_world} vs {expected}"
                        );
                        spheres += 1;
                    }
                    Shape::Box { .. } => {}
                }
            }
        }
    }
    assert!(ground > 10_000 && spheres > 1_000, "{ground} {spheres}");
}

/// (c) The same seeds give the same photos; another scene seed or another jitter/noise seed does not.
#[test]
fn renders_are_deterministic_per_seed() {
    let views = demo_views(3, 160, 120, 144.0, 2, None).expect("views");
    let options = RenderOptions {
        noise_std_8bit: 2.0,
        seed: 11,
        ..RenderOptions::default()
    };
    let render = |scene_seed: u64, options: &RenderOptions| {
        RenderScene::demo(scene_seed)
            .expect("scene")
            .render_views(&views, options)
            .expect("render")
    };
    let first = render(1, &options);
    assert_eq!(first, render(1, &options));
    // In a pool of one thread too: rows draw from their own streams.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    assert_eq!(first, pool.install(|| render(1, &options)));
    let other_scene = render(2, &options);
    assert_ne!(first[0].rgb, other_scene[0].rgb);
    assert_ne!(first[0].depth, other_scene[0].depth);
    let other_noise = render(
        1,
        &RenderOptions {
            seed: 12,
            ..options.clone()
        },
    );
    assert_ne!(first[0].rgb, other_noise[0].rgb);
    assert_eq!(
        first[0].depth, other_noise[0].depth,
        "geometry has no jitter"
    );
    // Views of one set get different noise.
    assert_ne!(first[0].rgb, first[1].rgb);
    // Another camera seed moves the cameras.
    let moved = demo_views(3, 160, 120, 144.0, 3, None).expect("views");
    assert_ne!(moved[0].cam_from_world, views[0].cam_from_world);
    assert_eq!(
        demo_views(3, 160, 120, 144.0, 2, None).expect("views"),
        views
    );
}

fn material() -> Material {
    Material {
        color: [0.6, 0.6, 0.6],
        feature_size: 0.1,
        seed: 1,
    }
}

fn camera(size: u64, focal: f64) -> Camera {
    Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        size,
        size,
        CameraModel::Pinhole.default_params(focal, size, size),
    )
    .expect("camera")
}

/// (d) A plane facing the camera at distance 5 has depth 5 everywhere (z-depth, not ray length) and
/// normal (0, 0, -1); a sphere of radius 1 at distance 4 has depth 3 at the centre pixel.
#[test]
fn analytic_plane_and_sphere() {
    let wall = Primitive {
        shape: Shape::Plane {
            origin: Vector3::new(0.0, 0.0, 5.0),
            u_axis: Vector3::x(),
            v_axis: Vector3::y(),
            half_extent: [f64::INFINITY, f64::INFINITY],
        },
        material: material(),
    };
    let scene =
        RenderScene::new(vec![wall.clone()], Light::default(), [[0.5; 3]; 2]).expect("scene");
    let cam = camera(101, 80.0);
    let map = scene
        .render(&cam, &Rigid3::identity(), &RenderOptions::default())
        .expect("render");
    assert_eq!(map.depth_at(50, 50), 5.0);
    assert!(map.depth.iter().all(|&d| (d - 5.0).abs() < 1e-5));
    assert!((map.normal_at(50, 50) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
    assert!(map.primitive.iter().all(|&p| p == 0));

    // The same from a moved and turned camera: the wall 5 in front of it.
    let rotation = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7);
    let center = Vector3::new(1.0, 2.0, -3.0);
    let pose = Rigid3::from_center(rotation, &center);
    let normal = pose.viewing_direction();
    let (u, v) = (
        pose.rotation.inverse() * Vector3::x(),
        pose.rotation.inverse() * Vector3::y(),
    );
    let moved = Primitive {
        shape: Shape::Plane {
            origin: center + 5.0 * normal,
            u_axis: u,
            v_axis: v,
            half_extent: [f64::INFINITY, f64::INFINITY],
        },
        ..wall
    };
    let scene = RenderScene::new(vec![moved], Light::default(), [[0.5; 3]; 2]).expect("scene");
    let map = scene
        .render(&cam, &pose, &RenderOptions::default())
        .expect("render");
    assert!(map.depth.iter().all(|&d| (d - 5.0).abs() < 1e-5));

    let ball = Primitive {
        shape: Shape::Sphere {
            center: Vector3::new(0.0, 0.0, 4.0),
            radius: 1.0,
        },
        material: material(),
    };
    let scene = RenderScene::new(vec![ball], Light::default(), [[0.5; 3]; 2]).expect("scene");
    let map = scene
        .render(&cam, &Rigid3::identity(), &RenderOptions::default())
        .expect("render");
    assert!((map.depth_at(50, 50) - 3.0).abs() < 1e-6);
    assert!((map.normal_at(50, 50) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
    // The corner sees past the sphere: nothing there.
    assert_eq!(map.depth_at(0, 0), 0.0);
    assert_eq!(map.primitive_at(0, 0), NO_PRIMITIVE);
    // The silhouette: a pixel whose centre ray is tangent-ish is hit exactly when it passes within r.
    for row in 0..101 {
        for col in 0..101 {
            let d = Vector3::new(
                (col as f64 + 0.5 - 50.5) / 80.0,
                (row as f64 + 0.5 - 50.5) / 80.0,
                1.0,
            );
            // Distance from the sphere's centre to the ray.
            let c = Vector3::new(0.0, 0.0, 4.0);
            let dist = (c - d * (c.dot(&d) / d.norm_squared())).norm();
            if (dist - 1.0).abs() > 1e-6 {
                assert_eq!(
                    map.primitive_at(col, row) == 0,
                    dist < 1.0,
                    "({col}, {row})"
                );
            }
        }
    }
}

/// A box seen face-on: depth at its front face, and the texture turns with the box.
#[test]
fn boxes_have_their_faces_and_carry_their_texture() {
    let cam = camera(64, 60.0);
    let make = |center: Vector3<f64>, yaw: f64| {
        RenderScene::new(
            vec![Primitive {
                shape: Shape::Box {
                    center,
                    world_from_box: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                    half_size: Vector3::new(1.0, 1.0, 0.5),
                },
                material: material(),
            }],
            Light {
                shadows: false,
                ..Light::default()
            },
            [[0.0; 3]; 2],
        )
        .expect("scene")
    };
    let scene = make(Vector3::new(0.0, 0.0, 5.0), 0.0);
    let map = scene
        .render(&cam, &Rigid3::identity(), &RenderOptions::default())
        .expect("render");
    assert!((map.depth_at(32, 32) - 4.5).abs() < 1e-6);
    assert!((map.normal_at(32, 32) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
    // Moving the box and the camera together changes nothing.
    let shift = Vector3::new(3.0, -1.0, 2.0);
    let moved = make(Vector3::new(0.0, 0.0, 5.0) + shift, 0.0);
    let pose = Rigid3::from_center(UnitQuaternion::identity(), &shift);
    let moved_map = moved
        .render(&cam, &pose, &RenderOptions::default())
        .expect("render");
    let max_diff = map
        .rgb
        .iter()
        .zip(&moved_map.rgb)
        .map(|(a, b)| a.abs_diff(*b))
        .max();
    assert!(max_diff <= Some(1), "{max_diff:?}");
    // Turning the box by a quarter turn about z (the camera's axis) shows the same face turned: the
    // texture lives in the box's frame. Its front face stays at depth 4.5.
    let turned = make(Vector3::new(0.0, 0.0, 5.0), std::f64::consts::FRAC_PI_2);
    let turned_map = turned
        .render(&cam, &Rigid3::identity(), &RenderOptions::default())
        .expect("render");
    assert!((turned_map.depth_at(32, 32) - 4.5).abs() < 1e-6);
}

#[test]
fn bad_input_is_an_error() {
    let invalid_field = |r: Result<RenderScene, TestkitError>| match r {
        Err(TestkitError::InvalidConfig { field, .. }) => field,
        other => panic!("expected InvalidConfig, got {other:?}"),
    };
    let plane = |u: Vector3<f64>| Primitive {
        shape: Shape::Plane {
            origin: Vector3::zeros(),
            u_axis: u,
            v_axis: Vector3::y(),
            half_extent: [1.0, 1.0],
        },
        material: material(),
    };
    let sky = [[0.5; 3]; 2];
    assert_eq!(
        invalid_field(RenderScene::new(
            vec![plane(Vector3::new(1.0, 0.1, 0.0))],
            Light::default(),
            sky
        )),
        "Shape::Plane"
    );
    let ball = |r: f64| Primitive {
        shape: Shape::Sphere {
            center: Vector3::zeros(),
            radius: r,
        },
        material: material(),
    };
    assert_eq!(
        invalid_field(RenderScene::new(vec![ball(0.0)], Light::default(), sky)),
        "Shape::Sphere"
    );
    let dark = Light {
        direction_to_light: Vector3::zeros(),
        ..Light::default()
    };
    assert_eq!(
        invalid_field(RenderScene::new(vec![ball(1.0)], dark, sky)),
        "light.direction_to_light"
    );
    let scene = RenderScene::new(vec![ball(1.0)], Light::default(), sky).expect("scene");
    let options = RenderOptions {
        samples_per_axis: 0,
        ..RenderOptions::default()
    };
    assert!(matches!(
        scene.render(&camera(8, 8.0), &Rigid3::identity(), &options),
        Err(TestkitError::InvalidConfig {
            field: "samples_per_axis",
            ..
        })
    ));
    assert!(demo_views(1, 64, 48, 50.0, 0, None).is_err());
    assert!(demo_views(4, 64, 48, -1.0, 0, None).is_err());
    assert!(demo_views(4, 64, 48, 50.0, 0, Some((CameraModel::OpenCv, vec![0.1]))).is_err());
}

/// The truth of the demo views compares perfectly with itself (and so can judge a reconstruction of the
/// photos); neighbouring views are 20° to 40° apart.
#[test]
fn demo_views_make_a_ring_truth() {
    let views = demo_views(12, 1024, 768, 920.0, 0, None).expect("views");
    let truth = views_reconstruction(&views).expect("truth");
    assert_eq!(truth.num_reg_images(), 12);
    let report = compare(&truth, &truth).expect("comparable");
    assert!(report.max_rotation_error_deg < 1e-9);
    for (a, b) in views.iter().zip(views.iter().cycle().skip(1)) {
        let angle = cairn_testkit::rotation_angle_deg(
            &a.cam_from_world.rotation,
            &b.cam_from_world.rotation,
        );
        assert!(
            (20.0..40.0).contains(&angle),
            "{} -> {}: {angle}°",
            a.name,
            b.name
        );
    }
}

/// The demo's photos: most pixels textured, nearly all of them see something, and 12 views of 1024 × 768
/// render in seconds (printed; run with `--nocapture`; `CAIRN_RENDER_SAMPLES=n` renders `n × n` samples per
/// pixel). With `CAIRN_RENDER_DIR` set, writes the PNGs to its `images/` and the true cameras and poses as
/// a COLMAP text model to its `truth/` (and always writes the first photo into the target's temporary
/// directory).
#[test]
fn demo_photos_render_quickly() {
    let scene = RenderScene::demo(0).expect("scene");
    let views = demo_views(12, 1024, 768, 920.0, 0, None).expect("views");
    let samples_per_axis = std::env::var("CAIRN_RENDER_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(RenderOptions::default().samples_per_axis);
    let options = RenderOptions {
        noise_std_8bit: 1.0,
        samples_per_axis,
        ..RenderOptions::default()
    };
    let start = Instant::now();
    let photos = scene.render_views(&views, &options).expect("render");
    let seconds = start.elapsed().as_secs_f64();
    eprintln!(
        "rendered {} views of 1024x768, {samples_per_axis}x{samples_per_axis} samples, in {seconds:.2} s \
         ({} threads)",
        photos.len(),
        rayon::current_num_threads()
    );
    for photo in &photos {
        let hit = photo
            .primitive
            .iter()
            .filter(|&&p| p != NO_PRIMITIVE)
            .count();
        assert!(hit as f64 > 0.7 * photo.primitive.len() as f64, "{hit}");
        // Texture everywhere on the surfaces: the gradient is large on a good share of the pixels.
        let gray = photo.gray();
        let strong = gray.windows(2).filter(|w| w[0].abs_diff(w[1]) > 8).count();
        assert!(strong as f64 > 0.05 * gray.len() as f64, "{strong}");
    }
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    write_png(&photos[0], &tmp.join("render_demo_0001.png"));
    if let Some(dir) = std::env::var_os("CAIRN_RENDER_DIR") {
        let dir = Path::new(&dir);
        let (images, truth) = (dir.join("images"), dir.join("truth"));
        std::fs::create_dir_all(&images).expect("create dir");
        for (view, photo) in views.iter().zip(&photos) {
            write_png(photo, &images.join(&view.name));
        }
        write_colmap_text(&views, &truth);
    }
}

/// The true cameras and poses as a COLMAP text model (no points), for `cairn evaluate --format colmap`.
fn write_colmap_text(views: &[View], dir: &Path) {
    use std::fmt::Write;
    std::fs::create_dir_all(dir).expect("create dir");
    let mut cameras = String::new();
    let mut images = String::new();
    for (i, view) in views.iter().enumerate() {
        let c = &view.camera;
        if i == 0 || views[i - 1].camera.id != c.id {
            let params: Vec<String> = c.params.iter().map(|p| format!("{p:.17}")).collect();
            writeln!(
                cameras,
                "{} {} {} {} {}",
                c.id.0,
                c.model.name(),
                c.width,
                c.height,
                params.join(" ")
            )
            .expect("string");
        }
        let (q, t) = (
            view.cam_from_world.rotation,
            view.cam_from_world.translation,
        );
        writeln!(
            images,
            "{} {:.17} {:.17} {:.17} {:.17} {:.17} {:.17} {:.17} {} {}\n",
            i + 1,
            q.w,
            q.i,
            q.j,
            q.k,
            t.x,
            t.y,
            t.z,
            c.id.0,
            view.name
        )
        .expect("string");
    }
    std::fs::write(dir.join("cameras.txt"), cameras).expect("write");
    std::fs::write(dir.join("images.txt"), images).expect("write");
    std::fs::write(dir.join("points3D.txt"), "").expect("write");
}
