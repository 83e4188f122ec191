use super::*;
use crate::marching_cubes::check::edge_defects;

/// A small seeded generator (SplitMix64), so the tests need no dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn unit_vector(&mut self) -> [f64; 3] {
        loop {
            let v = [self.normal(), self.normal(), self.normal()];
            let len = norm(v);
            if len > 1e-9 {
                return v.map(|x| x / len);
            }
        }
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

const CENTRE: [f64; 3] = [0.1, -0.2, 0.3];
const RADIUS: f64 = 1.0;

fn sphere_samples(n: usize, noise: f64, seed: u64) -> (Vec<[f64; 3]>, Vec<[f32; 3]>) {
    let mut rng = Rng(seed);
    let mut p = Vec::with_capacity(n);
    let mut nrm = Vec::with_capacity(n);
    for _ in 0..n {
        let d = rng.unit_vector();
        let r = RADIUS * (1.0 + noise * rng.normal());
        p.push([0, 1, 2].map(|a| CENTRE[a] + r * d[a]));
        // Normals perturbed too, as estimated normals would be.
        let bent = [0, 1, 2].map(|a| d[a] + 2.0 * noise * rng.normal());
        let len = norm(bent);
        nrm.push(bent.map(|v| (v / len) as f32));
    }
    (p, nrm)
}

fn options(depth: u32) -> PoissonOptions {
    PoissonOptions {
        depth,
        trim: 0.0,
        threads: 1,
        ..Default::default()
    }
}

/// Mean and max of |distance to the sphere| over the vertices, in radii.
fn sphere_errors(mesh: &TriangleMesh) -> (f64, f64) {
    let d: Vec<f64> = mesh
        .positions
        .iter()
        .map(|p| (norm(sub(*p, CENTRE)) - RADIUS).abs() / RADIUS)
        .collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    (mean, d.iter().cloned().fold(0.0, f64::max))
}

/// Vertices − edges + faces.
fn euler_characteristic(mesh: &TriangleMesh) -> i64 {
    let mut edges = std::collections::HashSet::new();
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            edges.insert((a.min(b), a.max(b)));
        }
    }
    mesh.num_vertices() as i64 - edges.len() as i64 + mesh.num_faces() as i64
}

/// The fraction of faces whose geometric normal points away from `inside_dir(centroid)`'s opposite.
fn outward_fraction(mesh: &TriangleMesh, outward: impl Fn([f64; 3]) -> [f64; 3]) -> f64 {
    let good = mesh
        .faces
        .iter()
        .filter(|f| {
            let [a, b, c] = f.map(|v| mesh.positions[v as usize]);
            let u = sub(b, a);
            let w = sub(c, a);
            let n = [
                u[1] * w[2] - u[2] * w[1],
                u[2] * w[0] - u[0] * w[2],
                u[0] * w[1] - u[1] * w[0],
            ];
            let m = [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0);
            let o = outward(m);
            n[0] * o[0] + n[1] * o[1] + n[2] * o[2] > 0.0
        })
        .count();
    good as f64 / mesh.num_faces() as f64
}

#[test]
fn sphere_is_close_closed_and_outward() {
    let (p, n) = sphere_samples(20_000, 0.0, 1);
    let (mesh, report) = poisson(&p, &n, None, &options(7)).unwrap();
    assert!(mesh.check().is_ok());
    let (mean, max) = sphere_errors(&mesh);
    eprintln!(
        "sphere: {} vertices, {} faces, mean {mean:.5} max {max:.5}, report {report:?}",
        mesh.num_vertices(),
        mesh.num_faces()
    );
    // Measured: mean 0.03 %, max 0.2 % of the radius (a depth-7 cell is 1.7 % of it).
    assert!(mean < 0.002, "mean distance {mean} radii");
    assert!(max < 0.01, "max distance {max} radii");
    assert_eq!(edge_defects(&mesh.faces), (0, 0), "not closed / oriented");
    assert_eq!(euler_characteristic(&mesh), 2);
    assert_eq!(outward_fraction(&mesh, |m| sub(m, CENTRE)), 1.0);
    let normals = mesh.normals.as_ref().unwrap();
    let outward = mesh
        .positions
        .iter()
        .zip(normals)
        .filter(|(p, nrm)| {
            let r = sub(**p, CENTRE);
            r[0] * nrm[0] as f64 + r[1] * nrm[1] as f64 + r[2] * nrm[2] as f64 > 0.0
        })
        .count();
    assert_eq!(outward, mesh.num_vertices());
}

#[test]
fn torus_is_close_and_has_genus_one() {
    let (big, small) = (1.0, 0.4);
    let mut rng = Rng(7);
    let mut p = Vec::new();
    let mut nrm = Vec::new();
    // Uniform on the surface: accept the tube angle with probability ∝ the local circumference.
    while p.len() < 30_000 {
        let u = rng.uniform() * std::f64::consts::TAU;
        let v = rng.uniform() * std::f64::consts::TAU;
        if rng.uniform() * (big + small) > big + small * v.cos() {
            continue;
        }
        let ring = big + small * v.cos();
        p.push([ring * u.cos(), ring * u.sin(), small * v.sin()]);
        nrm.push([
            (v.cos() * u.cos()) as f32,
            (v.cos() * u.sin()) as f32,
            v.sin() as f32,
        ]);
    }
    let (mesh, _) = poisson(&p, &nrm, None, &options(7)).unwrap();
    let dist = |q: &[f64; 3]| {
        let ring = (q[0] * q[0] + q[1] * q[1]).sqrt() - big;
        (ring * ring + q[2] * q[2]).sqrt() - small
    };
    let d: Vec<f64> = mesh.positions.iter().map(|q| dist(q).abs()).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let max = d.iter().cloned().fold(0.0, f64::max);
    eprintln!("torus: mean {mean:.5} max {max:.5}");
    // Measured: mean 0.06 %, max 0.5 % of the tube radius.
    assert!(mean < 0.005 * small, "mean {mean}");
    assert!(max < 0.02 * small, "max {max}");
    assert_eq!(edge_defects(&mesh.faces), (0, 0));
    assert_eq!(euler_characteristic(&mesh), 0);
    let outward = outward_fraction(&mesh, |m| {
        let ring = (m[0] * m[0] + m[1] * m[1]).sqrt().max(1e-12);
        [m[0] - big * m[0] / ring, m[1] - big * m[1] / ring, m[2]]
    });
    assert_eq!(outward, 1.0);
}

#[test]
fn sparse_samples_cap_the_depth_and_keep_the_mesh_closed() {
    // 3000 samples are about 12 cells apart at depth 9: the bands could not meet there.
    let (p, n) = sphere_samples(3_000, 0.0, 4);
    let (mesh, report) = poisson(&p, &n, None, &options(9)).unwrap();
    eprintln!("sparse: depth used {}", report.depth);
    assert!(report.depth < 9);
    assert_eq!(edge_defects(&mesh.faces), (0, 0));
    assert_eq!(euler_characteristic(&mesh), 2);
    let (mean, _) = sphere_errors(&mesh);
    assert!(mean < 0.01, "mean {mean}");
}

#[test]
fn uneven_sampling_gives_an_even_surface() {
    // One hemisphere sampled 8× more densely than the other: the area weights keep the surface round,
    // and the bands widen around the sparse samples so that the surface between them is kept.
    let (all, all_n) = sphere_samples(40_000, 0.0, 6);
    let (p, n): (Vec<_>, Vec<_>) = all
        .into_iter()
        .zip(all_n)
        .enumerate()
        .filter(|(i, (q, _))| q[0] > CENTRE[0] || i % 8 == 0)
        .map(|(_, v)| v)
        .unzip();
    let (mesh, _) = poisson(&p, &n, None, &options(7)).unwrap();
    let (mean, max) = sphere_errors(&mesh);
    eprintln!("uneven: mean {mean:.5} max {max:.5}");
    assert!(mean < 0.002, "mean {mean}");
    assert!(max < 0.01, "max {max}");
    assert_eq!(edge_defects(&mesh.faces), (0, 0));
}

#[test]
fn noisy_sphere_still_gives_a_good_surface() {
    // Positions with 0.5 % radial noise and normals bent by about 1 % too.
    let (p, n) = sphere_samples(40_000, 0.005, 3);
    let opts = PoissonOptions {
        samples_per_node: 4.0,
        ..options(7)
    };
    let (mesh, _) = poisson(&p, &n, None, &opts).unwrap();
    let (mean, max) = sphere_errors(&mesh);
    eprintln!("noisy sphere: mean {mean:.5} max {max:.5}");
    // Measured: mean 0.16 %, max 1 % of the radius.
    assert!(mean < 0.005, "mean {mean}");
    assert!(max < 0.03, "max {max}");
    assert_eq!(edge_defects(&mesh.faces), (0, 0));
    assert_eq!(euler_characteristic(&mesh), 2);
}

#[test]
fn open_hemisphere_is_trimmed_to_its_extent() {
    let (all, all_n) = sphere_samples(40_000, 0.0, 5);
    let (p, n): (Vec<_>, Vec<_>) = all
        .into_iter()
        .zip(all_n)
        .filter(|(q, _)| q[2] >= CENTRE[2])
        .unzip();
    let untrimmed = poisson(&p, &n, None, &options(7)).unwrap();
    let values = untrimmed.1.clone();
    let min_z = |m: &TriangleMesh| {
        m.positions
            .iter()
            .map(|q| q[2] - CENTRE[2])
            .fold(f64::INFINITY, f64::min)
    };
    // Trim at half the typical density.
    let typical = values.density_median;
    let opts = PoissonOptions {
        trim: typical - 0.5,
        ..options(7)
    };
    let (trimmed, _) = poisson(&p, &n, None, &opts).unwrap();
    eprintln!(
        "hemisphere: untrimmed {} faces min z {:.4}; trimmed {} faces min z {:.4}; {values:?}",
        untrimmed.0.num_faces(),
        min_z(&untrimmed.0),
        trimmed.num_faces(),
        min_z(&trimmed)
    );
    let (mean, _) = sphere_errors(&trimmed);
    assert!(mean < 0.01, "mean {mean}");
    // Untrimmed, the surface closing the hemisphere starts below the rim; trimmed, it stays within
    // about half a density-kernel cell (2.2 / 32 units at depth 7) of it.
    assert!(min_z(&untrimmed.0) < -0.06);
    assert!(min_z(&trimmed) > -0.03, "the rim was not trimmed");
    // About the hemisphere's area (2π r²) remains.
    let area: f64 = trimmed
        .faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|v| trimmed.positions[v as usize]);
            let u = sub(b, a);
            let w = sub(c, a);
            0.5 * norm([
                u[1] * w[2] - u[2] * w[1],
                u[2] * w[0] - u[0] * w[2],
                u[0] * w[1] - u[1] * w[0],
            ])
        })
        .sum();
    let expected = std::f64::consts::TAU * RADIUS * RADIUS;
    assert!(
        (area / expected - 1.0).abs() < 0.05,
        "area {area} vs {expected}"
    );
}

#[test]
fn colours_are_carried() {
    let (p, n) = sphere_samples(20_000, 0.0, 9);
    let red = [220u8, 30, 20];
    let blue = [10u8, 40, 230];
    let colors: Vec<[u8; 3]> = p
        .iter()
        .map(|q| if q[0] > CENTRE[0] { red } else { blue })
        .collect();
    let (mesh, _) = poisson(&p, &n, Some(&colors), &options(6)).unwrap();
    let c = mesh.colors.as_ref().unwrap();
    assert_eq!(c.len(), mesh.num_vertices());
    let mut checked = 0;
    for (q, col) in mesh.positions.iter().zip(c) {
        let dx = q[0] - CENTRE[0];
        let want = if dx > 0.1 {
            red
        } else if dx < -0.1 {
            blue
        } else {
            continue;
        };
        checked += 1;
        for k in 0..3 {
            assert!(
                (col[k] as i32 - want[k] as i32).abs() <= 12,
                "{col:?} at {q:?}"
            );
        }
    }
    assert!(checked > mesh.num_vertices() / 2);
}

#[test]
fn options_are_validated() {
    assert!(PoissonOptions::default().validate().is_ok());
    let field = |o: PoissonOptions| match o.validate() {
        Err(MeshError::InvalidOption { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    let d = PoissonOptions::default;
    assert_eq!(field(PoissonOptions { depth: 0, ..d() }), "depth");
    assert_eq!(field(PoissonOptions { depth: 14, ..d() }), "depth");
    assert_eq!(
        field(PoissonOptions {
            point_weight: -1.0,
            ..d()
        }),
        "point_weight"
    );
    assert_eq!(
        field(PoissonOptions {
            samples_per_node: 0.5,
            ..d()
        }),
        "samples_per_node"
    );
    assert_eq!(
        field(PoissonOptions {
            trim: f64::NAN,
            ..d()
        }),
        "trim"
    );
    assert_eq!(field(PoissonOptions { scale: 0.9, ..d() }), "scale");
    assert_eq!(
        field(PoissonOptions {
            trim_island_ratio: 2.0,
            ..d()
        }),
        "trim_island_ratio"
    );
    assert_eq!(
        field(PoissonOptions {
            band_cells: 0,
            ..d()
        }),
        "band_cells"
    );
    assert_eq!(
        field(PoissonOptions {
            cg_iterations: 0,
            ..d()
        }),
        "cg_iterations"
    );
    assert_eq!(
        field(PoissonOptions {
            tolerance: 1.0,
            ..d()
        }),
        "tolerance"
    );
    // poisson() checks its options first.
    let (p, n) = sphere_samples(100, 0.0, 1);
    assert!(matches!(
        poisson(&p, &n, None, &PoissonOptions { depth: 0, ..d() }),
        Err(MeshError::InvalidOption { field: "depth", .. })
    ));
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let o = options(5);
    let invalid = |r: Result<(TriangleMesh, PoissonReport), MeshError>| {
        matches!(r, Err(MeshError::InvalidInput(_)))
    };
    assert!(invalid(poisson(&[], &[], None, &o)));
    let same = vec![[1.0, 2.0, 3.0]; 50];
    let up = vec![[0.0f32, 0.0, 1.0]; 50];
    assert!(invalid(poisson(&same, &up, None, &o)));
    let (mut p, mut n) = sphere_samples(100, 0.0, 2);
    assert!(invalid(poisson(&p, &n[..99], None, &o)));
    assert!(invalid(poisson(&p, &n, Some(&[[0, 0, 0]; 3]), &o)));
    n[5] = [0.0; 3];
    assert!(invalid(poisson(&p, &n, None, &o)));
    n[5] = [0.0, 0.0, 1.0];
    p[7][1] = f64::NAN;
    assert!(invalid(poisson(&p, &n, None, &o)));
    // A flat patch at a coarse depth still runs.
    let flat: Vec<[f64; 3]> = (0..400)
        .map(|i| [(i % 20) as f64, (i / 20) as f64, 0.0])
        .collect();
    let flat_n = vec![[0.0f32, 0.0, 1.0]; 400];
    assert!(poisson(&flat, &flat_n, None, &options(4)).is_ok());
    // Tiny and degenerate clouds at the default depth run (the depth is capped) without panicking.
    let four = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let four_n = [
        [-1.0f32, -1.0, -1.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let defaults = PoissonOptions {
        threads: 1,
        ..PoissonOptions::default()
    };
    let (_, report) = poisson(&four, &four_n, None, &defaults).unwrap();
    assert!(report.depth < 10);
    let line: Vec<[f64; 3]> = (0..100).map(|i| [i as f64, 0.0, 0.0]).collect();
    let line_n = vec![[0.0f32, 1.0, 0.0]; 100];
    assert!(poisson(&line, &line_n, None, &defaults).is_ok());
    let far: Vec<[f64; 3]> = flat
        .iter()
        .map(|q| [q[0] + 1e7, q[1] - 1e7, q[2]])
        .collect();
    assert!(poisson(&far, &flat_n, None, &defaults).is_ok());
}

/// A sphere (radius 1 at the origin) and a box beside it, sampled uniformly by area.
fn sphere_box_scene(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<[f32; 3]>) {
    let mut rng = Rng(seed);
    let (box_c, box_h) = ([2.25, 0.0, 0.0], [0.75, 0.75, 0.75]);
    let mut p = Vec::with_capacity(n);
    let mut nrm = Vec::with_capacity(n);
    for i in 0..n {
        if i % 2 == 0 {
            let d = rng.unit_vector();
            p.push(d);
            nrm.push(d.map(|v| v as f32));
        } else {
            // All faces have the same area, so a face is picked uniformly.
            let face = (rng.uniform() * 6.0) as usize % 6;
            let axis = face / 2;
            let sign = if face.is_multiple_of(2) { -1.0 } else { 1.0 };
            let mut q = [0.0; 3];
            let mut n3 = [0.0f32; 3];
            for a in 0..3 {
                q[a] = box_c[a]
                    + if a == axis {
                        sign * box_h[a]
                    } else {
                        (2.0 * rng.uniform() - 1.0) * box_h[a]
                    };
            }
            n3[axis] = sign as f32;
            p.push(q);
            nrm.push(n3);
        }
    }
    (p, nrm)
}

fn sphere_box_distance(q: &[f64; 3]) -> f64 {
    let (box_c, box_h) = ([2.25, 0.0, 0.0], [0.75, 0.75, 0.75]);
    let sphere = (norm(*q) - 1.0).abs();
    let d: [f64; 3] = [0, 1, 2].map(|a| (q[a] - box_c[a]).abs() - box_h[a]);
    let outside = norm(d.map(|v| v.max(0.0)));
    let inside = d[0].max(d[1]).max(d[2]).min(0.0);
    sphere.min((outside + inside).abs())
}

/// Timing and accuracy on 500 k points (run with `--ignored`; `POISSON_BENCH_DEPTH`, default 9;
/// `POISSON_BENCH_DUMP=path` writes the points as x y z nx ny nz lines for other tools).
#[test]
#[ignore]
fn bench_sphere_box() {
    let depth: u32 = std::env::var("POISSON_BENCH_DEPTH")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(9);
    let threads: usize = std::env::var("POISSON_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let (p, n) = sphere_box_scene(500_000, 11);
    if let Ok(path) = std::env::var("POISSON_BENCH_DUMP") {
        use std::io::Write;
        let mut out = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        for (q, m) in p.iter().zip(&n) {
            writeln!(out, "{} {} {} {} {} {}", q[0], q[1], q[2], m[0], m[1], m[2]).unwrap();
        }
    }
    let cg_iterations: usize = std::env::var("POISSON_BENCH_CG")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(PoissonOptions::default().cg_iterations);
    let opts = PoissonOptions {
        depth,
        trim: 0.0,
        threads,
        cg_iterations,
        band_cells: std::env::var("POISSON_BENCH_BAND")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(2),
        tolerance: std::env::var("POISSON_BENCH_TOL")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(PoissonOptions::default().tolerance),
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let (mesh, report) = poisson(&p, &n, None, &opts).unwrap();
    let wall = t.elapsed().as_secs_f64();
    let d: Vec<f64> = mesh.positions.iter().map(sphere_box_distance).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let max = d.iter().cloned().fold(0.0, f64::max);
    let (not_two, misoriented) = edge_defects(&mesh.faces);
    eprintln!(
        "depth {depth}: {wall:.3} s, {} vertices, {} faces, mean {mean:.6} max {max:.6}, \
         edges not in 2 faces {not_two}, misoriented {misoriented}\n{report:#?}",
        mesh.num_vertices(),
        mesh.num_faces()
    );
}
