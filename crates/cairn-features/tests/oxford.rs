//! What a user checks on real photos: keypoints repeat under a known homography, matches agree with it,
//! and extraction is deterministic. Oxford affine data (`../shared/data/oxford-affine`), skipped when absent.

use std::path::Path;

use cairn_features::{
    DescriptorMatrix, Features, MatchOptions, SiftOptions, extract_sift_file, match_descriptors,
};

fn homography(path: &Path) -> [f64; 9] {
    let v: Vec<f64> = std::fs::read_to_string(path)
        .unwrap()
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    let mut h = [0.0; 9];
    h.copy_from_slice(&v[..9]);
    h
}

/// `H` maps Oxford pixel coordinates (pixel centres at integers); keypoints use COLMAP's (+0.5).
fn map(h: &[f64; 9], x: f32, y: f32) -> (f64, f64) {
    let (x, y) = (x as f64 - 0.5, y as f64 - 0.5);
    let w = h[6] * x + h[7] * y + h[8];
    (
        (h[0] * x + h[1] * y + h[2]) / w + 0.5,
        (h[3] * x + h[4] * y + h[5]) / w + 0.5,
    )
}

fn correct(f1: &Features, f2: &Features, h: &[f64; 9], m: &[[u32; 2]], px: f64) -> usize {
    m.iter()
        .filter(|&&[i, j]| {
            let a = f1.keypoints[i as usize];
            let b = f2.keypoints[j as usize];
            let (x, y) = map(h, a.x, a.y);
            (x - b.x as f64).hypot(y - b.y as f64) <= px
        })
        .count()
}

#[test]
fn boat_1_to_2_keypoints_repeat_and_matches_follow_the_homography() {
    let Some(dir) = cairn_testkit::data::dataset("oxford-affine/boat") else {
        return;
    };
    let opts = SiftOptions::default();
    let f1 = extract_sift_file(&dir.join("img1.pgm"), &opts).unwrap();
    let f2 = extract_sift_file(&dir.join("img2.pgm"), &opts).unwrap();
    let h = homography(&dir.join("H1to2p"));
    assert!(
        f1.len() > 5000 && f2.len() > 5000,
        "{} {}",
        f1.len(),
        f2.len()
    );
    assert_eq!((f1.width, f1.height), (850, 680));

    // Repeatability: of the img1 keypoints that land inside img2, the share with an img2 keypoint within
    // 2 px (position only; the zoom changes the scale).
    let mut grid: Vec<Vec<(f32, f32)>> = vec![Vec::new(); 86 * 69];
    for k in &f2.keypoints {
        let c = (k.y as usize / 10).min(68) * 86 + (k.x as usize / 10).min(85);
        grid[c].push((k.x, k.y));
    }
    let (mut inside, mut repeated) = (0, 0);
    for k in &f1.keypoints {
        let (x, y) = map(&h, k.x, k.y);
        if !(5.0..845.0).contains(&x) || !(5.0..675.0).contains(&y) {
            continue;
        }
        inside += 1;
        let (cx, cy) = (x as usize / 10, y as usize / 10);
        let hit = (cy.saturating_sub(1)..=(cy + 1).min(68)).any(|gy| {
            (cx.saturating_sub(1)..=(cx + 1).min(85)).any(|gx| {
                grid[gy * 86 + gx]
                    .iter()
                    .any(|&(px, py)| (px as f64 - x).hypot(py as f64 - y) <= 2.0)
            })
        });
        repeated += hit as usize;
    }
    let rep = repeated as f64 / inside as f64;
    // Measured 0.49 (boat zooms, so the finest keypoints of img1 have no counterpart in img2).
    assert!(rep > 0.4, "repeatability {rep:.3} ({repeated}/{inside})");

    let mopts = MatchOptions::default();
    let m = match_descriptors(
        &DescriptorMatrix::from_u8(&f1.descriptors).unwrap(),
        &DescriptorMatrix::from_u8(&f2.descriptors).unwrap(),
        &mopts,
    )
    .unwrap();
    let good = correct(&f1, &f2, &h, &m, 3.0);
    // COLMAP 4.2.1 finds 3288 correct matches on this pair with the same rule (issue 6).
    assert!(good >= 2500, "{good} correct of {}", m.len());
    assert!(good as f64 / m.len() as f64 > 0.95, "{good} of {}", m.len());
}

#[test]
fn graf_1_to_3_viewpoint_change_still_matches() {
    let Some(dir) = cairn_testkit::data::dataset("oxford-affine/graf") else {
        return;
    };
    let opts = SiftOptions::default();
    let f1 = extract_sift_file(&dir.join("img1.ppm"), &opts).unwrap();
    let f3 = extract_sift_file(&dir.join("img3.ppm"), &opts).unwrap();
    let h = homography(&dir.join("H1to3p"));
    let m = match_descriptors(
        &DescriptorMatrix::from_u8(&f1.descriptors).unwrap(),
        &DescriptorMatrix::from_u8(&f3.descriptors).unwrap(),
        &MatchOptions::default(),
    )
    .unwrap();
    let good = correct(&f1, &f3, &h, &m, 3.0);
    // OpenCV 5.1 finds 70 on this pair, COLMAP 125 (issue 6).
    assert!(good >= 70, "{good} correct of {}", m.len());
}

#[test]
fn extraction_is_deterministic_and_downscaling_maps_back() {
    let Some(dir) = cairn_testkit::data::dataset("oxford-affine/boat") else {
        return;
    };
    let path = dir.join("img1.pgm");
    let opts = SiftOptions::default();
    let a = extract_sift_file(&path, &opts).unwrap();
    let b = extract_sift_file(&path, &opts).unwrap();
    assert_eq!(a, b);
    // Half size: keypoints come back in full-size pixels, so many coincide with full-size ones.
    let half = SiftOptions {
        max_image_size: 425,
        ..opts
    };
    let s = extract_sift_file(&path, &half).unwrap();
    assert_eq!((s.width, s.height), (850, 680));
    assert!(
        s.keypoints
            .iter()
            .all(|k| k.x > 0.0 && k.x < 850.0 && k.y > 0.0 && k.y < 680.0)
    );
    let near = s
        .keypoints
        .iter()
        .filter(|k| {
            a.keypoints.iter().any(|q| {
                (q.x - k.x).hypot(q.y - k.y) < 1.5 && (q.scale / k.scale - 1.0).abs() < 0.3
            })
        })
        .count();
    assert!(near as f64 > 0.5 * s.len() as f64, "{near} of {}", s.len());
}

/// Correct matches of img1 -> imgN with `opts`, the crate's own matcher (mutual, ratio 0.8).
fn correct_for(dir: &Path, ext: &str, n: usize, opts: &SiftOptions) -> usize {
    let f1 = extract_sift_file(&dir.join(format!("img1.{ext}")), opts).unwrap();
    let fnn = extract_sift_file(&dir.join(format!("img{n}.{ext}")), opts).unwrap();
    let h = homography(&dir.join(format!("H1to{n}p")));
    let m = match_descriptors(
        &DescriptorMatrix::from_u8(&f1.descriptors).unwrap(),
        &DescriptorMatrix::from_u8(&fnn.descriptors).unwrap(),
        &MatchOptions::default(),
    )
    .unwrap();
    correct(&f1, &fnn, &h, &m, 3.0)
}

/// The two defaults that differ from COLMAP's (all octaves the image allows, edge threshold 16) are there
/// because they find more correct matches: check it on a viewpoint pair and on the strongest zoom.
#[test]
fn defaults_find_more_correct_matches_than_colmaps_octaves_and_edge_threshold() {
    let (Some(graf), Some(boat)) = (
        cairn_testkit::data::dataset("oxford-affine/graf"),
        cairn_testkit::data::dataset("oxford-affine/boat"),
    ) else {
        return;
    };
    let ours = SiftOptions::default();
    let colmap = SiftOptions {
        num_octaves: 4,
        edge_threshold: 10.0,
        ..SiftOptions::default()
    };
    for (dir, ext, n) in [(&graf, "ppm", 2), (&boat, "pgm", 6)] {
        let (a, b) = (
            correct_for(dir, ext, n, &ours),
            correct_for(dir, ext, n, &colmap),
        );
        // Measured (numpy matcher of bench/features/compare.py): graf 1->2 1897 against 1464, boat 1->6
        // 110 against 93.
        assert!(
            a as f64 >= 1.05 * b as f64,
            "{}: img1 -> img{n}: {a} correct with the defaults, {b} with COLMAP's",
            dir.display()
        );
    }
}
