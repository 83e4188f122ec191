//! Which images each reference image is matched against, and the depths the sparse model already knows.
//!
//! Sources are ranked as in MVSNet and ACMM: every 3-D point that both images see adds a weight that peaks
//! at a triangulation angle of `preferred_angle_deg` (narrower angles are unreliable, much wider ones see
//! the surface too differently), and a pair whose points are mostly seen from nearly the same direction is
//! left out.

use std::collections::HashMap;

use cairn_core::ImageId;
use cairn_scene::Reconstruction;
use nalgebra::Vector3;
use serde::Serialize;

use crate::MvsError;

/// Options of [`select_views`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewSelectionOptions {
    /// At most this many source images per reference image. Default 8.
    pub max_source_images: usize,
    /// The triangulation angle that scores highest. Default 5°.
    pub preferred_angle_deg: f64,
    /// Sources whose shared points' median triangulation angle is below this are left out. Default 1°.
    pub min_median_angle_deg: f64,
    /// Sources that share fewer points are left out. Default 10.
    pub min_shared_points: usize,
}

impl Default for ViewSelectionOptions {
    fn default() -> Self {
        Self {
            max_source_images: 8,
            preferred_angle_deg: 5.0,
            min_median_angle_deg: 1.0,
            min_shared_points: 10,
        }
    }
}

impl ViewSelectionOptions {
    pub fn validate(&self) -> Result<(), MvsError> {
        let bad = |field, message: &str| {
            Err(MvsError::InvalidOption {
                field,
                message: message.into(),
            })
        };
        if !(1..=crate::MAX_SOURCES).contains(&self.max_source_images) {
            return bad("max_source_images", "must be between 1 and 32");
        }
        if !(self.preferred_angle_deg > 0.0 && self.preferred_angle_deg < 90.0) {
            return bad("preferred_angle_deg", "must be in (0, 90)");
        }
        if !(self.min_median_angle_deg >= 0.0 && self.min_median_angle_deg < 90.0) {
            return bad("min_median_angle_deg", "must be in [0, 90)");
        }
        Ok(())
    }
}

/// The sources of one reference image and the depths of the points it sees.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewSelection {
    pub image_id: ImageId,
    /// The chosen source images, best first.
    pub sources: Vec<ImageId>,
    /// The depths (z in the camera) of the 3-D points the image observes: 2nd and 98th percentile, widened
    /// by a quarter on each side. `None` when it observes fewer than 3 points in front of it.
    pub depth_range: Option<[f32; 2]>,
}

/// [`ViewSelection`] for each registered image of `rec`, in the model's order.
pub fn select_views(
    rec: &Reconstruction,
    options: &ViewSelectionOptions,
) -> Result<Vec<ViewSelection>, MvsError> {
    options.validate()?;
    let registered: Vec<ImageId> = rec.registered_images().map(|i| i.id()).collect();
    if registered.len() < 2 {
        return Err(MvsError::TooFewImages(registered.len()));
    }
    let centers: HashMap<ImageId, Vector3<f64>> = rec
        .registered_images()
        .map(|i| (i.id(), i.cam_from_world.center()))
        .collect();
    // Per image pair: the triangulation angles of the points both see.
    let mut angles: HashMap<(ImageId, ImageId), Vec<f32>> = HashMap::new();
    let mut depths: HashMap<ImageId, Vec<f32>> = HashMap::new();
    for (_, point) in rec.points3d() {
        let seen: Vec<ImageId> = {
            let mut ids: Vec<ImageId> = point
                .track()
                .iter()
                .map(|el| el.image_id)
                .filter(|id| centers.contains_key(id))
                .collect();
            ids.sort_unstable();
            ids.dedup();
            ids
        };
        for (a_idx, &a) in seen.iter().enumerate() {
            let image = rec.image(a).expect("tracks name images of the model");
            let z = image.cam_from_world.apply(&point.xyz).z;
            if z > 0.0 {
                depths.entry(a).or_default().push(z as f32);
            }
            let ray_a = (point.xyz - centers[&a]).normalize();
            for &b in &seen[a_idx + 1..] {
                let ray_b = (point.xyz - centers[&b]).normalize();
                let angle = ray_a.dot(&ray_b).clamp(-1.0, 1.0).acos().to_degrees() as f32;
                angles.entry((a, b)).or_default().push(angle);
            }
        }
    }
    let sigma = |angle: f64| -> f64 {
        if angle <= options.preferred_angle_deg {
            1.0
        } else {
            10.0
        }
    };
    Ok(registered
        .iter()
        .map(|&reference| {
            let mut scored: Vec<(f64, ImageId)> = registered
                .iter()
                .filter(|&&other| other != reference)
                .filter_map(|&other| {
                    let key = (reference.min(other), reference.max(other));
                    let list = angles.get(&key)?;
                    if list.len() < options.min_shared_points {
                        return None;
                    }
                    let mut sorted = list.clone();
                    sorted.sort_unstable_by(f32::total_cmp);
                    if (sorted[sorted.len() / 2] as f64) < options.min_median_angle_deg {
                        return None;
                    }
                    let score: f64 = list
                        .iter()
                        .map(|&a| {
                            let d = a as f64 - options.preferred_angle_deg;
                            (-d * d / (2.0 * sigma(a as f64).powi(2))).exp()
                        })
                        .sum();
                    Some((score, other))
                })
                .collect();
            scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            scored.truncate(options.max_source_images);
            let depth_range = depths.get(&reference).and_then(|d| {
                if d.len() < 3 {
                    return None;
                }
                let mut d = d.clone();
                d.sort_unstable_by(f32::total_cmp);
                let at = |q: f64| d[((d.len() - 1) as f64 * q).round() as usize];
                Some([at(0.02) * 0.75, at(0.98) * 1.25])
            });
            ViewSelection {
                image_id: reference,
                sources: scored.into_iter().map(|(_, id)| id).collect(),
                depth_range,
            }
        })
        .collect())
}
