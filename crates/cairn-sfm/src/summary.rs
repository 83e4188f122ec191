//! What a run did, as `report/summary.json` shows it: what was registered, what was not and why, the
//! model's size and its reprojection error before and after the final bundle adjustment.

use serde::Serialize;

use crate::options::MapperKind;

/// The verification of one image pair.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PairReport {
    pub image_a: String,
    pub image_b: String,
    pub num_matches: usize,
    pub num_inliers: usize,
    /// `Calibrated`, `Planar`, … or `NotVerified` when the pair had too few matches to try.
    pub configuration: String,
    pub num_inliers_e: usize,
    pub num_inliers_f: usize,
    pub num_inliers_h: usize,
    pub median_tri_angle_deg: Option<f64>,
    /// Whether its inliers entered the tracks.
    pub used: bool,
    /// Why it was not used, when it was not.
    pub note: Option<String>,
}

/// One try of an initial pair.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct InitialPairAttempt {
    pub image_a: String,
    pub image_b: String,
    pub num_inliers: usize,
    pub median_tri_angle_deg: Option<f64>,
    pub accepted: bool,
    pub num_points: usize,
    pub reason: Option<String>,
}

/// An image the mapper could not register, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImageFailure {
    pub image: String,
    pub reason: String,
}

/// A bundle adjustment's outcome.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BaReport {
    pub num_iterations: usize,
    /// Half the sum of the (robust) squared errors, px², as the solver reports it.
    pub initial_cost: f64,
    pub final_cost: f64,
    pub termination: String,
    pub usable: bool,
}

/// The summary of a mapper run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SfmSummary {
    /// Which mapper built the model.
    pub mapper: MapperKind,
    pub num_images: usize,
    pub num_registered_images: usize,
    /// In registration order.
    pub registered_images: Vec<String>,
    pub unregistered_images: Vec<ImageFailure>,
    pub initial_pair: Option<[String; 2]>,
    pub initial_pair_attempts: Vec<InitialPairAttempt>,
    pub pairs: Vec<PairReport>,
    pub num_tracks: usize,
    /// Matches left out of the tracks because they joined two keypoints of one image.
    pub num_track_conflicts: usize,
    pub num_points: usize,
    pub num_observations: usize,
    pub mean_track_length: f64,
    pub mean_reprojection_error_before_final_ba_px: Option<f64>,
    pub mean_reprojection_error_after_final_ba_px: Option<f64>,
    pub final_ba: Option<BaReport>,
    pub num_local_ba: usize,
    pub num_global_ba: usize,
    /// Wall-clock seconds of each phase of the run.
    pub seconds: PhaseSeconds,
    /// What the global mapper did before bundle adjustment; `None` for the incremental mapper.
    pub global: Option<GlobalReport>,
}

/// The global mapper's view graph, rotation averaging and global positioning.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct GlobalReport {
    /// Pairs with a relative pose and enough inliers.
    pub num_view_graph_pairs: usize,
    /// Pairs dropped because every triangle they close is inconsistent.
    pub num_triplet_rejected_pairs: usize,
    /// Pairs dropped after rotation averaging for disagreeing with the averaged rotations.
    pub num_rotation_rejected_pairs: usize,
    /// Images in the largest connected part of the view graph (the ones positioned).
    pub num_connected_images: usize,
    /// Independent loops of that part after cleaning (pairs − images + 1): 0 for a tree, such as a chain
    /// of pairs, whose rotations nothing checks and whose drift only bundle adjustment can reduce.
    pub num_independent_loops: usize,
    pub rotation_iterations: usize,
    /// Median and largest angle between each kept pair's relative rotation and the averaged ones, degrees.
    pub rotation_residual_median_deg: f64,
    pub rotation_residual_max_deg: f64,
    pub positioning_tracks: usize,
    pub positioning_observations: usize,
    pub positioning_iterations: usize,
    /// Median angle between each observation's ray and its point after positioning, degrees.
    pub positioning_median_angle_deg: f64,
}

/// Where a mapper run spent its time, in wall-clock seconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PhaseSeconds {
    /// Geometric verification of the pairs and the tracks.
    pub verification: f64,
    /// Two-view reconstructions of the initial-pair candidates.
    pub initial_pair: f64,
    /// Next-image choice, absolute pose and triangulation of the new image's tracks.
    pub registration: f64,
    /// Local bundle adjustments with their filtering.
    pub local_ba: f64,
    /// Global bundle adjustments of the incremental phase with their filtering and retriangulation.
    pub global_ba: f64,
    /// The final rounds of global bundle adjustment, filtering and retriangulation.
    pub final_ba: f64,
    /// The global mapper: the view graph and rotation averaging.
    pub rotation_averaging: f64,
    /// The global mapper: positions and points at once.
    pub global_positioning: f64,
}

impl std::fmt::Display for SfmSummary {
    /// What `cairn sfm` prints: the model in one line, then each image not registered and each pair not
    /// used, with why.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let px = |v: Option<f64>| v.map_or("n/a".into(), |v| format!("{v:.3}"));
        writeln!(
            f,
            "registered {}/{} images, {} points, {} observations, mean track length {:.2}, mean reprojection error {} -> {} px",
            self.num_registered_images,
            self.num_images,
            self.num_points,
            self.num_observations,
            self.mean_track_length,
            px(self.mean_reprojection_error_before_final_ba_px),
            px(self.mean_reprojection_error_after_final_ba_px),
        )?;
        for u in &self.unregistered_images {
            writeln!(f, "not registered: {}: {}", u.image, u.reason)?;
        }
        for p in self.pairs.iter().filter(|p| !p.used) {
            let note = p.note.as_deref().unwrap_or("");
            writeln!(f, "pair {}-{} not used: {note}", p.image_a, p.image_b)?;
        }
        Ok(())
    }
}
