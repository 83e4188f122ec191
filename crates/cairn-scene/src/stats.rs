use serde::{Deserialize, Serialize};

use crate::Reconstruction;

/// The figures of COLMAP's `model_analyzer`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelStats {
    pub cameras: usize,
    pub images: usize,
    pub registered_images: usize,
    pub points: usize,
    pub observations: usize,
    /// Observations per point.
    pub mean_track_length: f64,
    /// Observations per registered image.
    pub mean_observations_per_image: f64,
    /// The mean of the points' stored errors (those that have one, error >= 0), in pixels, as COLMAP
    /// computes it.
    pub mean_reprojection_error_px: f64,
}

impl ModelStats {
    pub fn of(rec: &Reconstruction) -> Self {
        let points = rec.num_points3d();
        let observations = rec.num_observations();
        let registered_images = rec.num_reg_images();
        let (err_sum, err_count) = rec
            .points3d()
            .filter(|(_, p)| p.error >= 0.0)
            .fold((0.0, 0usize), |(s, n), (_, p)| (s + p.error, n + 1));
        let ratio = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
        Self {
            cameras: rec.num_cameras(),
            images: rec.num_images(),
            registered_images,
            points,
            observations,
            mean_track_length: ratio(observations, points),
            mean_observations_per_image: ratio(observations, registered_images),
            mean_reprojection_error_px: if err_count > 0 {
                err_sum / err_count as f64
            } else {
                0.0
            },
        }
    }
}

impl std::fmt::Display for ModelStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "Cameras: {}", self.cameras)?;
        writeln!(f, "Images: {}", self.images)?;
        writeln!(f, "Registered images: {}", self.registered_images)?;
        writeln!(f, "Points: {}", self.points)?;
        writeln!(f, "Observations: {}", self.observations)?;
        writeln!(f, "Mean track length: {:.6}", self.mean_track_length)?;
        writeln!(
            f,
            "Mean observations per image: {:.6}",
            self.mean_observations_per_image
        )?;
        write!(
            f,
            "Mean reprojection error: {:.6}px",
            self.mean_reprojection_error_px
        )
    }
}
