//! The generator: determinism, visibility, noise, outliers, camera models, planar scenes and the views a
//! test reads (truth, correspondences, unposed input).

use std::collections::{HashMap, HashSet};

use cairn_core::{CameraModel, Point3DId, Vector2, Vector3};
use cairn_scene::TrackElement;
use cairn_testkit::{CameraLayout, PointLayout, SceneConfig, SyntheticScene, TestkitError};

const LAYOUTS: [CameraLayout; 4] = [
    CameraLayout::Ring,
    CameraLayout::Line,
    CameraLayout::Random,
    CameraLayout::ForwardMotion,
];
const POINT_LAYOUTS: [PointLayout; 2] = [PointLayout::Volume, PointLayout::Plane];

fn generate(config: SceneConfig) -> SyntheticScene {
    SyntheticScene::generate(&config).expect("valid config")
}

/// Every combination of camera and point layout, with a seed each.
fn all_layouts() -> impl Iterator<Item = SceneConfig> {
    LAYOUTS.into_iter().flat_map(|layout| {
        POINT_LAYOUTS.into_iter().map(move |points| SceneConfig {
            layout,
            points,
            seed: 11,
            ..SceneConfig::default()
        })
    })
}

#[test]
fn same_seed_gives_the_same_scene() {
    for config in all_layouts() {
        let config = SceneConfig {
            outlier_fraction: 0.1,
            ..config
        };
        assert_eq!(
            generate(config.clone()),
            generate(config.clone()),
            "{config:?}"
        );
        let other = generate(SceneConfig {
            seed: config.seed + 1,
            ..config.clone()
        });
        assert_ne!(generate(config.clone()).points, other.points, "{config:?}");
    }
}

#[test]
fn noise_and_outliers_leave_points_and_poses_alone() {
    for layout in LAYOUTS {
        let base = SceneConfig {
            layout,
            seed: 3,
            ..SceneConfig::default()
        };
        let a = generate(base.clone());
        let b = generate(SceneConfig {
            noise_px: 2.0,
            outlier_fraction: 0.3,
            ..base
        });
        assert_eq!(a.points, b.points);
        let poses = |s: &SyntheticScene| {
            s.images
                .iter()
                .map(|i| i.cam_from_world)
                .collect::<Vec<_>>()
        };
        assert_eq!(poses(&a), poses(&b));
    }
}

#[test]
fn every_layout_gives_a_usable_scene() {
    for config in all_layouts() {
        let scene = generate(config.clone());
        assert_eq!(scene.images.len(), config.num_cameras);
        for image in &scene.images {
            assert!(
                image.keypoints.len() >= config.num_points / 5,
                "{config:?}: image {} sees {} points",
                image.id,
                image.keypoints.len()
            );
        }
        assert!(
            scene.truth.num_points3d() >= config.num_points / 2,
            "{config:?}: {} points in the truth",
            scene.truth.num_points3d()
        );
    }
}

fn n_last(scene: &SyntheticScene) -> usize {
    scene.images.len() - 1
}

#[test]
fn sweeps_see_part_of_the_scene_and_forward_motion_leaves_points_behind() {
    // The ends of a line see the facade partly.
    let line = generate(SceneConfig {
        layout: CameraLayout::Line,
        ..SceneConfig::default()
    });
    let n = line.points.len();
    assert!(line.images[0].keypoints.len() < n && line.images[n_last(&line)].keypoints.len() < n);
    // Driving in, the last camera has points behind it and sees only part of what is ahead.
    let forward = generate(SceneConfig {
        layout: CameraLayout::ForwardMotion,
        ..SceneConfig::default()
    });
    let last = &forward.images[n_last(&forward)];
    let behind = forward
        .points
        .iter()
        .filter(|p| last.cam_from_world.apply(p).z <= 0.0)
        .count();
    assert!(behind > 0);
    assert!(last.keypoints.len() < n - behind);
}

#[test]
fn observations_are_in_front_and_inside_the_image() {
    for config in all_layouts() {
        let scene = generate(SceneConfig {
            outlier_fraction: 0.2,
            ..config.clone()
        });
        for image in &scene.images {
            let camera = scene.camera_of(image).expect("camera of image");
            for kp in &image.keypoints {
                let point = scene.points[kp.point3d_id.0 as usize];
                let in_cam = image.cam_from_world.apply(&point);
                assert!(in_cam.z > 0.0, "{config:?}");
                assert!(camera.contains(&kp.xy), "{config:?}: {:?}", kp.xy);
                assert!(camera.contains(&kp.xy_true), "{config:?}: {:?}", kp.xy_true);
                let projected = camera.img_from_cam(&in_cam).expect("in front");
                assert!((projected - kp.xy_true).norm() < 1e-9);
            }
        }
    }
}

#[test]
fn every_visible_point_is_observed() {
    // Well inside the image (beyond any noise), every point in front of a camera must be a keypoint.
    for config in all_layouts() {
        let scene = generate(config.clone());
        let margin = 10.0 * config.noise_px;
        for image in &scene.images {
            let camera = scene.camera_of(image).expect("camera of image");
            let seen: HashSet<Point3DId> = image.keypoints.iter().map(|kp| kp.point3d_id).collect();
            for (i, point) in scene.points.iter().enumerate() {
                let in_cam = image.cam_from_world.apply(point);
                let Some(xy) = camera.img_from_cam(&in_cam) else {
                    continue;
                };
                let inside = xy.x >= margin
                    && xy.y >= margin
                    && xy.x < config.width as f64 - margin
                    && xy.y < config.height as f64 - margin;
                if in_cam.z > 0.0 && inside {
                    assert!(
                        seen.contains(&Point3DId(i as u64)),
                        "{config:?}: image {} misses point {i}",
                        image.id
                    );
                }
            }
        }
    }
}

#[test]
fn noise_matches_its_standard_deviation() {
    for noise_px in [0.3, 1.0, 2.5] {
        let scene = generate(SceneConfig {
            num_points: 500,
            noise_px,
            seed: 5,
            ..SceneConfig::default()
        });
        // Measured against the truth reconstruction's own projections, not the stored true pixels, so
        // that the poses, points and keypoints of the model are checked to agree as well.
        let truth = &scene.truth;
        let (mut sum_sq, mut sum, mut n) = (0.0, Vector2::zeros(), 0usize);
        for (_, point) in truth.points3d() {
            for el in point.track() {
                let image = truth.image(el.image_id).expect("image");
                let camera = truth.camera(image.camera_id()).expect("camera");
                let xy = image.point2d(el.point2d_idx).expect("keypoint").xy;
                let residual = xy
                    - camera
                        .img_from_cam(&image.cam_from_world.apply(&point.xyz))
                        .expect("visible");
                sum_sq += residual.norm_squared();
                sum += residual;
                n += 1;
            }
        }
        assert!(n > 2000, "{n} observations");
        let rms_per_coordinate = (sum_sq / (2 * n) as f64).sqrt();
        assert!(
            (rms_per_coordinate / noise_px - 1.0).abs() < 0.1,
            "noise {noise_px}: rms {rms_per_coordinate}"
        );
        assert!(
            (sum / n as f64).norm() < 0.1 * noise_px,
            "bias {:?}",
            sum / n as f64
        );
    }
}

#[test]
fn noise_free_observations_are_exact() {
    let scene = generate(SceneConfig {
        noise_px: 0.0,
        ..SceneConfig::default()
    });
    for kp in scene.images.iter().flat_map(|i| &i.keypoints) {
        assert_eq!(kp.xy, kp.xy_true);
    }
}

#[test]
fn outlier_fraction_is_honoured() {
    for outlier_fraction in [0.0, 0.05, 0.25, 1.0] {
        let config = SceneConfig {
            outlier_fraction,
            seed: 9,
            ..SceneConfig::default()
        };
        let scene = generate(config.clone());
        let total = scene.num_observations();
        let expected = (outlier_fraction * total as f64).round() as usize;
        assert_eq!(scene.num_outliers(), expected);
        for kp in scene.images.iter().flat_map(|i| &i.keypoints) {
            if kp.is_outlier {
                assert!((kp.xy - kp.xy_true).norm() >= config.outlier_min_error_px);
            } else {
                assert!((kp.xy - kp.xy_true).norm() < 6.0 * config.noise_px);
            }
        }
    }
}

#[test]
fn outliers_are_in_tracks_only_when_asked() {
    let scene = generate(SceneConfig {
        outlier_fraction: 0.2,
        seed: 2,
        ..SceneConfig::default()
    });
    let outlier = |el: &TrackElement| {
        scene.image(el.image_id).expect("image").keypoints[el.point2d_idx as usize].is_outlier
    };
    let clean = &scene.truth;
    assert!(
        clean
            .points3d()
            .all(|(_, p)| !p.track().iter().any(outlier))
    );
    let dirty = scene.reconstruction(true).expect("reconstruction");
    let outliers_in_tracks = dirty
        .points3d()
        .flat_map(|(_, p)| p.track().iter())
        .filter(|el| outlier(el))
        .count();
    assert!(
        outliers_in_tracks > scene.num_outliers() * 9 / 10,
        "{outliers_in_tracks}"
    );
    // Outliers only make points' tracks longer, and the errors show them.
    assert!(dirty.num_points3d() >= clean.num_points3d());
    let mean_error = |rec: &cairn_scene::Reconstruction| {
        rec.points3d().map(|(_, p)| p.error).sum::<f64>() / rec.num_points3d() as f64
    };
    assert!(mean_error(clean) < 1.0, "{}", mean_error(clean));
    assert!(mean_error(&dirty) > 10.0, "{}", mean_error(&dirty));
}

#[test]
fn truth_holds_the_true_points_with_consistent_tracks() {
    let scene = generate(SceneConfig {
        seed: 4,
        ..SceneConfig::default()
    });
    let truth = &scene.truth;
    assert_eq!(truth.num_reg_images(), scene.images.len());
    assert!(truth.num_points3d() > 0);
    for (id, point) in truth.points3d() {
        assert_eq!(point.xyz, scene.points[id.0 as usize]);
        assert!(point.track().len() >= 2);
        for el in point.track() {
            let kp = scene.image(el.image_id).expect("image").keypoints[el.point2d_idx as usize];
            assert_eq!(kp.point3d_id, id);
            assert_eq!(
                truth
                    .image(el.image_id)
                    .and_then(|i| i.point2d(el.point2d_idx))
                    .map(|p| p.xy),
                Some(kp.xy)
            );
        }
    }
    // Every point seen by two inlier keypoints is in the truth.
    let mut views: HashMap<Point3DId, usize> = HashMap::new();
    for kp in scene.images.iter().flat_map(|i| &i.keypoints) {
        *views.entry(kp.point3d_id).or_default() += 1;
    }
    let expected = views.values().filter(|&&n| n >= 2).count();
    assert_eq!(truth.num_points3d(), expected);
    for image in truth.images() {
        let synthetic = scene.image(image.id()).expect("image");
        assert_eq!(image.points2d().len(), synthetic.keypoints.len());
        assert_eq!(image.cam_from_world, synthetic.cam_from_world);
        assert_eq!(image.name, synthetic.name);
    }
}

#[test]
fn correspondences_link_keypoints_of_one_point() {
    let scene = generate(SceneConfig {
        outlier_fraction: 0.1,
        seed: 6,
        ..SceneConfig::default()
    });
    let matches = scene.correspondences();
    let mut views: HashMap<Point3DId, usize> = HashMap::new();
    for kp in scene.images.iter().flat_map(|i| &i.keypoints) {
        *views.entry(kp.point3d_id).or_default() += 1;
    }
    let expected: usize = views.values().map(|&n| n * (n - 1) / 2).sum();
    assert_eq!(matches.len(), expected);
    assert!(matches.windows(2).all(|w| w[0] < w[1]));
    for m in &matches {
        assert!(m.image_a < m.image_b);
        let a = scene.image(m.image_a).expect("image a").keypoints[m.point2d_idx_a as usize];
        let b = scene.image(m.image_b).expect("image b").keypoints[m.point2d_idx_b as usize];
        assert_eq!(a.point3d_id, m.point3d_id);
        assert_eq!(b.point3d_id, m.point3d_id);
        assert_eq!(m.is_outlier, a.is_outlier || b.is_outlier);
    }
    assert!(matches.iter().any(|m| m.is_outlier) && matches.iter().any(|m| !m.is_outlier));
    let by_pair = scene.correspondences_by_pair();
    assert_eq!(by_pair.values().map(Vec::len).sum::<usize>(), matches.len());
    assert!(
        by_pair
            .iter()
            .all(|(&(a, b), ms)| ms.iter().all(|m| (m.image_a, m.image_b) == (a, b)))
    );
}

#[test]
fn keypoint_order_is_shuffled() {
    let scene = generate(SceneConfig::default());
    let image = &scene.images[0];
    let ids: Vec<u64> = image.keypoints.iter().map(|kp| kp.point3d_id.0).collect();
    assert!(
        ids.windows(2).any(|w| w[0] > w[1]),
        "keypoints in point order"
    );
}

#[test]
fn unposed_model_is_the_mappers_input() {
    let scene = generate(SceneConfig::default());
    let input = scene.unposed().expect("unposed");
    assert_eq!(input.num_images(), scene.images.len());
    assert_eq!(input.num_reg_images(), 0);
    assert_eq!(input.num_points3d(), 0);
    for image in input.images() {
        let synthetic = scene.image(image.id()).expect("image");
        let xy: Vec<_> = image.points2d().iter().map(|p| p.xy).collect();
        let want: Vec<_> = synthetic.keypoints.iter().map(|kp| kp.xy).collect();
        assert_eq!(xy, want);
        assert!(image.points2d().iter().all(|p| p.point3d_id.is_none()));
    }
}

#[test]
fn every_camera_model_works() {
    for model in CameraModel::ALL {
        // A mild lens of each kind (a fisheye's k's are small corrections to the equidistant model).
        let distortion = match model {
            CameraModel::SimplePinhole | CameraModel::Pinhole => vec![],
            CameraModel::SimpleRadial => vec![-0.08],
            CameraModel::Radial => vec![-0.08, 0.02],
            CameraModel::OpenCv => vec![-0.08, 0.02, 0.001, -0.002],
            CameraModel::OpenCvFisheye => vec![0.02, -0.01, 0.002, -0.001],
            CameraModel::FullOpenCv => vec![-0.08, 0.02, 0.001, -0.002, 0.003, 0.01, 0.0, 0.0],
        };
        for distortion in [None, Some(distortion)] {
            let config = SceneConfig {
                camera_model: model,
                distortion: distortion.clone(),
                noise_px: 0.0,
                layout: CameraLayout::Random,
                ..SceneConfig::default()
            };
            let scene = generate(config.clone());
            let camera = &scene.cameras[0];
            assert_eq!(camera.model, model);
            assert_eq!(camera.params, config.camera_params());
            assert!(
                scene.truth.num_points3d() > config.num_points / 2,
                "{model}: {}",
                scene.truth.num_points3d()
            );
            for image in &scene.images {
                for kp in &image.keypoints {
                    let in_cam = image
                        .cam_from_world
                        .apply(&scene.points[kp.point3d_id.0 as usize]);
                    let xy = camera.img_from_cam(&in_cam).expect("visible");
                    assert!((xy - kp.xy).norm() < 1e-9, "{model}");
                    let ray = camera.cam_from_img(&kp.xy).expect("invertible");
                    assert!((ray - in_cam.xy() / in_cam.z).norm() < 1e-6, "{model}");
                }
            }
        }
    }
}

#[test]
fn one_camera_per_image_when_not_shared() {
    let scene = generate(SceneConfig {
        shared_camera: false,
        ..SceneConfig::default()
    });
    assert_eq!(scene.cameras.len(), scene.images.len());
    assert_eq!(scene.truth.num_cameras(), scene.images.len());
    let distinct: HashSet<_> = scene.images.iter().map(|i| i.camera_id).collect();
    assert_eq!(distinct.len(), scene.images.len());
}

#[test]
fn planar_points_are_coplanar_and_face_the_cameras() {
    for layout in LAYOUTS {
        let scene = generate(SceneConfig {
            layout,
            points: PointLayout::Plane,
            seed: 8,
            ..SceneConfig::default()
        });
        let n = scene.points.len() as f64;
        let mean = scene.points.iter().sum::<Vector3<f64>>() / n;
        let cov = scene
            .points
            .iter()
            .map(|p| (p - mean) * (p - mean).transpose())
            .sum::<nalgebra::Matrix3<f64>>()
            / n;
        let eigen = cov.symmetric_eigen();
        let (i_min, smallest) = eigen
            .eigenvalues
            .iter()
            .copied()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("three eigenvalues");
        assert!(smallest.abs() < 1e-20, "{layout:?}: {smallest}");
        assert!(
            eigen.eigenvalues.max() > 0.1,
            "{layout:?}: a square, not a line"
        );
        let normal = eigen.eigenvectors.column(i_min).into_owned();
        for image in &scene.images {
            let cos = normal.dot(&image.cam_from_world.viewing_direction()).abs();
            assert!(
                cos > 0.3,
                "{layout:?}: image {} sees the plane at a grazing angle",
                image.id
            );
        }
    }
}

#[test]
fn invalid_configs_are_refused() {
    let result = SyntheticScene::generate(&SceneConfig {
        outlier_fraction: -0.1,
        ..SceneConfig::default()
    });
    assert!(matches!(
        result,
        Err(TestkitError::InvalidConfig {
            field: "outlier_fraction",
            ..
        })
    ));
}
