//! Cairn's side of the estimator benchmark in `bench/geometry/` (see its README).
//!
//! `bench_geometry export FILE [COUNT]` writes seeded synthetic problems (testkit scenes: F and E on general
//! scenes, H on planar ones, PnP on 2D-3D sets; 0.5 px noise; 0 / 30 / 60 % outliers; `COUNT` seeds per
//! estimator and level, 10 by default, at most 100; the first 10 are the same problems for any count) to a
//! text file;
//! `bench_geometry run FILE OUT [REPS]` runs Cairn's RANSAC on each problem `REPS` times and writes, per
//! problem, the median time per call, the model and the inlier mask. The Python side runs OpenCV and
//! PoseLib on the same file and judges all three the same way.
//!
//! Times are the CPU time of the calling thread (`CLOCK_THREAD_CPUTIME_ID`, as Python's
//! `time.thread_time()` on the other side): on a machine shared with other builds, wall time mostly
//! measures how often the process was descheduled.

use std::fmt::Write as _;

use cairn_core::{Camera, CameraId, CameraModel, Rigid3, Vector2, Vector3};
use cairn_geometry::*;
use cairn_testkit::{CameraLayout, PointLayout, SceneConfig, SyntheticScene};

/// The CPU time of the calling thread (Linux; elsewhere the wall clock).
#[derive(Clone, Copy)]
struct CpuClock(f64);

#[cfg(target_os = "linux")]
fn thread_cpu_seconds() -> f64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the call only writes it.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(not(target_os = "linux"))]
fn thread_cpu_seconds() -> f64 {
    use std::sync::OnceLock;
    static START: OnceLock<std::time::Instant> = OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_secs_f64()
}

impl CpuClock {
    fn now() -> Self {
        Self(thread_cpu_seconds())
    }

    fn elapsed(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64((thread_cpu_seconds() - self.0).max(0.0))
    }
}

/// RANSAC settings shared with the Python side (written into the file header).
const MAX_ERROR_PX: f64 = 2.0;
const CONFIDENCE: f64 = 0.9999;
const OUTLIER_RATIOS: [f64; 3] = [0.0, 0.3, 0.6];
/// Seeds per estimator and outlier level by default, and at most (below 100, the levels and the kinds never
/// share a seed).
const SEEDS_PER_LEVEL: u64 = 10;
const MAX_SEEDS_PER_LEVEL: u64 = 100;
const WIDTH: u64 = 640;
const HEIGHT: u64 = 480;

fn usage() -> ! {
    eprintln!("usage: bench_geometry export FILE [COUNT] | bench_geometry run FILE OUT [REPS]");
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("export") if args.len() == 3 || args.len() == 4 => {
            let count = match args.get(3) {
                None => SEEDS_PER_LEVEL,
                Some(c) => match c.parse() {
                    Ok(c) if (1..=MAX_SEEDS_PER_LEVEL).contains(&c) => c,
                    _ => usage(),
                },
            };
            export(&args[2], count)
        }
        Some("run") if args.len() >= 4 => {
            let reps = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(5);
            run(&args[2], &args[3], reps)
        }
        _ => usage(),
    }
}

fn pair_scene(seed: u64, outliers: f64, points: PointLayout) -> SyntheticScene {
    SyntheticScene::generate(&SceneConfig {
        num_points: 600,
        num_cameras: 6,
        layout: CameraLayout::Ring,
        points,
        scene_radius: 2.0,
        camera_distance: 5.0,
        noise_px: 0.5,
        // A match is an outlier when either keypoint is.
        outlier_fraction: 1.0 - (1.0 - outliers).sqrt(),
        seed,
        ..SceneConfig::default()
    })
    .expect("valid scene config")
}

fn export(path: &str, seeds_per_level: u64) {
    let mut out = String::new();
    writeln!(out, "# cairn geometry benchmark problems").ok();
    writeln!(out, "settings {MAX_ERROR_PX} {CONFIDENCE} {WIDTH} {HEIGHT}").ok();
    let mut id = 0;
    for kind in ["F", "E", "H", "PNP"] {
        for (level, &ratio) in OUTLIER_RATIOS.iter().enumerate() {
            for s in 0..seeds_per_level {
                let seed = 1000 * (level as u64 + 1) + s + 100 * kind.len() as u64;
                id += 1;
                if kind == "PNP" {
                    let scene = SyntheticScene::generate(&SceneConfig {
                        num_points: 400,
                        num_cameras: 4,
                        layout: CameraLayout::Random,
                        noise_px: 0.5,
                        outlier_fraction: ratio,
                        seed,
                        ..SceneConfig::default()
                    })
                    .expect("valid scene config");
                    let im = &scene.images[0];
                    let cam = &scene.cameras[0];
                    write_header(
                        &mut out,
                        kind,
                        id,
                        ratio,
                        im.keypoints.len(),
                        cam,
                        &im.cam_from_world,
                    );
                    for kp in &im.keypoints {
                        let x = scene.points[kp.point3d_id.0 as usize];
                        writeln!(
                            out,
                            "{} {} {} {} {} {}",
                            kp.xy.x,
                            kp.xy.y,
                            x.x,
                            x.y,
                            x.z,
                            u8::from(kp.is_outlier)
                        )
                        .ok();
                    }
                    continue;
                }
                let layout = if kind == "H" {
                    PointLayout::Plane
                } else {
                    PointLayout::Volume
                };
                let scene = pair_scene(seed, ratio, layout);
                let (ia, ib) = (&scene.images[0], &scene.images[1]);
                let cam = &scene.cameras[0];
                let matches = scene
                    .correspondences_by_pair()
                    .remove(&(ia.id, ib.id))
                    .unwrap_or_default();
                let truth = ib.cam_from_world * ia.cam_from_world.inverse();
                write_header(&mut out, kind, id, ratio, matches.len(), cam, &truth);
                for m in &matches {
                    let a = &ia.keypoints[m.point2d_idx_a as usize];
                    let b = &ib.keypoints[m.point2d_idx_b as usize];
                    writeln!(
                        out,
                        "{} {} {} {} {} {} {} {} {}",
                        a.xy.x,
                        a.xy.y,
                        b.xy.x,
                        b.xy.y,
                        a.xy_true.x,
                        a.xy_true.y,
                        b.xy_true.x,
                        b.xy_true.y,
                        u8::from(m.is_outlier)
                    )
                    .ok();
                }
            }
        }
    }
    std::fs::write(path, out).expect("writable output");
    eprintln!("wrote {id} problems to {path}");
}

fn write_header(
    out: &mut String,
    kind: &str,
    id: usize,
    ratio: f64,
    n: usize,
    cam: &Camera,
    truth: &Rigid3,
) {
    let p = &cam.params;
    let r = truth.rotation.to_rotation_matrix().into_inner();
    let t = truth.translation;
    writeln!(out, "problem {kind} {id} {ratio} {n}").ok();
    writeln!(out, "K {} {} {} {}", p[0], p[1], p[2], p[3]).ok();
    writeln!(
        out,
        "truth {} {} {} {} {} {} {} {} {} {} {} {}",
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)],
        t.x,
        t.y,
        t.z
    )
    .ok();
}

struct Problem {
    kind: String,
    id: usize,
    k: [f64; 4],
    rows: Vec<Vec<f64>>,
}

fn parse(path: &str) -> Vec<Problem> {
    let text = std::fs::read_to_string(path).expect("readable problems file");
    let mut problems: Vec<Problem> = Vec::new();
    for line in text.lines() {
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.first().copied() {
            None | Some("#") | Some("settings") | Some("truth") => {}
            Some("problem") => problems.push(Problem {
                kind: t[1].to_string(),
                id: t[2].parse().expect("id"),
                k: [0.0; 4],
                rows: Vec::new(),
            }),
            Some("K") => {
                if let Some(p) = problems.last_mut() {
                    for (i, v) in t[1..5].iter().enumerate() {
                        p.k[i] = v.parse().expect("number");
                    }
                }
            }
            Some(_) => {
                if let Some(p) = problems.last_mut() {
                    p.rows
                        .push(t.iter().map(|v| v.parse().expect("number")).collect());
                }
            }
        }
    }
    problems
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn run(path: &str, out_path: &str, reps: usize) {
    let problems = parse(path);
    let mut out = String::new();
    for p in &problems {
        let cam = Camera::new(
            CameraId(1),
            CameraModel::Pinhole,
            WIDTH,
            HEIGHT,
            vec![p.k[0], p.k[1], p.k[2], p.k[3]],
        )
        .expect("camera");
        let options = RansacOptions {
            max_error_px: MAX_ERROR_PX,
            confidence: CONFIDENCE,
            seed: p.id as u64,
            ..RansacOptions::default()
        };
        let mut times = Vec::with_capacity(reps);
        let mut model_text = String::new();
        let mut mask = Vec::new();
        for _ in 0..reps {
            let start = CpuClock::now();
            match p.kind.as_str() {
                "PNP" => {
                    let px: Vec<Vector2<f64>> =
                        p.rows.iter().map(|r| Vector2::new(r[0], r[1])).collect();
                    let pw: Vec<Vector3<f64>> = p
                        .rows
                        .iter()
                        .map(|r| Vector3::new(r[2], r[3], r[4]))
                        .collect();
                    let xn: Vec<_> = px
                        .iter()
                        .map(|x| cam.cam_from_img(x).unwrap_or_default())
                        .collect();
                    let report = Ransac::msac(options.clone())
                        .expect("options")
                        .estimate(&AbsolutePoseEstimator::new(&xn, &pw, cam.mean_focal_px()));
                    times.push(start.elapsed().as_secs_f64());
                    model_text = pose_text(report.model.as_ref());
                    mask = report.inlier_mask;
                }
                kind => {
                    let x1: Vec<Vector2<f64>> =
                        p.rows.iter().map(|r| Vector2::new(r[0], r[1])).collect();
                    let x2: Vec<Vector2<f64>> =
                        p.rows.iter().map(|r| Vector2::new(r[2], r[3])).collect();
                    match kind {
                        "F" => {
                            let report = Ransac::msac(options.clone()).expect("options").estimate(
                                &FundamentalEstimator::new(&x1, &x2, FundamentalMethod::EightPoint),
                            );
                            times.push(start.elapsed().as_secs_f64());
                            model_text = matrix_text(report.model.as_ref());
                            mask = report.inlier_mask;
                        }
                        "H" => {
                            let report = Ransac::msac(options.clone())
                                .expect("options")
                                .estimate(&HomographyEstimator::new(&x1, &x2));
                            times.push(start.elapsed().as_secs_f64());
                            model_text = matrix_text(report.model.map(|h| h.h).as_ref());
                            mask = report.inlier_mask;
                        }
                        _ => {
                            // E: from pixels, normalising inside the timed call, then the pose by cheirality.
                            let x1n: Vec<_> = x1
                                .iter()
                                .map(|x| cam.cam_from_img(x).unwrap_or_default())
                                .collect();
                            let x2n: Vec<_> = x2
                                .iter()
                                .map(|x| cam.cam_from_img(x).unwrap_or_default())
                                .collect();
                            let report = Ransac::msac(options.clone()).expect("options").estimate(
                                &EssentialEstimator::new(&x1n, &x2n, cam.mean_focal_px()),
                            );
                            let pose = report.model.and_then(|e| {
                                let (a, b): (Vec<_>, Vec<_>) = report
                                    .inlier_indices()
                                    .iter()
                                    .map(|&i| (x1n[i], x2n[i]))
                                    .unzip();
                                relative_pose_from_essential(&e, &a, &b)
                            });
                            times.push(start.elapsed().as_secs_f64());
                            model_text = pose_text(pose.map(|p| p.cam2_from_cam1).as_ref());
                            mask = report.inlier_mask;
                        }
                    }
                }
            }
        }
        let mask_text: String = mask.iter().map(|&b| if b { '1' } else { '0' }).collect();
        writeln!(
            out,
            "{} {} {} {} {}",
            p.kind,
            p.id,
            median(&mut times) * 1e3,
            model_text,
            mask_text
        )
        .ok();
    }
    std::fs::write(out_path, out).expect("writable results");
    eprintln!(
        "ran {} problems × {reps} repetitions → {out_path}",
        problems.len()
    );
}

fn matrix_text(m: Option<&nalgebra::Matrix3<f64>>) -> String {
    match m {
        Some(m) => (0..9)
            .map(|i| format!("{}", m[(i / 3, i % 3)]))
            .collect::<Vec<_>>()
            .join(","),
        None => "none".into(),
    }
}

fn pose_text(p: Option<&Rigid3>) -> String {
    match p {
        Some(p) => {
            let r = p.rotation.to_rotation_matrix().into_inner();
            let mut v: Vec<String> = (0..9).map(|i| format!("{}", r[(i / 3, i % 3)])).collect();
            v.extend(p.translation.iter().map(|x| format!("{x}")));
            v.join(",")
        }
        None => "none".into(),
    }
}
