//! What both mappers start from: the geometric verification of every pair that comes with putative
//! matches only, and the tracks of the verified inliers.

use std::collections::HashMap;

use cairn_core::{Camera, CameraId, ImageId};
use nalgebra::Vector2;
use rayon::prelude::*;
use tracing::{debug, info};

use crate::input::{MatchGraph, Tracks};
use crate::summary::PairReport;
use crate::verification::{PairGeometry, PairKeypoints, verify_pair};
use crate::{MapperOptions, SfmError};

/// The geometric verification of one input pair.
#[derive(Clone, Debug, PartialEq)]
pub struct VerifiedPair {
    pub image_a: ImageId,
    pub image_b: ImageId,
    /// The putative matches, as given.
    pub matches: Vec<(u32, u32)>,
    /// One flag per match (all false when not verified).
    pub inlier_mask: Vec<bool>,
    /// `None` when the pair had too few matches to try.
    pub geometry: Option<PairGeometry>,
    /// Whether the inliers entered the tracks.
    pub used: bool,
    pub note: Option<String>,
}

/// The input's images by id: names, cameras and keypoints.
pub(crate) struct Lookup<'a> {
    names: HashMap<ImageId, &'a str>,
    cameras: HashMap<CameraId, &'a Camera>,
    image_camera: HashMap<ImageId, CameraId>,
    keypoints: HashMap<ImageId, &'a [Vector2<f64>]>,
}

impl<'a> Lookup<'a> {
    pub(crate) fn new(input: &'a MatchGraph) -> Self {
        Self {
            names: input
                .images
                .iter()
                .map(|i| (i.id, i.name.as_str()))
                .collect(),
            cameras: input.cameras.iter().map(|c| (c.id, c)).collect(),
            image_camera: input.images.iter().map(|i| (i.id, i.camera_id)).collect(),
            keypoints: input
                .images
                .iter()
                .map(|i| (i.id, i.keypoints.as_slice()))
                .collect(),
        }
    }

    /// The image's name, or its id when it has none.
    pub(crate) fn name(&self, id: ImageId) -> String {
        self.names
            .get(&id)
            .map_or_else(|| id.to_string(), |n| n.to_string())
    }

    pub(crate) fn keypoints(&self, id: ImageId) -> Result<&'a [Vector2<f64>], SfmError> {
        self.keypoints
            .get(&id)
            .copied()
            .ok_or(SfmError::UnknownImage(id, id))
    }

    pub(crate) fn camera(&self, id: ImageId) -> Option<&'a Camera> {
        self.image_camera
            .get(&id)
            .and_then(|c| self.cameras.get(c))
            .copied()
    }

    pub(crate) fn cameras_of(
        &self,
        a: ImageId,
        b: ImageId,
    ) -> Result<(&'a Camera, &'a Camera), SfmError> {
        self.camera(a)
            .zip(self.camera(b))
            .ok_or(SfmError::UnknownImage(a, b))
    }
}

/// Verifies every pair of `input` that has no verified geometry yet (E, F and H by RANSAC) and takes
/// those that have one as they are. Pairs are independent and each RANSAC seed derives from the pair's
/// image ids: verifying them in parallel gives the same result as in sequence.
pub(crate) fn verify_pairs(
    input: &MatchGraph,
    lookup: &Lookup<'_>,
    opts: &MapperOptions,
) -> Result<Vec<VerifiedPair>, SfmError> {
    let verified: Vec<VerifiedPair> = input
        .pairs
        .par_iter()
        .map(|pair| -> Result<VerifiedPair, SfmError> {
            let n = pair.matches.len();
            let mut vp = VerifiedPair {
                image_a: pair.image_a,
                image_b: pair.image_b,
                matches: pair.matches.clone(),
                inlier_mask: vec![false; n],
                geometry: None,
                used: false,
                note: None,
            };
            if let Some(g) = &pair.geometry {
                // Verified before (a database): its matches are the inliers.
                vp.inlier_mask = vec![true; n];
                vp.used = !g.is_degenerate() && n >= opts.min_pair_inliers;
                if !vp.used {
                    vp.note = Some(format!(
                        "{:?} with {n} inliers (< {})",
                        g.configuration, opts.min_pair_inliers
                    ));
                }
                vp.geometry = Some(g.clone());
                return Ok(vp);
            }
            // 8 matches is the least the 8-point F needs; below the inlier minimum nothing can pass.
            let min_matches = opts.min_pair_inliers.max(8);
            if n < min_matches {
                vp.note = Some(format!("too few matches ({n} < {min_matches})"));
                return Ok(vp);
            }
            let pair_keypoints = PairKeypoints {
                image_a: pair.image_a,
                image_b: pair.image_b,
                keypoints_a: lookup.keypoints(pair.image_a)?,
                keypoints_b: lookup.keypoints(pair.image_b)?,
                matches: &pair.matches,
            };
            let (geometry, mask) = verify_pair(
                &pair_keypoints,
                Some(lookup.cameras_of(pair.image_a, pair.image_b)?),
                &opts.two_view,
                opts.seed,
            )?;
            vp.inlier_mask = mask;
            if geometry.is_degenerate() || geometry.num_inliers() < opts.min_pair_inliers {
                vp.note = Some(format!(
                    "too few inliers ({} < {})",
                    geometry.num_inliers(),
                    opts.min_pair_inliers
                ));
            } else {
                vp.used = true;
            }
            vp.geometry = Some(geometry);
            Ok(vp)
        })
        .collect::<Result<_, _>>()?;
    for vp in &verified {
        match &vp.geometry {
            Some(g) if vp.used => debug!(
                a = %lookup.name(vp.image_a), b = %lookup.name(vp.image_b), matches = vp.matches.len(),
                inliers = g.num_inliers(), configuration = ?g.configuration,
                tri_angle_deg = g.median_tri_angle_deg.unwrap_or(0.0), "pair used"
            ),
            _ => debug!(
                a = %lookup.name(vp.image_a), b = %lookup.name(vp.image_b), matches = vp.matches.len(),
                note = vp.note.as_deref().unwrap_or(""), "pair not used"
            ),
        }
    }
    let num_used = verified.iter().filter(|vp| vp.used).count();
    info!(
        pairs = verified.len(),
        used = num_used,
        not_used = verified.len() - num_used,
        "image pairs verified"
    );
    Ok(verified)
}

/// The tracks of the inliers of the used pairs, the best-supported pairs first so that they win
/// conflicts.
pub(crate) fn build_tracks(verified: &[VerifiedPair]) -> Tracks {
    let mut order: Vec<usize> = (0..verified.len()).filter(|&i| verified[i].used).collect();
    // The best-supported pairs first, so that they win conflicts.
    order.sort_by_key(|&i| {
        std::cmp::Reverse(verified[i].inlier_mask.iter().filter(|b| **b).count())
    });
    let inlier_matches: Vec<Vec<(u32, u32)>> = verified
        .iter()
        .map(|vp| {
            vp.matches
                .iter()
                .zip(&vp.inlier_mask)
                .filter_map(|(m, &ok)| ok.then_some(*m))
                .collect()
        })
        .collect();
    let tracks = Tracks::build(order.iter().map(|&i| {
        (
            verified[i].image_a,
            verified[i].image_b,
            inlier_matches[i].as_slice(),
        )
    }));
    info!(
        tracks = tracks.len(),
        conflicts = tracks.num_conflicts,
        "tracks built"
    );
    tracks
}

/// One report line per verified pair.
pub(crate) fn pair_reports(verified: &[VerifiedPair], lookup: &Lookup<'_>) -> Vec<PairReport> {
    verified
        .iter()
        .map(|vp| {
            let g = vp.geometry.as_ref();
            PairReport {
                image_a: lookup.name(vp.image_a),
                image_b: lookup.name(vp.image_b),
                num_matches: vp.matches.len(),
                num_inliers: g.map_or(0, |g| g.num_inliers()),
                configuration: match g {
                    Some(g) => format!("{:?}", g.configuration),
                    None => "NotVerified".into(),
                },
                num_inliers_e: g.and_then(|g| g.inlier_counts).map_or(0, |c| c.e),
                num_inliers_f: g.and_then(|g| g.inlier_counts).map_or(0, |c| c.f),
                num_inliers_h: g.and_then(|g| g.inlier_counts).map_or(0, |c| c.h),
                median_tri_angle_deg: g.and_then(|g| g.median_tri_angle_deg),
                used: vp.used,
                note: vp.note.clone(),
            }
        })
        .collect()
}
