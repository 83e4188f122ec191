//! How far an estimated reconstruction is from the ground truth, up to the similarity that SfM cannot
//! recover.

use std::collections::HashMap;
use std::fmt;

use cairn_core::{ImageId, Rigid3, Sim3, UnitQuaternion, Vector3};
use cairn_scene::{Image, Reconstruction};
use serde::{Deserialize, Serialize};

/// Below this ratio of the spread across the best-fitting line to the spread along it, the true camera
/// centres count as collinear: the centres alone would leave the rotation about that line free (or, when
/// the estimate is noisy, fix it by the noise), so the alignment uses the camera axes as well.
pub const COLLINEAR_RATIO: f64 = 1e-3;

/// How the estimate was aligned to the truth (see [`compare`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Alignment {
    /// Umeyama on the camera centres alone.
    Centers,
    /// Umeyama on the camera centres and, for each camera, the tips of its three axes scaled by the spread
    /// of the centres: used when the true centres are collinear (a line or forward motion) or fewer than 3.
    CentersAndAxes,
}

/// The errors of one image common to the estimate and the truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageError {
    /// The image's id in the truth (the estimate's may differ: images are matched by name).
    pub image_id: ImageId,
    pub name: String,
    /// The angle between the true orientation and the aligned estimated one, in degrees.
    pub rotation_error_deg: f64,
    /// The distance between the true centre and the aligned estimated one, in the truth's units.
    pub center_error: f64,
    /// `center_error / scene_size`.
    pub relative_center_error: f64,
}

/// The comparison of an estimated reconstruction with the truth after Sim(3) alignment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Registered images of the truth that are registered in the estimate too.
    pub num_common: usize,
    /// Registered images of the truth that the estimate lacks or has not registered.
    pub num_missing: usize,
    /// The similarity that maps the estimate onto the truth.
    pub truth_from_estimate: Sim3,
    pub alignment: Alignment,
    /// The largest distance between two registered true camera centres: the unit of the relative centre
    /// errors. Taken from the cameras rather than the points so that it does not depend on which points a
    /// model holds, and is defined for a model without points.
    pub scene_size: f64,
    /// In the truth's image order.
    pub images: Vec<ImageError>,
    pub median_rotation_error_deg: f64,
    pub max_rotation_error_deg: f64,
    pub median_relative_center_error: f64,
    pub max_relative_center_error: f64,
}

/// Compares the registered images of `estimate` with those of `truth`, matched by name.
///
/// The estimate is first mapped onto the truth by the least-squares similarity ([`Sim3::umeyama`]) of
/// the matched camera centres; where the true centres are collinear (within [`COLLINEAR_RATIO`]) or
/// fewer than three, by that of the centres together with each camera's axes
/// ([`Alignment::CentersAndAxes`]), which fixes the rotation about the line too. The errors of each image
/// are then those of its aligned pose ([`Sim3::transform_pose`]).
///
/// `None` when fewer than two images are common, when the true centres all coincide, or when the
/// estimate's matched centres are degenerate (all at one place): no similarity is determined then.
/// The alignment is a least-squares fit, not a robust one: one wildly wrong camera spreads its error over
/// the others.
pub fn compare(estimate: &Reconstruction, truth: &Reconstruction) -> Option<Comparison> {
    let mut by_name: HashMap<&str, &Image> = HashMap::new();
    for image in estimate.registered_images() {
        by_name.entry(image.name.as_str()).or_insert(image);
    }
    let true_images: Vec<&Image> = truth.registered_images().collect();
    let pairs: Vec<(&Image, &Image)> = true_images
        .iter()
        .filter_map(|t| by_name.get(t.name.as_str()).map(|e| (*t, *e)))
        .collect();
    let num_common = pairs.len();
    if num_common < 2 {
        return None;
    }
    let scene_size = max_distance(
        &true_images
            .iter()
            .map(|i| i.cam_from_world.center())
            .collect::<Vec<_>>(),
    );
    if !(scene_size > 0.0 && scene_size.is_finite()) {
        return None;
    }

    let est_centers: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|(_, e)| e.cam_from_world.center())
        .collect();
    let true_centers: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|(t, _)| t.cam_from_world.center())
        .collect();
    let by_centers = (num_common >= 3 && !is_collinear(&true_centers))
        .then(|| Sim3::umeyama(&est_centers, &true_centers))
        .flatten();
    let (truth_from_estimate, alignment) = match by_centers {
        Some(sim) => (sim, Alignment::Centers),
        None => (align_with_axes(&pairs)?, Alignment::CentersAndAxes),
    };

    let images: Vec<ImageError> = pairs
        .iter()
        .map(|(t, e)| {
            let aligned = truth_from_estimate.transform_pose(&e.cam_from_world);
            let center_error = (aligned.center() - t.cam_from_world.center()).norm();
            ImageError {
                image_id: t.id(),
                name: t.name.clone(),
                rotation_error_deg: rotation_angle_deg(
                    &aligned.rotation,
                    &t.cam_from_world.rotation,
                ),
                center_error,
                relative_center_error: center_error / scene_size,
            }
        })
        .collect();
    let rotation: Vec<f64> = images.iter().map(|i| i.rotation_error_deg).collect();
    let center: Vec<f64> = images.iter().map(|i| i.relative_center_error).collect();
    Some(Comparison {
        num_common,
        num_missing: true_images.len() - num_common,
        truth_from_estimate,
        alignment,
        scene_size,
        median_rotation_error_deg: median(&rotation),
        max_rotation_error_deg: max(&rotation),
        median_relative_center_error: median(&center),
        max_relative_center_error: max(&center),
        images,
    })
}

impl fmt::Display for Comparison {
    /// One line for test failure messages.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} common, {} missing; rotation median {:.3e}° max {:.3e}°; centre median {:.3e} max {:.3e} of {:.4} ({:?})",
            self.num_common,
            self.num_missing,
            self.median_rotation_error_deg,
            self.max_rotation_error_deg,
            self.median_relative_center_error,
            self.max_relative_center_error,
            self.scene_size,
            self.alignment,
        )
    }
}

fn align_with_axes(pairs: &[(&Image, &Image)]) -> Option<Sim3> {
    let est: Vec<Rigid3> = pairs.iter().map(|(_, e)| e.cam_from_world).collect();
    let tru: Vec<Rigid3> = pairs.iter().map(|(t, _)| t.cam_from_world).collect();
    Sim3::align_poses(&est, &tru)
}

fn is_collinear(points: &[Vector3<f64>]) -> bool {
    let [first, second, _] = cairn_core::sim3::principal_spread(points);
    second <= COLLINEAR_RATIO * first
}

fn max_distance(points: &[Vector3<f64>]) -> f64 {
    let mut best = 0.0f64;
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            best = best.max((a - b).norm());
        }
    }
    best
}

/// The angle of `a⁻¹ b` in degrees, accurate near zero (`2 atan2(|v|, |w|)`, where `acos(w)` would lose
/// half the digits: a true error of 1e-12° would read as 1e-6°).
pub fn rotation_angle_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let q = a.inverse() * b;
    (2.0 * q.imag().norm().atan2(q.w.abs())).to_degrees()
}

/// The median (the mean of the two middle values for an even count); NaN for an empty slice.
fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    if sorted.len().is_multiple_of(2) {
        0.5 * (sorted[mid - 1] + sorted[mid])
    } else {
        sorted[mid]
    }
}

fn max(values: &[f64]) -> f64 {
    values.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn small_angles_keep_their_digits() {
        let a = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3);
        let b = a * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 1e-12f64.to_radians());
        let angle = rotation_angle_deg(&a, &b);
        assert!((angle - 1e-12).abs() < 1e-15, "{angle}");
    }

    #[test]
    fn collinearity() {
        let line: Vec<_> = (0..5)
            .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 1.0))
            .collect();
        assert!(is_collinear(&line));
        let mut bent = line.clone();
        bent[2].z += 0.1;
        assert!(!is_collinear(&bent));
    }
}
