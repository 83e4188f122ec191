use super::*;

struct SplitMix(u64);
impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn gaussian(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
    fn unit_vector(&mut self) -> [f64; 3] {
        loop {
            let v = [self.gaussian(), self.gaussian(), self.gaussian()];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if n > 1e-6 {
                return [v[0] / n, v[1] / n, v[2] / n];
            }
        }
    }
}

const CENTER: [f64; 3] = [0.3, -0.2, 0.5];
const RADIUS: f64 = 1.0;

fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// A noisy sampled sphere seen by the 8 cameras at the corners of a cube around it; a point is seen
/// by the cameras in front of its tangent plane.
struct SphereScene {
    positions: Vec<[f64; 3]>,
    colors: Vec<[u8; 3]>,
    visibility: Vec<Vec<u32>>,
    cameras: Vec<[f64; 3]>,
}

fn sphere_scene(num_points: usize, noise: f64, seed: u64) -> SphereScene {
    let mut rng = SplitMix(seed);
    let mut cameras = Vec::new();
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let d = 3.0 * RADIUS / 3f64.sqrt();
                cameras.push([CENTER[0] + sx * d, CENTER[1] + sy * d, CENTER[2] + sz * d]);
            }
        }
    }
    let mut positions = Vec::new();
    let mut colors = Vec::new();
    let mut visibility = Vec::new();
    for _ in 0..num_points {
        let n = rng.unit_vector();
        let r = RADIUS * (1.0 + noise * rng.gaussian());
        let p = [
            CENTER[0] + r * n[0],
            CENTER[1] + r * n[1],
            CENTER[2] + r * n[2],
        ];
        let seen: Vec<u32> = cameras
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                let to_camera = sub(c, &p);
                dot(&to_camera, &n) > 0.1 * dot(&to_camera, &to_camera).sqrt()
            })
            .map(|(i, _)| i as u32)
            .collect();
        positions.push(p);
        colors.push([
            (128.0 + 127.0 * n[0]) as u8,
            (128.0 + 127.0 * n[1]) as u8,
            77,
        ]);
        visibility.push(seen);
    }
    SphereScene {
        positions,
        colors,
        visibility,
        cameras,
    }
}

/// Fraction of rays from the centre (in random directions) that cross the mesh exactly once: a closed
/// surface around the centre that is star-shaped from it is crossed once by every ray.
fn single_crossing_fraction(mesh: &TriangleMesh, samples: usize, seed: u64) -> f64 {
    let mut rng = SplitMix(seed);
    let relative: Vec<[f64; 3]> = mesh.positions.iter().map(|p| sub(p, &CENTER)).collect();
    let mut once = 0;
    for _ in 0..samples {
        let u = rng.unit_vector();
        let mut hits = 0;
        for f in &mesh.faces {
            let (a, b, c) = (
                &relative[f[0] as usize],
                &relative[f[1] as usize],
                &relative[f[2] as usize],
            );
            let s0 = dot(&cross(a, b), &u);
            let s1 = dot(&cross(b, c), &u);
            let s2 = dot(&cross(c, a), &u);
            let inside = (s0 > 0.0 && s1 > 0.0 && s2 > 0.0) || (s0 < 0.0 && s1 < 0.0 && s2 < 0.0);
            // The ray, not the line through the centre: the triangle must be in front.
            if inside && dot(a, &u) > 0.0 {
                hits += 1;
            }
        }
        if hits == 1 {
            once += 1;
        }
    }
    once as f64 / samples as f64
}

#[test]
fn a_sphere_seen_by_eight_cameras_gives_a_closed_outward_surface_on_it() {
    let scene = sphere_scene(20_000, 0.002, 11);
    let (mesh, report) = delaunay_mesh(
        &scene.positions,
        Some(&scene.colors),
        &scene.visibility,
        &scene.cameras,
        &DelaunayOptions::default(),
    )
    .expect("mesh");
    mesh.check().expect("consistent mesh");
    assert_eq!(report.points_inserted, 20_000);
    // Noise is 8 % of the spacing: the surface may skip some points but passes through most.
    assert!(report.vertices > 10_000, "{report:?}");
    assert_eq!(
        mesh.colors.as_ref().map(Vec::len),
        Some(mesh.positions.len())
    );

    // Vertices on the true surface within 1 % of the radius.
    let worst = mesh
        .positions
        .iter()
        .map(|p| (dot(&sub(p, &CENTER), &sub(p, &CENTER)).sqrt() - RADIUS).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.01 * RADIUS, "a vertex is {worst} off the sphere");

    // Coverage: rays from the centre cross the surface once.
    let covered = single_crossing_fraction(&mesh, 2000, 99);
    assert!(
        covered >= 0.99,
        "only {covered} of the rays cross the surface exactly once"
    );

    // Orientation: normals point away from the centre.
    let outward = mesh
        .faces
        .iter()
        .filter(|f| {
            let [a, b, c] = f.map(|i| mesh.positions[i as usize]);
            let normal = cross(&sub(&b, &a), &sub(&c, &a));
            dot(&normal, &sub(&a, &CENTER)) > 0.0
        })
        .count();
    assert!(
        outward as f64 >= 0.99 * mesh.faces.len() as f64,
        "{outward} of {} faces point outward",
        mesh.faces.len()
    );
    let normals = mesh.normals.as_ref().expect("normals");
    let radial = mesh
        .positions
        .iter()
        .zip(normals)
        .filter(|(p, n)| {
            let r = sub(p, &CENTER);
            dot(&r, &n.map(f64::from)) > 0.9 * dot(&r, &r).sqrt()
        })
        .count();
    assert!(
        radial as f64 >= 0.98 * normals.len() as f64,
        "{radial} of {} vertex normals within 25 degrees of the radius",
        normals.len()
    );

    // Watertight: every edge is shared by exactly two faces, once in each direction.
    let mut directed: Vec<(u32, u32)> = mesh
        .faces
        .iter()
        .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
        .collect();
    directed.sort_unstable();
    let unmatched = directed
        .iter()
        .filter(|&&(a, b)| directed.binary_search(&(b, a)).is_err())
        .count();
    assert!(
        unmatched as f64 <= 0.001 * directed.len() as f64,
        "{unmatched} of {} half-edges have no opposite",
        directed.len()
    );
}

/// An open scene, as a facade or a ground: a square ground patch with a box on it, seen from a ring of
/// cameras above. The matter behind the ground is outside the points' convex hull.
#[test]
fn a_box_on_the_ground_seen_from_above_is_reconstructed() {
    let mut rng = SplitMix(31);
    let cameras: Vec<[f64; 3]> = (0..10)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 10.0;
            [2.5 * a.cos(), 2.5 * a.sin(), 1.5]
        })
        .collect();
    // Surface samples with their true normals: the ground outside the box and the box's 5 faces.
    let sample = |rng: &mut SplitMix| -> ([f64; 3], [f64; 3]) {
        loop {
            let face = rng.next() % 7;
            let (u, v) = (rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0);
            let (p, n) = match face {
                0..=1 => ([u, v, 0.0], [0.0, 0.0, 1.0]),
                2 => ([0.3 * u, 0.3 * v, 0.4], [0.0, 0.0, 1.0]),
                3 => ([0.3, 0.3 * u, 0.2 + 0.2 * v], [1.0, 0.0, 0.0]),
                4 => ([-0.3, 0.3 * u, 0.2 + 0.2 * v], [-1.0, 0.0, 0.0]),
                5 => ([0.3 * u, 0.3, 0.2 + 0.2 * v], [0.0, 1.0, 0.0]),
                _ => ([0.3 * u, -0.3, 0.2 + 0.2 * v], [0.0, -1.0, 0.0]),
            };
            if face <= 1 && p[0].abs() < 0.3 && p[1].abs() < 0.3 {
                continue;
            }
            return (p, n);
        }
    };
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    let mut visibility = Vec::new();
    for _ in 0..30_000 {
        let (p, n) = sample(&mut rng);
        // The ground is exactly flat (a hull facet with nothing of the cloud behind it), the box noisy.
        let mut noisy = [p[0], p[1], p[2]].map(|x| x + 0.001 * rng.gaussian());
        if p[2] == 0.0 {
            noisy[2] = 0.0;
        }
        let seen: Vec<u32> = cameras
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                let to_camera = sub(c, &p);
                dot(&to_camera, &n) > 0.1 * dot(&to_camera, &to_camera).sqrt()
            })
            .map(|(i, _)| i as u32)
            .collect();
        if seen.is_empty() {
            continue;
        }
        positions.push(noisy);
        normals.push(n);
        visibility.push(seen);
    }
    let (mesh, report) = delaunay_mesh(
        &positions,
        None,
        &visibility,
        &cameras,
        &DelaunayOptions::default(),
    )
    .expect("mesh");
    mesh.check().expect("consistent mesh");
    // Coverage: true surface samples (away from the patch's border) have a mesh face nearby.
    let centroids: Vec<([f64; 3], [f64; 3])> = mesh
        .faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| mesh.positions[i as usize]);
            (
                [
                    (a[0] + b[0] + c[0]) / 3.0,
                    (a[1] + b[1] + c[1]) / 3.0,
                    (a[2] + b[2] + c[2]) / 3.0,
                ],
                cross(&sub(&b, &a), &sub(&c, &a)),
            )
        })
        .collect();
    let mut covered = 0;
    let mut tested = 0;
    let mut check_rng = SplitMix(77);
    while tested < 1000 {
        let (p, _) = sample(&mut check_rng);
        if p[0].abs() > 0.9 || p[1].abs() > 0.9 {
            continue;
        }
        tested += 1;
        if centroids.iter().any(|(c, _)| {
            let d = sub(c, &p);
            dot(&d, &d) < 0.03 * 0.03
        }) {
            covered += 1;
        }
    }
    assert!(
        covered >= 950,
        "{covered} of 1000 surface samples have a face within 0.03; {report:?}"
    );
    // Orientation: faces near a sample face the same way as the true surface there.
    let mut agree = 0;
    let mut near = 0;
    for (c, normal) in &centroids {
        // The true normal of the closest surface part: the box or the ground.
        let on_box = c[0].abs() < 0.31 && c[1].abs() < 0.31 && c[2] > 0.005;
        let truth = if !on_box || (c[2] - 0.4).abs() < 0.01 {
            [0.0, 0.0, 1.0]
        } else if (c[0].abs() - 0.3).abs() < 0.01 {
            [c[0].signum(), 0.0, 0.0]
        } else if (c[1].abs() - 0.3).abs() < 0.01 {
            [0.0, c[1].signum(), 0.0]
        } else {
            continue;
        };
        if c[0].abs() > 0.9 || c[1].abs() > 0.9 {
            continue;
        }
        near += 1;
        if dot(normal, &truth) > 0.0 {
            agree += 1;
        }
    }
    assert!(
        agree as f64 >= 0.95 * near as f64,
        "{agree} of {near} faces face the free side"
    );
}

#[test]
fn outliers_in_free_space_are_carved_away() {
    let mut scene = sphere_scene(20_000, 0.002, 14);
    // 2 % outliers scattered between the sphere and the cameras, each claimed by two cameras.
    let mut rng = SplitMix(15);
    for _ in 0..400 {
        let n = rng.unit_vector();
        let r = RADIUS * (1.1 + 0.8 * rng.uniform());
        scene.positions.push([
            CENTER[0] + r * n[0],
            CENTER[1] + r * n[1],
            CENTER[2] + r * n[2],
        ]);
        scene.colors.push([255, 0, 0]);
        let a = (rng.next() % 8) as u32;
        scene
            .visibility
            .push(vec![a, (a + 1 + (rng.next() % 7) as u32) % 8]);
    }
    let (mesh, report) = delaunay_mesh(
        &scene.positions,
        Some(&scene.colors),
        &scene.visibility,
        &scene.cameras,
        &DelaunayOptions::default(),
    )
    .expect("mesh");
    let off = mesh
        .positions
        .iter()
        .filter(|p| (dot(&sub(p, &CENTER), &sub(p, &CENTER)).sqrt() - RADIUS).abs() > 0.01 * RADIUS)
        .count();
    assert!(off <= 5, "{off} mesh vertices are outliers; {report:?}");
    let covered = single_crossing_fraction(&mesh, 1000, 7);
    assert!(
        covered >= 0.98,
        "only {covered} of the rays cross the surface exactly once"
    );
}

#[test]
fn thinning_merges_close_points_and_keeps_the_surface() {
    let scene = sphere_scene(20_000, 0.001, 12);
    let options = DelaunayOptions {
        min_point_distance: 0.02,
        threads: 1,
        ..Default::default()
    };
    let (mesh, report) = delaunay_mesh(
        &scene.positions,
        None,
        &scene.visibility,
        &scene.cameras,
        &options,
    )
    .expect("mesh");
    assert!(report.points_merged > 2_000, "{report:?}");
    assert_eq!(report.points_inserted + report.points_merged, 20_000);
    assert!(mesh.colors.is_none());
    // Kept points are at least the merging distance apart.
    let mut positions = mesh.positions.clone();
    positions.sort_by(|a, b| a[0].total_cmp(&b[0]));
    for (i, p) in positions.iter().enumerate() {
        for q in &positions[i + 1..] {
            if q[0] - p[0] >= 0.02 {
                break;
            }
            let d = sub(p, q);
            assert!(
                dot(&d, &d).sqrt() >= 0.02,
                "kept points {p:?} and {q:?} are too close"
            );
        }
    }
    let covered = single_crossing_fraction(&mesh, 1000, 5);
    assert!(
        covered >= 0.99,
        "only {covered} of the rays cross the surface exactly once"
    );
}

#[test]
fn the_same_input_gives_the_same_mesh_with_any_thread_count() {
    let scene = sphere_scene(5_000, 0.002, 13);
    let mesh_with = |threads| {
        let options = DelaunayOptions {
            threads,
            ..Default::default()
        };
        delaunay_mesh(
            &scene.positions,
            None,
            &scene.visibility,
            &scene.cameras,
            &options,
        )
        .expect("mesh")
        .0
    };
    assert_eq!(mesh_with(1), mesh_with(2));
}

#[test]
fn degenerate_clouds_give_a_result_not_a_panic() {
    let cameras = [[0.5, 0.5, 3.0], [0.2, 0.1, 2.0]];
    // A flat grid seen from above (every point co-planar, many co-circular), then points on a line.
    let mut grid = Vec::new();
    for i in 0..30 {
        for j in 0..30 {
            grid.push([i as f64 / 29.0, j as f64 / 29.0, 0.0]);
        }
    }
    let line: Vec<[f64; 3]> = (0..50).map(|i| [i as f64, 2.0 * i as f64, 0.5]).collect();
    for (points, expected_faces) in [(grid, 2 * 29 * 29), (line, 0)] {
        let visibility = vec![vec![0u32, 1]; points.len()];
        let options = DelaunayOptions {
            min_component_faces: 0,
            ..Default::default()
        };
        let (mesh, _) =
            delaunay_mesh(&points, None, &visibility, &cameras, &options).expect("mesh");
        mesh.check().expect("consistent mesh");
        // The flat grid is a hull facet with nothing behind it: still reconstructed, facing the cameras.
        assert!(
            mesh.faces.len() as f64 >= 0.95 * expected_faces as f64
                && mesh.faces.len() <= expected_faces,
            "{} faces, {expected_faces} expected",
            mesh.faces.len()
        );
        for f in &mesh.faces {
            let [a, b, c] = f.map(|i| mesh.positions[i as usize]);
            assert!(
                cross(&sub(&b, &a), &sub(&c, &a))[2] > 0.0,
                "a face looks down"
            );
        }
        assert!(mesh.positions.iter().all(|p| points.contains(p)));
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let scene = sphere_scene(100, 0.0, 1);
    let options = DelaunayOptions::default();
    let invalid_input = |r: Result<(TriangleMesh, DelaunayReport), MeshError>| {
        matches!(r, Err(MeshError::InvalidInput(_)))
    };
    let p = &scene.positions;
    let v = &scene.visibility;
    let c = &scene.cameras;
    assert!(invalid_input(delaunay_mesh(p, None, &v[..99], c, &options)));
    assert!(invalid_input(delaunay_mesh(
        p,
        Some(&scene.colors[..5]),
        v,
        c,
        &options
    )));
    assert!(invalid_input(delaunay_mesh(
        &p[..3],
        None,
        &v[..3],
        c,
        &options
    )));
    assert!(invalid_input(delaunay_mesh(p, None, v, &[], &options)));
    let mut bad_camera = v.clone();
    bad_camera[7].push(8);
    assert!(invalid_input(delaunay_mesh(
        p,
        None,
        &bad_camera,
        c,
        &options
    )));
    let mut not_finite = p.clone();
    not_finite[3][1] = f64::NAN;
    assert!(invalid_input(delaunay_mesh(
        &not_finite,
        None,
        v,
        c,
        &options
    )));
    // Four copies of one point: fewer than 4 distinct points.
    let same = vec![[1.0, 2.0, 3.0]; 6];
    let seen = vec![vec![0u32]; 6];
    assert!(invalid_input(delaunay_mesh(
        &same, None, &seen, c, &options
    )));

    for (options, field) in [
        (
            DelaunayOptions {
                min_point_distance: -1.0,
                ..Default::default()
            },
            "min_point_distance",
        ),
        (
            DelaunayOptions {
                visibility_sigma: 0.0,
                ..Default::default()
            },
            "visibility_sigma",
        ),
        (
            DelaunayOptions {
                distance_sigma_factor: f64::NAN,
                ..Default::default()
            },
            "distance_sigma_factor",
        ),
        (
            DelaunayOptions {
                quality_regularization: -0.5,
                ..Default::default()
            },
            "quality_regularization",
        ),
        (
            DelaunayOptions {
                max_side_length_factor: f64::INFINITY,
                ..Default::default()
            },
            "max_side_length_factor",
        ),
    ] {
        match delaunay_mesh(p, None, v, c, &options) {
            Err(MeshError::InvalidOption { field: f, .. }) => assert_eq!(f, field),
            other => panic!(
                "{field}: expected InvalidOption, got {:?}",
                other.map(|r| r.1)
            ),
        }
    }
}

/// Timing on large clouds: `cargo test -p cairn-mesh --release timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing_on_large_spheres() {
    let runs: Vec<(usize, usize)> = match std::env::var("CAIRN_TIMING_POINTS") {
        // "points" or "points,threads"
        Ok(text) => {
            let mut parts = text.split(',').map(|s| s.trim().parse::<usize>().ok());
            let points = parts.next().flatten().unwrap_or(300_000);
            vec![(points, parts.next().flatten().unwrap_or(1))]
        }
        Err(_) => vec![(300_000, 1), (600_000, 1), (600_000, 2)],
    };
    for (points, threads) in runs {
        let scene = sphere_scene(points, 0.002, 21);
        let options = DelaunayOptions {
            threads,
            ..Default::default()
        };
        let started = Instant::now();
        let (mesh, report) = delaunay_mesh(
            &scene.positions,
            None,
            &scene.visibility,
            &scene.cameras,
            &options,
        )
        .expect("mesh");
        println!(
            "{points} points, {threads} threads: {:.2} s, {} faces, {} vertices, {} rays, {} tetrahedra\n  {:?}",
            started.elapsed().as_secs_f64(),
            mesh.faces.len(),
            mesh.positions.len(),
            report.rays,
            report.tetrahedra,
            report.times_s
        );
    }
}
