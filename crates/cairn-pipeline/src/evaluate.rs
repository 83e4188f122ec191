//! Evaluation: a model against ground-truth cameras, as the COLMAP and GLOMAP benchmarks measure it.
//! Registered images, rotation and camera-centre errors after a Sim(3) alignment of the centres, and the
//! AUC of the relative-pose error over all image pairs (an unregistered image fails every pair it is in).

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use cairn_core::rotation::angle_between_deg;
use cairn_core::{Rigid3, Sim3, Vector3};
use cairn_io::colmap::read_model;
use cairn_io::ground_truth::{GroundTruthCamera, GroundTruthFormat, read_ground_truth};
use cairn_scene::Reconstruction;
use serde::Serialize;

use crate::PipelineError;

/// The similarity that maps the model onto the ground truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Align {
    /// Umeyama on the camera centres, as the COLMAP and GLOMAP benchmarks do.
    #[default]
    Centers,
    /// Centres and orientations: well posed even when the centres lie near a line.
    Poses,
}

/// Below this ratio of the second to the largest standard deviation of the true centres, the centres
/// hardly fix the rotation about their main axis, and the report says so.
const NEAR_COLLINEAR_RATIO: f64 = 0.2;

/// AUC thresholds of the relative-pose error, in degrees.
pub const AUC_THRESHOLDS_DEG: [f64; 4] = [1.0, 3.0, 5.0, 10.0];

/// What `cairn evaluate` reports.
#[derive(Clone, Debug, Serialize)]
pub struct Evaluation {
    pub num_ground_truth_images: usize,
    pub num_registered: usize,
    /// Registered images the ground truth does not know (not evaluated).
    pub num_unknown: usize,
    /// After the Sim(3) alignment of the camera centres, degrees.
    pub rotation_error_median_deg: Option<f64>,
    pub rotation_error_max_deg: Option<f64>,
    /// Centre error after alignment over the scene's size (the RMS distance of the true centres from their
    /// mean).
    pub center_error_median_rel: Option<f64>,
    pub center_error_max_rel: Option<f64>,
    pub scene_size: f64,
    /// AUC (percent) of max(rotation error, translation-direction error) of every image pair, at
    /// [`AUC_THRESHOLDS_DEG`].
    pub auc_pct: [f64; 4],
    pub alignment: Align,
    /// The standard deviations of the true centres along their principal axes, largest first.
    pub center_spread: [f64; 3],
    pub per_image: Vec<ImageError>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ImageError {
    pub name: String,
    pub registered: bool,
    pub rotation_error_deg: Option<f64>,
    pub center_error_rel: Option<f64>,
}

/// Reads the model in `model_dir` (COLMAP, text or binary) and the ground truth at `ground_truth`, and
/// evaluates the model's registered images against it.
pub fn evaluate_model(
    model_dir: &Path,
    ground_truth: &Path,
    format: GroundTruthFormat,
    alignment: Align,
) -> Result<Evaluation, PipelineError> {
    let rec = read_model(model_dir)?;
    let truth = read_ground_truth(ground_truth, format)?;
    if truth.is_empty() {
        return Err(PipelineError::EmptyGroundTruth {
            path: ground_truth.to_path_buf(),
        });
    }
    Ok(evaluate_reconstruction(&rec, &truth, alignment))
}

/// Evaluates the registered images of `rec` against `truth`.
pub fn evaluate_reconstruction(
    rec: &Reconstruction,
    truth: &[GroundTruthCamera],
    alignment: Align,
) -> Evaluation {
    let estimated: Vec<(String, Rigid3)> = rec
        .registered_images()
        .map(|im| (im.name.clone(), im.cam_from_world))
        .collect();
    evaluate(&estimated, truth, alignment)
}

/// Evaluates `estimated` (image name, pose) against `truth`.
pub fn evaluate(
    estimated: &[(String, Rigid3)],
    truth: &[GroundTruthCamera],
    alignment: Align,
) -> Evaluation {
    let by_name: HashMap<&str, &Rigid3> = estimated.iter().map(|(n, p)| (n.as_str(), p)).collect();
    let pairs: Vec<(&GroundTruthCamera, Option<&Rigid3>)> = truth
        .iter()
        .map(|gt| (gt, by_name.get(gt.name.as_str()).copied()))
        .collect();
    let num_registered = pairs.iter().filter(|(_, e)| e.is_some()).count();
    let known: std::collections::HashSet<&str> = truth.iter().map(|g| g.name.as_str()).collect();
    let num_unknown = estimated
        .iter()
        .filter(|(n, _)| !known.contains(n.as_str()))
        .count();

    let gt_centers: Vec<Vector3<f64>> = truth.iter().map(|g| g.cam_from_world.center()).collect();
    let scene_size = cairn_core::sim3::rms_spread(&gt_centers);

    let (est, tru): (Vec<Rigid3>, Vec<Rigid3>) = pairs
        .iter()
        .filter_map(|(gt, e)| e.map(|e| (*e, gt.cam_from_world)))
        .unzip();
    let align = match alignment {
        Align::Centers if est.len() >= 3 => {
            let centers = |poses: &[Rigid3]| poses.iter().map(Rigid3::center).collect::<Vec<_>>();
            Sim3::umeyama(&centers(&est), &centers(&tru))
        }
        Align::Centers => None,
        Align::Poses => Sim3::align_poses(&est, &tru),
    };
    let per_image: Vec<ImageError> = pairs
        .iter()
        .map(|(gt, e)| {
            let aligned = e.zip(align.as_ref()).map(|(e, s)| s.transform_pose(e));
            ImageError {
                name: gt.name.clone(),
                registered: e.is_some(),
                rotation_error_deg: aligned
                    .map(|a| angle_between_deg(&a.rotation, &gt.cam_from_world.rotation)),
                center_error_rel: aligned.map(|a| {
                    (a.center() - gt.cam_from_world.center()).norm() / scene_size.max(f64::EPSILON)
                }),
            }
        })
        .collect();
    let rot: Vec<f64> = per_image
        .iter()
        .filter_map(|i| i.rotation_error_deg)
        .collect();
    let cen: Vec<f64> = per_image
        .iter()
        .filter_map(|i| i.center_error_rel)
        .collect();

    let mut errors = Vec::new();
    for (i, (gi, ei)) in pairs.iter().enumerate() {
        for (gj, ej) in &pairs[i + 1..] {
            errors.push(match (ei, ej) {
                (Some(ei), Some(ej)) => {
                    relative_pose_error_deg(ei, ej, &gi.cam_from_world, &gj.cam_from_world)
                }
                _ => f64::INFINITY,
            });
        }
    }
    let mut auc_pct = [0.0; 4];
    for (a, &t) in auc_pct.iter_mut().zip(&AUC_THRESHOLDS_DEG) {
        *a = 100.0 * auc(&errors, t);
    }
    Evaluation {
        num_ground_truth_images: truth.len(),
        num_registered,
        num_unknown,
        rotation_error_median_deg: median(&rot),
        rotation_error_max_deg: rot.iter().copied().reduce(f64::max),
        center_error_median_rel: median(&cen),
        center_error_max_rel: cen.iter().copied().reduce(f64::max),
        scene_size,
        auc_pct,
        alignment,
        center_spread: cairn_core::sim3::principal_spread(&gt_centers),
        per_image,
    }
}

/// The error of the pose of `j` relative to `i`: the larger of the rotation error and the angle between
/// the translation directions (scale-free), in degrees.
pub fn relative_pose_error_deg(
    est_i: &Rigid3,
    est_j: &Rigid3,
    gt_i: &Rigid3,
    gt_j: &Rigid3,
) -> f64 {
    let rel_est = compose(est_j, &est_i.inverse());
    let rel_gt = compose(gt_j, &gt_i.inverse());
    let rot = angle_between_deg(&rel_est.rotation, &rel_gt.rotation);
    let (a, b) = (rel_est.translation, rel_gt.translation);
    let trans = if a.norm() > 0.0 && b.norm() > 0.0 {
        // atan2 keeps small angles exact where acos of a cosine near 1 loses half the digits.
        a.cross(&b).norm().atan2(a.dot(&b)).to_degrees()
    } else {
        f64::INFINITY
    };
    rot.max(trans)
}

fn compose(a_from_b: &Rigid3, b_from_c: &Rigid3) -> Rigid3 {
    Rigid3::new(
        a_from_b.rotation * b_from_c.rotation,
        a_from_b.rotation * b_from_c.translation + a_from_b.translation,
    )
}

/// The area under the recall-error curve up to `threshold`, over `threshold` (0 to 1): COLMAP and GLOMAP's
/// pose AUC. Infinite errors count as failures.
pub fn auc(errors: &[f64], threshold: f64) -> f64 {
    if errors.is_empty() {
        return 0.0;
    }
    let mut sorted: Vec<f64> = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    let (mut area, mut prev_e, mut prev_r) = (0.0, 0.0, 0.0);
    for (k, &e) in sorted.iter().enumerate() {
        if e >= threshold {
            break;
        }
        let r = (k + 1) as f64 / n;
        // Trapezoid from the previous point to this one; recall steps up at each error.
        area += (e - prev_e) * (prev_r + r) / 2.0;
        prev_e = e;
        prev_r = r;
    }
    area += (threshold - prev_e) * prev_r;
    area / threshold
}

fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    Some(if s.len() % 2 == 1 {
        s[m]
    } else {
        (s[m - 1] + s[m]) / 2.0
    })
}

impl fmt::Display for Evaluation {
    /// The text report: one screen.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&format_report(self))
    }
}

fn format_report(e: &Evaluation) -> String {
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |v| format!("{v:.p$}"));
    let mut s = String::new();
    s += &format!(
        "registered        {}/{}{}\n",
        e.num_registered,
        e.num_ground_truth_images,
        if e.num_unknown > 0 {
            format!(" ({} images not in the ground truth)", e.num_unknown)
        } else {
            String::new()
        }
    );
    s += &format!(
        "rotation error    median {} deg, max {} deg\n",
        opt(e.rotation_error_median_deg, 3),
        opt(e.rotation_error_max_deg, 3)
    );
    s += &format!(
        "centre error      median {} %, max {} % of the scene size ({:.4})\n",
        opt(e.center_error_median_rel.map(|v| 100.0 * v), 3),
        opt(e.center_error_max_rel.map(|v| 100.0 * v), 3),
        e.scene_size
    );
    s += &format!(
        "relative pose AUC @1/3/5/10 deg: {:.1} / {:.1} / {:.1} / {:.1}\n",
        e.auc_pct[0], e.auc_pct[1], e.auc_pct[2], e.auc_pct[3]
    );
    let [a, b, c] = e.center_spread;
    if e.alignment == Align::Centers && b < NEAR_COLLINEAR_RATIO * a {
        s += &format!(
            "note: the true centres lie near a line (spread {a:.3} / {b:.3} / {c:.3}): the rotation about \
             it is barely fixed by the centres and adds to every rotation error; --align poses fits it to \
             the orientations\n"
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_core::UnitQuaternion;

    fn gt(name: &str, pose: Rigid3) -> GroundTruthCamera {
        GroundTruthCamera {
            name: name.into(),
            cam_from_world: pose,
            k: None,
        }
    }

    fn ring(n: usize) -> Vec<Rigid3> {
        (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                let c = Vector3::new(3.0 * a.cos(), 3.0 * a.sin(), 0.5 * (i % 2) as f64);
                let r = UnitQuaternion::from_euler_angles(0.1 * i as f64, a, 0.2);
                Rigid3::from_center(r, &c)
            })
            .collect()
    }

    #[test]
    fn auc_of_known_errors() {
        // Errors 0 everywhere: full area. All infinite: none.
        assert!((auc(&[0.0, 0.0], 1.0) - 1.0).abs() < 1e-12);
        assert_eq!(auc(&[f64::INFINITY; 3], 5.0), 0.0);
        // One pair at 0.5 deg of two: recall 0.5 from 0.5 deg on, linear from 0 to 0.5 before it.
        let a = auc(&[0.5, f64::INFINITY], 1.0);
        assert!((a - (0.5 * 0.25 + 0.5 * 0.5)).abs() < 1e-12, "{a}");
    }

    #[test]
    fn a_similar_model_scores_perfectly_and_a_missing_image_fails_its_pairs() {
        let truth: Vec<GroundTruthCamera> = ring(6)
            .into_iter()
            .enumerate()
            .map(|(i, p)| gt(&format!("{i}.png"), p))
            .collect();
        // The model is the truth in another frame: scale 0.3, rotated and shifted.
        let s = Sim3::new(
            0.3,
            UnitQuaternion::from_euler_angles(0.4, -0.2, 1.0),
            Vector3::new(1.0, -2.0, 0.5),
        );
        let est: Vec<(String, Rigid3)> = truth
            .iter()
            .map(|g| (g.name.clone(), s.transform_pose(&g.cam_from_world)))
            .collect();
        let e = evaluate(&est, &truth, Align::Centers);
        assert_eq!(e.num_registered, 6);
        assert!(e.rotation_error_max_deg.unwrap() < 1e-6);
        assert!(e.center_error_max_rel.unwrap() < 1e-6);
        assert!(
            e.auc_pct.iter().all(|&a| (a - 100.0).abs() < 1e-6),
            "{:?}",
            e.auc_pct
        );
        // Drop one image: 5 of its 15 pairs fail.
        let e = evaluate(&est[1..], &truth, Align::Centers);
        assert_eq!(e.num_registered, 5);
        assert!(
            (e.auc_pct[0] - 100.0 * 10.0 / 15.0).abs() < 1e-6,
            "{:?}",
            e.auc_pct
        );
        // Rotate one camera by 2 degrees: its pairs fall out of AUC@1 but not of AUC@10.
        let mut bad = est.clone();
        let center = bad[0].1.center();
        let turned =
            UnitQuaternion::from_euler_angles(2f64.to_radians(), 0.0, 0.0) * bad[0].1.rotation;
        bad[0].1 = Rigid3::from_center(turned, &center);
        let e = evaluate(&bad, &truth, Align::Centers);
        assert!(
            e.auc_pct[0] < 70.0 && e.auc_pct[3] > 80.0,
            "{:?}",
            e.auc_pct
        );
        assert!((e.rotation_error_max_deg.unwrap() - 2.0).abs() < 0.5);
    }

    #[test]
    fn pose_alignment_fixes_the_roll_that_nearly_collinear_centres_leave_open() {
        // A sideways walk: true centres 5 cm about the x axis, estimated ones 1 cm off the truth; every
        // orientation exact.
        let truth: Vec<GroundTruthCamera> = (0..5)
            .map(|i| {
                let c = Vector3::new(i as f64, 0.05 * (i % 2) as f64, 0.0);
                let r = UnitQuaternion::from_euler_angles(0.05 * i as f64, 0.3, 0.0);
                gt(&format!("{i}.png"), Rigid3::from_center(r, &c))
            })
            .collect();
        let est: Vec<(String, Rigid3)> = truth
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let wobble = 0.01 * [1.0, -1.0, -1.0, 1.0, 0.5][i];
                let c = g.cam_from_world.center() + Vector3::new(0.0, wobble, -wobble);
                (
                    g.name.clone(),
                    Rigid3::from_center(g.cam_from_world.rotation, &c),
                )
            })
            .collect();
        let by_centers = evaluate(&est, &truth, Align::Centers);
        let by_poses = evaluate(&est, &truth, Align::Poses);
        let (c, p) = (
            by_centers.rotation_error_max_deg.unwrap(),
            by_poses.rotation_error_max_deg.unwrap(),
        );
        assert!(
            p < 0.1 && c > 5.0 * p,
            "centres alone: {c} deg, poses: {p} deg"
        );
        assert!(format_report(&by_centers).contains("near a line"));
        assert!(!format_report(&by_poses).contains("near a line"));
    }
}
