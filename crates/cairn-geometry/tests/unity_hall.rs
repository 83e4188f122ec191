//! The real course matches of Unity Hall (`../shared/data/unity-hall`): RANSAC with the 8-point F on every
//! image pair keeps the consistent matches. Prints the inlier counts and the median Sampson error of the
//! inliers per pair (run with `--nocapture` to see them), and the two-view geometry with the course's K.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use cairn_core::{Camera, CameraId, CameraModel, Vector2};
use cairn_geometry::*;

/// Matches per image pair `(i, j)`, `i < j`, 1-based ids, exact duplicates removed. A private reader of
/// the format in the dataset's PROVENANCE.md (cairn-io owns the real one): `matchingI.txt` starts with
/// `nFeatures: N`, then one line per feature of image I: `n R G B u v` and `n - 1` triples `j u_j v_j`.
/// The matches of each image pair.
type PairMatches = BTreeMap<(u32, u32), Vec<(Vector2<f64>, Vector2<f64>)>>;

fn read_matches(dir: &Path) -> PairMatches {
    let mut seen: BTreeMap<(u32, u32), BTreeSet<[u64; 4]>> = BTreeMap::new();
    let mut pairs = PairMatches::new();
    for i in 1..=4u32 {
        let text = std::fs::read_to_string(dir.join(format!("matching{i}.txt"))).expect("readable");
        for (line_no, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with("nFeatures") {
                continue;
            }
            let t: Vec<f64> = line
                .split_whitespace()
                .map(|s| {
                    s.parse().unwrap_or_else(|_| {
                        panic!("matching{i}.txt:{}: bad number {s}", line_no + 1)
                    })
                })
                .collect();
            let n = t[0] as usize;
            assert_eq!(t.len(), 6 + 3 * (n - 1), "matching{i}.txt:{}", line_no + 1);
            let xi = Vector2::new(t[4], t[5]);
            for k in 0..n - 1 {
                let j = t[6 + 3 * k] as u32;
                let xj = Vector2::new(t[7 + 3 * k], t[8 + 3 * k]);
                let key = [xi.x, xi.y, xj.x, xj.y].map(f64::to_bits);
                if seen.entry((i, j)).or_default().insert(key) {
                    pairs.entry((i, j)).or_default().push((xi, xj));
                }
            }
        }
    }
    pairs
}

fn read_k(dir: &Path) -> [f64; 9] {
    let text = std::fs::read_to_string(dir.join("calibration.txt")).expect("readable");
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|s| s.parse().expect("number"))
        .collect();
    v.try_into().expect("nine numbers")
}

#[test]
fn unity_hall_fundamental_ransac_per_pair() {
    let Some(dir) = cairn_testkit::data::dataset("unity-hall") else {
        return;
    };
    let pairs = read_matches(&dir);
    assert_eq!(pairs.len(), 10, "every pair of the five images has matches");
    let k = read_k(&dir);
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        800,
        600,
        vec![k[0], k[4], k[2], k[5]],
    )
    .expect("camera");
    eprintln!(
        "pair   matches  F-inliers  ratio  median Sampson (px)  | two-view: config, E inliers, rotation (deg), median tri angle (deg) (its F and H inliers)"
    );
    for (&(i, j), matches) in &pairs {
        let x1: Vec<_> = matches.iter().map(|m| m.0).collect();
        let x2: Vec<_> = matches.iter().map(|m| m.1).collect();
        let options = RansacOptions {
            max_error_px: 2.0,
            seed: 42,
            ..RansacOptions::default()
        };
        let report =
            Ransac::msac(options.clone())
                .expect("options")
                .estimate(&FundamentalEstimator::new(
                    &x1,
                    &x2,
                    FundamentalMethod::EightPoint,
                ));
        let f = report.model.expect("an F for every pair");
        let mut errors: Vec<f64> = report
            .inlier_indices()
            .iter()
            .map(|&m| sampson_error_sq(&f, &x1[m], &x2[m]).sqrt())
            .collect();
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        let g = two_view_geometry(
            &x1,
            &x2,
            Some((&camera, &camera)),
            &TwoViewOptions {
                ransac: options,
                ..TwoViewOptions::default()
            },
        )
        .expect("two-view");
        let rot = g.cam2_from_cam1.map(|p| p.rotation.angle().to_degrees());
        eprintln!(
            "{i}-{j}    {:5}    {:5}     {:.2}   {median:.3}                | {:?}, {}, {:?}, {:?} (F {}, H {})",
            matches.len(),
            report.num_inliers,
            report.inlier_ratio(),
            g.configuration,
            g.num_inliers_e,
            rot.map(|r| (r * 100.0).round() / 100.0),
            g.median_tri_angle_deg.map(|a| (a * 100.0).round() / 100.0),
            g.num_inliers_f,
            g.num_inliers_h,
        );
        assert!(
            report.num_inliers >= 8 && report.inlier_ratio() > 0.3,
            "pair {i}-{j}: {} of {}",
            report.num_inliers,
            matches.len()
        );
        assert!(
            median < 1.0,
            "pair {i}-{j}: median Sampson error {median} px"
        );
    }
}
