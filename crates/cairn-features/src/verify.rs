//! Geometric verification of matched pairs with `cairn-geometry`'s two-view estimation (E when the
//! intrinsics are known, F otherwise, and H), keeping the inlier matches and the configuration.

use std::time::Instant;

use cairn_core::ids::CameraId;
use cairn_core::{Camera, CameraModel};
use cairn_geometry::{TwoViewConfiguration, TwoViewOptions, two_view_geometry};
use nalgebra::{Matrix3, UnitQuaternion, Vector2};
use rayon::prelude::*;

use crate::FeaturesError;
use crate::database::{Database, DbCamera, TwoViewConfig, TwoViewGeometry};

/// What [`verify_database`] did.
#[derive(Debug, Default)]
pub struct VerifyReport {
    pub pairs: usize,
    /// Pairs with a non-degenerate configuration.
    pub verified_pairs: usize,
    pub inlier_matches: usize,
    pub seconds: f64,
}

fn config_of(c: TwoViewConfiguration) -> TwoViewConfig {
    match c {
        TwoViewConfiguration::Degenerate => TwoViewConfig::Degenerate,
        TwoViewConfiguration::Calibrated => TwoViewConfig::Calibrated,
        TwoViewConfiguration::Uncalibrated => TwoViewConfig::Uncalibrated,
        TwoViewConfiguration::Planar => TwoViewConfig::Planar,
        TwoViewConfiguration::Panoramic => TwoViewConfig::Panoramic,
        TwoViewConfiguration::PlanarOrPanoramic => TwoViewConfig::PlanarOrPanoramic,
    }
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

/// The camera of a database row when its intrinsics are trusted (COLMAP's `prior_focal_length`): only then
/// is E estimated; a guessed focal length would make E reject good matches.
fn known_camera(c: &DbCamera) -> Option<Camera> {
    if !c.prior_focal_length {
        return None;
    }
    let model = CameraModel::from_colmap_id(c.model as i64).ok()?;
    Camera::new(
        CameraId(c.camera_id as _),
        model,
        c.width,
        c.height,
        c.params.clone(),
    )
    .ok()
}

/// Verifies one pair: matches `[i1, i2]` between keypoint positions (COLMAP's pixel convention, which
/// `cairn-geometry` shares).
pub fn verify_pair(
    kp1: &[[f32; 6]],
    kp2: &[[f32; 6]],
    matches: &[[u32; 2]],
    cameras: Option<(&Camera, &Camera)>,
    opts: &TwoViewOptions,
) -> Result<TwoViewGeometry, FeaturesError> {
    let mut x1 = Vec::with_capacity(matches.len());
    let mut x2 = Vec::with_capacity(matches.len());
    let mut kept = Vec::with_capacity(matches.len());
    for &[a, b] in matches {
        // Out-of-range indices come only from a corrupt database: they are dropped, not trusted.
        if let (Some(p), Some(q)) = (kp1.get(a as usize), kp2.get(b as usize)) {
            x1.push(Vector2::new(p[0] as f64, p[1] as f64));
            x2.push(Vector2::new(q[0] as f64, q[1] as f64));
            kept.push([a, b]);
        }
    }
    let degenerate = TwoViewGeometry {
        inlier_matches: Vec::new(),
        config: TwoViewConfig::Degenerate,
        f: None,
        e: None,
        h: None,
        qvec: None,
        tvec: None,
    };
    if kept.len() < opts.min_num_inliers.max(8) {
        return Ok(degenerate);
    }
    let g =
        two_view_geometry(&x1, &x2, cameras, opts).map_err(|e| FeaturesError::InvalidOption {
            name: "two_view",
            reason: e.to_string(),
        })?;
    if g.configuration == TwoViewConfiguration::Degenerate {
        return Ok(degenerate);
    }
    let inlier_matches = kept
        .iter()
        .zip(&g.inlier_mask)
        .filter(|(_, m)| **m)
        .map(|(&p, _)| p)
        .collect();
    let (qvec, tvec) = match &g.cam2_from_cam1 {
        Some(p) => {
            let q: UnitQuaternion<f64> = p.rotation;
            (
                Some([q.w, q.i, q.j, q.k]),
                Some([p.translation.x, p.translation.y, p.translation.z]),
            )
        }
        None => (None, None),
    };
    Ok(TwoViewGeometry {
        inlier_matches,
        config: config_of(g.configuration),
        f: g.f.as_ref().map(row_major),
        e: g.e.as_ref().map(row_major),
        h: g.h.as_ref().map(|h| row_major(&h.h)),
        qvec,
        tvec,
    })
}

/// Verifies every pair with matches in `db` and writes its two-view geometry (degenerate pairs too, with
/// no inliers, as COLMAP does).
pub fn verify_database(
    db: &mut Database,
    opts: &TwoViewOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<VerifyReport, FeaturesError> {
    opts.validate().map_err(|e| FeaturesError::InvalidOption {
        name: "two_view",
        reason: e.to_string(),
    })?;
    let t0 = Instant::now();
    let images = db.images()?;
    let cams = db.cameras()?;
    let known: std::collections::HashMap<i64, Option<Camera>> = cams
        .iter()
        .map(|c| (c.camera_id, known_camera(c)))
        .collect();
    let mut keypoints = std::collections::HashMap::new();
    for im in &images {
        keypoints.insert(im.image_id, db.read_keypoints(im.image_id)?);
    }
    let cam_of: std::collections::HashMap<i64, i64> =
        images.iter().map(|i| (i.image_id, i.camera_id)).collect();
    let pairs = db.match_pairs()?;
    let total = pairs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let mut report = VerifyReport::default();
    let empty = Vec::new();
    for batch in pairs.chunks(64) {
        let inputs: Vec<Vec<[u32; 2]>> = batch
            .iter()
            .map(|&(a, b, _)| db.read_matches(a, b))
            .collect::<Result<_, _>>()?;
        let results: Vec<Result<TwoViewGeometry, FeaturesError>> = batch
            .par_iter()
            .zip(inputs.par_iter())
            .map(|(&(a, b, _), m)| {
                let c1 = cam_of
                    .get(&a)
                    .and_then(|c| known.get(c))
                    .and_then(|c| c.as_ref());
                let c2 = cam_of
                    .get(&b)
                    .and_then(|c| known.get(c))
                    .and_then(|c| c.as_ref());
                let cameras = c1.zip(c2);
                let k1 = keypoints.get(&a).unwrap_or(&empty);
                let k2 = keypoints.get(&b).unwrap_or(&empty);
                let r = verify_pair(k1, k2, m, cameras, opts);
                progress(
                    done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                    total,
                );
                r
            })
            .collect();
        db.transaction(|db| {
            for (&(a, b, _), g) in batch.iter().zip(results) {
                let g = g?;
                report.pairs += 1;
                if g.config != TwoViewConfig::Degenerate {
                    report.verified_pairs += 1;
                    report.inlier_matches += g.inlier_matches.len();
                }
                db.write_two_view_geometry(a, b, &g)?;
            }
            Ok(())
        })?;
    }
    report.seconds = t0.elapsed().as_secs_f64();
    Ok(report)
}
