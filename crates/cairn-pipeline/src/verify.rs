//! Geometric verification of the database's matched pairs with `cairn-sfm`'s one verification
//! ([`cairn_sfm::verify_pair`]: E when the intrinsics are trusted, F otherwise, and H), writing each
//! pair's geometry (degenerate ones too, with no inliers, as COLMAP does) for the mapper to use as it is.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use cairn_core::{Camera, CameraId, ImageId, Progress, Stage};
use cairn_geometry::TwoViewOptions;
use cairn_sfm::{PairGeometry, PairKeypoints, verify_pair};
use nalgebra::Vector2;
use rayon::prelude::*;

use crate::PipelineError;
use crate::database::Database;

/// What [`verify_database`] did.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct VerifyReport {
    pub pairs: usize,
    /// Pairs with a non-degenerate configuration.
    pub verified_pairs: usize,
    pub inlier_matches: usize,
    pub seconds: f64,
}

/// Verifies every pair with matches in `db` and writes its two-view geometry. Each pair's RANSAC seed
/// derives from `seed` and its image ids ([`cairn_sfm::pair_seed`]). E is estimated only for cameras whose
/// focal length is trusted (COLMAP's `prior_focal_length`): a guessed focal length would make E reject
/// good matches. Reports [`Stage::Verification`], one unit per pair.
pub fn verify_database(
    db: &mut Database,
    options: &TwoViewOptions,
    seed: u64,
    progress: &dyn Progress,
) -> Result<VerifyReport, PipelineError> {
    options.validate()?;
    let t0 = Instant::now();
    let images = db.images()?;
    let trusted: HashMap<CameraId, Camera> = db
        .cameras()?
        .into_iter()
        .filter(|c| c.prior_focal_length)
        .map(|c| (c.camera.id, c.camera))
        .collect();
    let camera_of: HashMap<ImageId, CameraId> =
        images.iter().map(|i| (i.id, i.camera_id)).collect();
    let mut keypoints: HashMap<ImageId, Vec<Vector2<f64>>> = HashMap::new();
    for im in &images {
        let xy = db
            .read_keypoints(im.id)?
            .iter()
            .map(|k| Vector2::new(k.x as f64, k.y as f64))
            .collect();
        keypoints.insert(im.id, xy);
    }
    let pairs = db.match_pairs()?;
    progress.begin(Stage::Verification, pairs.len() as u64);
    let done = AtomicUsize::new(0);
    let mut report = VerifyReport::default();
    let no_keypoints = Vec::new();
    let db_path = db.path().to_path_buf();
    for batch in pairs.chunks(64) {
        crate::stop_if_asked(progress, Stage::Verification)?;
        let matches: Vec<Vec<(u32, u32)>> = batch
            .iter()
            .map(|p| db.read_matches(p.image_a, p.image_b))
            .collect::<Result<_, _>>()?;
        let results: Vec<Result<PairGeometry, PipelineError>> = batch
            .par_iter()
            .zip(matches.par_iter())
            .map(|(p, m)| {
                let trusted_camera = |i: ImageId| camera_of.get(&i).and_then(|c| trusted.get(c));
                let pair = PairKeypoints {
                    image_a: p.image_a,
                    image_b: p.image_b,
                    keypoints_a: keypoints.get(&p.image_a).unwrap_or(&no_keypoints),
                    keypoints_b: keypoints.get(&p.image_b).unwrap_or(&no_keypoints),
                    matches: m,
                };
                let cameras = trusted_camera(p.image_a).zip(trusted_camera(p.image_b));
                let r = verify_pair(&pair, cameras, options, seed);
                progress.advance_to(done.fetch_add(1, Ordering::Relaxed) as u64 + 1);
                match r {
                    Ok((g, _)) => Ok(g),
                    // Only a corrupt database has matches beyond the keypoints: say which file.
                    Err(e @ cairn_sfm::SfmError::KeypointOutOfRange { .. }) => {
                        Err(PipelineError::BadRecord {
                            path: db_path.clone(),
                            what: format!("matches of pair ({}, {})", p.image_a, p.image_b),
                            reason: e.to_string(),
                        })
                    }
                    Err(e) => Err(e.into()),
                }
            })
            .collect();
        db.transaction(|db| {
            for (p, g) in batch.iter().zip(results) {
                let g = g?;
                report.pairs += 1;
                if !g.is_degenerate() {
                    report.verified_pairs += 1;
                    report.inlier_matches += g.num_inliers();
                }
                db.write_two_view_geometry(p.image_a, p.image_b, &g)?;
            }
            Ok(())
        })?;
    }
    progress.end();
    report.seconds = t0.elapsed().as_secs_f64();
    Ok(report)
}
