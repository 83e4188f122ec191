//! `compare`: zero for the truth in any gauge, the expected errors for disturbed models, and its edge cases.

use cairn_core::{ImageId, Sim3, UnitQuaternion};
use cairn_scene::{Image, Point3D, Reconstruction};
use cairn_testkit::{
    Alignment, CameraLayout, Perturbation, PointLayout, SceneConfig, SyntheticScene, compare,
    perturb, random_sim3, rotation_angle_deg, transform_reconstruction,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const LAYOUTS: [CameraLayout; 4] = [
    CameraLayout::Ring,
    CameraLayout::Line,
    CameraLayout::Random,
    CameraLayout::ForwardMotion,
];

fn scene(layout: CameraLayout, seed: u64) -> SyntheticScene {
    SyntheticScene::generate(&SceneConfig {
        layout,
        seed,
        ..SceneConfig::default()
    })
    .expect("valid config")
}

fn expected_alignment(layout: CameraLayout) -> Alignment {
    match layout {
        CameraLayout::Ring | CameraLayout::Random => Alignment::Centers,
        CameraLayout::Line | CameraLayout::ForwardMotion => Alignment::CentersAndAxes,
    }
}

#[test]
fn truth_against_itself_is_perfect() {
    for layout in LAYOUTS {
        let truth = scene(layout, 1).truth;
        let c = compare(&truth, &truth).expect("comparable");
        assert_eq!((c.num_common, c.num_missing), (10, 0));
        assert_eq!(c.alignment, expected_alignment(layout), "{layout:?}");
        assert!(c.max_rotation_error_deg < 1e-9, "{layout:?}: {c}");
        assert!(c.max_relative_center_error < 1e-9, "{layout:?}: {c}");
        assert!((c.truth_from_estimate.scale - 1.0).abs() < 1e-9);
        assert_eq!(c.images.len(), 10);
    }
}

#[test]
fn truth_in_another_gauge_is_perfect() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for layout in LAYOUTS {
        for points in [PointLayout::Volume, PointLayout::Plane] {
            for _ in 0..5 {
                let truth = SyntheticScene::generate(&SceneConfig {
                    layout,
                    points,
                    ..SceneConfig::default()
                })
                .expect("valid config")
                .truth;
                let sim = random_sim3(&mut rng, 10.0);
                let moved = transform_reconstruction(&truth, &sim);
                let c = compare(&moved, &truth).expect("comparable");
                assert!(c.max_rotation_error_deg < 1e-9, "{layout:?} {sim:?}: {c}");
                assert!(
                    c.max_relative_center_error < 1e-9,
                    "{layout:?} {sim:?}: {c}"
                );
                // The alignment undoes the similarity.
                let undo = c.truth_from_estimate * sim;
                assert!((undo.scale - 1.0).abs() < 1e-9);
                assert!(rotation_angle_deg(&undo.rotation, &UnitQuaternion::identity()) < 1e-9);
                assert!(undo.translation.norm() < 1e-8 * c.scene_size);
                // The points move with the cameras: every projection is unchanged.
                let err = moved.clone().update_reprojection_errors();
                let want = truth.clone().update_reprojection_errors();
                assert!((err - want).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn rotation_perturbation_is_measured_exactly() {
    // Turning each camera about its centre leaves the centres, hence the alignment, alone.
    let truth = scene(CameraLayout::Ring, 2).truth;
    let turned = perturb(
        &truth,
        &Perturbation {
            rotation_deg: 2.0,
            ..Perturbation::default()
        },
        7,
    );
    let c = compare(&turned, &truth).expect("comparable");
    for image in &c.images {
        assert!((image.rotation_error_deg - 2.0).abs() < 1e-9, "{c}");
        assert!(image.relative_center_error < 1e-12, "{c}");
    }
    assert!((c.median_rotation_error_deg - 2.0).abs() < 1e-9);
}

#[test]
fn center_perturbation_shows_but_is_no_larger_than_applied() {
    for layout in [CameraLayout::Ring, CameraLayout::Random] {
        let truth = scene(layout, 3).truth;
        let offset = 0.05;
        let moved = perturb(
            &truth,
            &Perturbation {
                center_offset: offset,
                ..Perturbation::default()
            },
            8,
        );
        let c = compare(&moved, &truth).expect("comparable");
        let applied = offset / c.scene_size;
        // Least squares can only lower the RMS of the offsets, and with ten cameras not by much.
        let rms = (c
            .images
            .iter()
            .map(|i| i.relative_center_error.powi(2))
            .sum::<f64>()
            / c.images.len() as f64)
            .sqrt();
        assert!(
            rms <= applied * (1.0 + 1e-9),
            "{layout:?}: rms {rms} applied {applied}"
        );
        assert!(
            rms > 0.5 * applied,
            "{layout:?}: rms {rms} applied {applied}"
        );
        assert!(c.max_relative_center_error > c.median_relative_center_error);
        // The orientations were not touched; the alignment's rotation is small and shows as such.
        assert!(c.max_rotation_error_deg < 2.0, "{c}");
    }
}

#[test]
fn one_moved_camera_is_singled_out() {
    let truth = scene(CameraLayout::Ring, 4).truth;
    let victim = ImageId(5);
    let mut moved = truth.clone();
    let pose = truth.image(victim).expect("image").cam_from_world;
    let shift = 0.2 * cairn_core::Vector3::new(1.0, -1.0, 0.5).normalize();
    moved.set_pose(
        victim,
        cairn_core::Rigid3::from_center(pose.rotation, &(pose.center() + shift)),
    );
    let c = compare(&moved, &truth).expect("comparable");
    let worst = c
        .images
        .iter()
        .max_by(|a, b| a.center_error.total_cmp(&b.center_error))
        .expect("images");
    assert_eq!(worst.image_id, victim);
    assert!(
        worst.center_error > 0.1 && worst.center_error <= 0.2 + 1e-12,
        "{c}"
    );
    assert!(
        c.median_relative_center_error < 0.25 * worst.relative_center_error,
        "{c}"
    );
}

#[test]
fn missing_images_are_counted() {
    let truth = scene(CameraLayout::Random, 5).truth;
    let mut estimate = transform_reconstruction(
        &truth,
        &Sim3::new(0.5, Default::default(), Default::default()),
    );
    for id in [1, 4, 9] {
        estimate.deregister_image(ImageId(id)).expect("image");
    }
    let c = compare(&estimate, &truth).expect("comparable");
    assert_eq!((c.num_common, c.num_missing), (7, 3));
    assert!(c.images.iter().all(|i| ![1, 4, 9].contains(&i.image_id.0)));
    assert!(
        c.max_rotation_error_deg < 1e-9 && c.max_relative_center_error < 1e-9,
        "{c}"
    );
}

#[test]
fn images_are_matched_by_name_not_id() {
    let truth = scene(CameraLayout::Ring, 6).truth;
    // The same images under other ids, in reverse order, without points.
    let mut images: Vec<Image> = truth
        .images()
        .map(|i| {
            Image::new(
                ImageId(i.id().0 + 100),
                i.name.clone(),
                i.camera_id(),
                i.cam_from_world,
                [],
            )
        })
        .collect();
    images.reverse();
    let renumbered = Reconstruction::from_parts(
        truth.cameras().cloned().collect(),
        images,
        Vec::<(cairn_core::Point3DId, Point3D)>::new(),
    )
    .expect("consistent");
    let c = compare(&renumbered, &truth).expect("comparable");
    assert_eq!(c.num_common, truth.num_images());
    assert!(
        c.max_rotation_error_deg < 1e-9 && c.max_relative_center_error < 1e-9,
        "{c}"
    );
    // Reported under the truth's ids, in the truth's order.
    assert!(
        c.images
            .iter()
            .zip(truth.images())
            .all(|(e, t)| e.image_id == t.id())
    );
}

#[test]
fn too_few_common_images_give_none_and_two_use_the_axes() {
    let truth = scene(CameraLayout::Ring, 7).truth;
    let mut estimate = truth.clone();
    for id in 3..=10 {
        estimate.deregister_image(ImageId(id)).expect("image");
    }
    let two = compare(
        &transform_reconstruction(
            &estimate,
            &Sim3::new(3.0, Default::default(), Default::default()),
        ),
        &truth,
    )
    .expect("two images fix a similarity with their axes");
    assert_eq!(two.alignment, Alignment::CentersAndAxes);
    assert!(
        two.max_rotation_error_deg < 1e-9 && two.max_relative_center_error < 1e-9,
        "{two}"
    );
    estimate.deregister_image(ImageId(2)).expect("image");
    assert!(compare(&estimate, &truth).is_none());
    assert!(compare(&Reconstruction::new(), &truth).is_none());
}

#[test]
fn nearly_collinear_estimates_are_aligned_by_their_axes_too() {
    // A slightly noisy estimate of a nearly straight line of cameras (as measured ground truth is): the
    // centres alone would fix the rotation about the line by the noise, turning every camera by an
    // arbitrary angle.
    for layout in [CameraLayout::Line, CameraLayout::ForwardMotion] {
        let straight = scene(layout, 9).truth;
        let truth = perturb(
            &straight,
            &Perturbation {
                center_offset: 1e-5,
                ..Perturbation::default()
            },
            12,
        );
        let noisy = perturb(
            &truth,
            &Perturbation {
                center_offset: 1e-4,
                ..Perturbation::default()
            },
            10,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let estimate = transform_reconstruction(&noisy, &random_sim3(&mut rng, 5.0));
        let c = compare(&estimate, &truth).expect("comparable");
        assert_eq!(c.alignment, Alignment::CentersAndAxes);
        assert!(c.max_rotation_error_deg < 0.01, "{layout:?}: {c}");
        assert!(c.max_relative_center_error < 1e-3, "{layout:?}: {c}");
    }
}
