//! BAL files: the reader maps BAL's conventions onto Cairn's (checked against BAL's own projection
//! formula on the raw numbers), the writer round-trips, and bad input names its line.

use std::path::Path;

use cairn_io::IoError;
use cairn_io::bal::{BalCamera, BalProblem, parse_bal, read_bal, write_bal};
use nalgebra::{Rotation3, Vector3};

/// BAL's projection on a file's raw numbers, as PROVENANCE.md states it: `P = R X + t`,
/// `p = −P.xy / P.z`, `pixel = f (1 + k1 |p|² + k2 |p|⁴) p` (Rodrigues R).
fn bal_projection(cam: &[f64], x: &Vector3<f64>) -> [f64; 2] {
    let aa = Vector3::new(cam[0], cam[1], cam[2]);
    let r = Rotation3::from_scaled_axis(aa);
    let p = r * x + Vector3::new(cam[3], cam[4], cam[5]);
    let (u, v) = (-p.x / p.z, -p.y / p.z);
    let r2 = u * u + v * v;
    let d = cam[6] * (1.0 + cam[7] * r2 + cam[8] * r2 * r2);
    [d * u, d * v]
}

/// The raw numbers of a BAL file: observations, cameras, points.
#[allow(clippy::type_complexity)]
fn raw(
    text: &str,
) -> (
    Vec<(usize, usize, f64, f64)>,
    Vec<Vec<f64>>,
    Vec<Vector3<f64>>,
) {
    let mut it = text.split_ascii_whitespace();
    let mut next = || it.next().unwrap();
    let nc: usize = next().parse().unwrap();
    let np: usize = next().parse().unwrap();
    let no: usize = next().parse().unwrap();
    let obs = (0..no)
        .map(|_| {
            (
                next().parse().unwrap(),
                next().parse().unwrap(),
                next().parse().unwrap(),
                next().parse().unwrap(),
            )
        })
        .collect();
    let cams = (0..nc)
        .map(|_| (0..9).map(|_| next().parse().unwrap()).collect())
        .collect();
    let pts = (0..np)
        .map(|_| {
            Vector3::new(
                next().parse().unwrap(),
                next().parse().unwrap(),
                next().parse().unwrap(),
            )
        })
        .collect();
    (obs, cams, pts)
}

fn conventions_agree(path: &Path, expected_cost: Option<f64>) {
    let text = std::fs::read_to_string(path).unwrap();
    let bal = read_bal(path).unwrap();
    let (obs, cams, pts) = raw(&text);
    assert_eq!(bal.cameras.len(), cams.len());
    assert_eq!(bal.points_in_world.len(), pts.len());
    assert_eq!(bal.observations.len(), obs.len());
    let mut cost_bal = 0.0;
    let mut compared = 0;
    for (o, &(c, p, x, y)) in bal.observations.iter().zip(&obs) {
        assert_eq!((o.camera, o.point), (c, p));
        assert_eq!((o.pixel.x, o.pixel.y), (x, -y));
        let want = bal_projection(&cams[c], &pts[p]);
        cost_bal += 0.5 * ((want[0] - x).powi(2) + (want[1] - y).powi(2));
        let cam = &bal.cameras[c];
        let in_cam = cam.cam_from_world.apply(&bal.points_in_world[p]);
        match BalCamera::MODEL.img_from_cam(&cam.params(), &in_cam) {
            Some(px) => {
                // Cairn's pixel is BAL's with y flipped.
                let scale = 1.0 + want[0].abs().max(want[1].abs());
                assert!((px.x - want[0]).abs() <= 1e-9 * scale, "{px} vs {want:?}");
                assert!((px.y + want[1]).abs() <= 1e-9 * scale, "{px} vs {want:?}");
                compared += 1;
            }
            // Behind a Cairn camera exactly where the point is in front of the BAL camera's −z view.
            None => assert!(in_cam.z <= 0.0),
        }
    }
    assert!(
        compared * 100 >= 99 * obs.len(),
        "{compared} of {}",
        obs.len()
    );
    if let Some(want) = expected_cost {
        assert!(
            (cost_bal - want).abs() <= 1e-6 * want,
            "{cost_bal:.7e} vs {want:.7e}"
        );
        // In front of every camera, Cairn's cost is BAL's.
        let (cost, behind) = bal.cost();
        if behind == 0 {
            assert!((cost - cost_bal).abs() <= 1e-9 * cost_bal);
        }
    }
}

#[test]
fn dubrovnik_conventions() {
    for f in ["dubrovnik-3-7-pre.txt", "dubrovnik-1-1-pre.txt"] {
        if let Some(path) = cairn_testkit::data::dataset(&format!("bal/{f}")) {
            conventions_agree(&path, None);
        }
    }
}

#[test]
fn real_problems_conventions_and_initial_costs() {
    // Initial costs from PROVENANCE.md (numpy, BAL's formula).
    for (f, cost) in [
        ("problem-49-7776-pre.txt", 8.509125e5),
        ("problem-21-11315-pre.txt", 4.413239e6),
    ] {
        if let Some(path) = cairn_testkit::data::dataset(&format!("bal/{f}")) {
            conventions_agree(&path, Some(cost));
            let bal = read_bal(&path).unwrap();
            if f.starts_with("problem-21") {
                let (c, behind) = bal.cost();
                assert_eq!(behind, 0);
                assert!((c - cost).abs() <= 1e-6 * cost, "{c}");
            }
        }
    }
}

#[test]
fn write_then_read_round_trips() {
    let Some(path) = cairn_testkit::data::dataset("bal/problem-21-11315-pre.txt") else {
        return;
    };
    let bal = read_bal(&path).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.txt");
    write_bal(&out, &bal).unwrap();
    let back = read_bal(&out).unwrap();
    assert_eq!(back.observations, bal.observations);
    assert_eq!(back.points_in_world, bal.points_in_world);
    for (a, b) in back.cameras.iter().zip(&bal.cameras) {
        assert!(
            a.cam_from_world
                .rotation
                .angle_to(&b.cam_from_world.rotation)
                < 1e-14
        );
        assert_eq!(a.cam_from_world.translation, b.cam_from_world.translation);
        assert_eq!((a.focal_px, a.k1, a.k2), (b.focal_px, b.k1, b.k2));
    }
    // The raw BAL numbers come back too (the rotation vector to rounding).
    let (o1, c1, p1) = raw(&std::fs::read_to_string(&path).unwrap());
    let (o2, c2, p2) = raw(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(o1, o2);
    assert_eq!(p1, p2);
    for (a, b) in c1.iter().zip(&c2) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-13 * (1.0 + x.abs()), "{x} vs {y}");
        }
    }
}

const SMALL: &str = "2 2 3
0 0 -1.5 2.0
1 0 3.0 -4.25
1 1 0.5 0.5
0.1
-0.2
0.05
1
2
-10
500
0.01
-0.001
0
0
0
0
0
-12
480
0
0
1
2
3
-1
0.5
2
";

fn err(text: &str) -> (usize, String) {
    match parse_bal(text, Path::new("x.txt")) {
        Err(IoError::Text { line, message, .. }) => (line, message),
        other => panic!("expected a text error, got {other:?}"),
    }
}

#[test]
fn small_file_parses() {
    let bal = parse_bal(SMALL, Path::new("small.txt")).unwrap();
    assert_eq!(bal.cameras.len(), 2);
    assert_eq!(bal.points_in_world.len(), 2);
    assert_eq!(bal.observations[1].pixel, nalgebra::Vector2::new(3.0, 4.25));
    assert_eq!(bal.cameras[1].focal_px, 480.0);
    // Cairn's translation has y and z negated.
    assert_eq!(
        bal.cameras[0].cam_from_world.translation,
        Vector3::new(1.0, -2.0, 10.0)
    );
    let _: &BalProblem = &bal;
}

#[test]
fn bad_input_names_the_line() {
    // An observation naming a camera that does not exist.
    let (line, msg) = err(&SMALL.replacen("1 1 0.5 0.5", "2 1 0.5 0.5", 1));
    assert_eq!(line, 4);
    assert!(
        msg.contains("camera 2") && msg.contains("2 cameras"),
        "{msg}"
    );
    // A missing point.
    let (line, msg) = err(&SMALL.replacen("1 0 3.0 -4.25", "1 7 3.0 -4.25", 1));
    assert_eq!(line, 3);
    assert!(msg.contains("point 7"), "{msg}");
    // NaN and infinity.
    let (line, msg) = err(&SMALL.replacen("-1.5 2.0", "-1.5 nan", 1));
    assert_eq!(line, 2);
    assert!(msg.contains("not finite"), "{msg}");
    let lines: Vec<&str> = SMALL.lines().collect();
    let mut v = lines.clone();
    v[10] = "inf"; // camera 0's focal length
    let (line, msg) = err(&(v.join("\n") + "\n"));
    assert_eq!(line, 11);
    assert!(msg.contains("parameter 6 of camera 0"), "{msg}");
    // Not a number.
    let (line, msg) = err(&SMALL.replacen("0.01\n", "0.0x1\n", 1));
    assert_eq!(line, 12);
    assert!(msg.contains("expected a number"), "{msg}");
    // Truncated: the file ends inside point 1.
    let truncated = lines[..lines.len() - 2].join("\n") + "\n";
    let (line, msg) = err(&truncated);
    assert_eq!(line, lines.len() - 2);
    assert!(
        msg.contains("ends before") && msg.contains("point 1"),
        "{msg}"
    );
    // Wrong counts: more observations claimed than present runs into the cameras' lines and then off
    // the end; fewer leaves data over.
    let (_, msg) = err(&SMALL.replacen("2 2 3", "2 2 4", 1));
    assert!(msg.contains("too many observations"), "{msg}");
    let (line, msg) = err(&SMALL.replacen("2 2 3", "2 1 3", 1));
    assert!(msg.contains("point 1") && line == 4, "{line}: {msg}");
    let (line, msg) = err(&SMALL.replacen("2 2 3", "1 2 3", 1));
    assert!(msg.contains("camera 1"), "{line}: {msg}");
    let extra = SMALL.to_owned() + "7\n";
    let (line, msg) = err(&extra);
    assert_eq!(line, lines.len() + 1);
    assert!(msg.contains("after the last point"), "{msg}");
    // A bad header.
    let (line, msg) = err("2 x 3\n");
    assert_eq!(line, 1);
    assert!(msg.contains("number of points"), "{msg}");
    let (line, msg) = err("");
    assert_eq!(line, 1);
    assert!(msg.contains("ends before"), "{msg}");
    let (_, msg) = err("2 -2 3\n");
    assert!(msg.contains("non-negative integer"), "{msg}");
    let (_, msg) = err("99999999 99999999 99999999\n");
    assert!(msg.contains("more than the file holds"), "{msg}");
}
