//! Tracks and keypoints stay consistent through every edit, and refused edits change nothing.

use cairn_core::{Camera, CameraId, CameraModel, ImageId, Point3DId, Rigid3, Vector2, Vector3};
use cairn_scene::{Image, ModelStats, Point2D, Point3D, Reconstruction, SceneError, TrackElement};

fn model() -> Reconstruction {
    let mut rec = Reconstruction::new();
    let cam = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        640,
        480,
        vec![500.0, 500.0, 320.0, 240.0],
    )
    .unwrap();
    rec.add_camera(cam).unwrap();
    for i in 1..=3 {
        let kps = (0..4).map(|k| Vector2::new(10.0 * k as f64, 5.0 * i as f64));
        rec.add_image(Image::new(
            ImageId(i),
            format!("{i}.png"),
            CameraId(1),
            Rigid3::identity(),
            kps,
        ))
        .unwrap();
    }
    rec
}

fn el(i: u32, k: u32) -> TrackElement {
    TrackElement::new(ImageId(i), k)
}

/// Every track element names a keypoint that names it back, and vice versa.
fn assert_consistent(rec: &Reconstruction) {
    let mut named = 0;
    for image in rec.images() {
        for (k, p) in image.points2d().iter().enumerate() {
            if let Some(pid) = p.point3d_id {
                named += 1;
                let point = rec.point3d(pid).expect("named point exists");
                assert!(point.track().contains(&el(image.id().0, k as u32)));
            }
        }
    }
    for (pid, point) in rec.points3d() {
        for e in point.track() {
            let p2d = rec
                .image(e.image_id)
                .unwrap()
                .point2d(e.point2d_idx)
                .unwrap();
            assert_eq!(p2d.point3d_id, Some(pid));
        }
    }
    assert_eq!(named, rec.num_observations());
}

#[test]
fn add_remove_merge_delete() {
    let mut rec = model();
    let a = rec
        .add_point3d(
            Vector3::new(0.0, 0.0, 5.0),
            [10, 20, 30],
            vec![el(1, 0), el(2, 0)],
        )
        .unwrap();
    let b = rec
        .add_point3d(
            Vector3::new(1.0, 0.0, 5.0),
            [30, 20, 10],
            vec![el(3, 1), el(2, 1)],
        )
        .unwrap();
    assert_ne!(a, b);
    assert_consistent(&rec);

    // A taken keypoint is refused and nothing changes.
    let before = rec.clone();
    assert!(matches!(
        rec.add_observation(b, el(1, 0)),
        Err(SceneError::Point2DTaken { .. })
    ));
    assert!(matches!(
        rec.add_point3d(Vector3::zeros(), [0; 3], vec![el(3, 2), el(2, 0)]),
        Err(SceneError::Point2DTaken { .. })
    ));
    assert!(matches!(
        rec.add_point3d(Vector3::zeros(), [0; 3], vec![el(3, 2), el(3, 2)]),
        Err(SceneError::DuplicateTrackElement { .. })
    ));
    assert!(matches!(
        rec.add_point3d(Vector3::zeros(), [0; 3], vec![el(3, 9)]),
        Err(SceneError::MissingPoint2D { .. })
    ));
    assert!(matches!(
        rec.add_point3d(Vector3::zeros(), [0; 3], vec![el(7, 0)]),
        Err(SceneError::MissingImage(_))
    ));
    assert!(matches!(
        rec.add_point3d(Vector3::new(f64::NAN, 0.0, 0.0), [0; 3], vec![el(3, 2)]),
        Err(SceneError::NonFinite { .. })
    ));
    assert_eq!(rec, before);

    rec.add_observation(a, el(3, 0)).unwrap();
    assert_eq!(rec.point3d(a).unwrap().track().len(), 3);
    assert_consistent(&rec);

    // Removing from a track of three keeps the point; from a track of two deletes it.
    assert!(!rec.remove_observation(ImageId(3), 0).unwrap());
    assert_consistent(&rec);
    assert!(matches!(
        rec.remove_observation(ImageId(3), 0),
        Err(SceneError::Point2DFree { .. })
    ));

    let merged = rec.merge_points3d(a, b).unwrap();
    assert_consistent(&rec);
    let m = rec.point3d(merged).unwrap();
    assert_eq!(m.track().len(), 4);
    assert!((m.xyz - Vector3::new(0.5, 0.0, 5.0)).norm() < 1e-12);
    assert_eq!(m.color, [20, 20, 20]);
    assert!(rec.point3d(a).is_none() && rec.point3d(b).is_none());

    rec.delete_point3d(merged).unwrap();
    assert_eq!(rec.num_points3d(), 0);
    assert_consistent(&rec);
    assert_eq!(rec.images().map(Image::num_points3d).sum::<usize>(), 0);
}

#[test]
fn remove_from_two_deletes_point() {
    let mut rec = model();
    let a = rec
        .add_point3d(
            Vector3::new(0.0, 0.0, 5.0),
            [0; 3],
            vec![el(1, 0), el(2, 0)],
        )
        .unwrap();
    assert!(rec.remove_observation(ImageId(1), 0).unwrap());
    assert!(rec.point3d(a).is_none());
    assert_consistent(&rec);
}

#[test]
fn deregistering_removes_observations() {
    let mut rec = model();
    rec.add_point3d(
        Vector3::new(0.0, 0.0, 5.0),
        [0; 3],
        vec![el(1, 0), el(2, 0), el(3, 0)],
    )
    .unwrap();
    rec.add_point3d(
        Vector3::new(0.0, 1.0, 5.0),
        [0; 3],
        vec![el(1, 1), el(2, 1)],
    )
    .unwrap();
    rec.deregister_image(ImageId(2)).unwrap();
    assert_consistent(&rec);
    assert_eq!(rec.num_points3d(), 1);
    assert_eq!(rec.num_observations(), 2);
    let stats = ModelStats::of(&rec);
    assert_eq!((stats.images, stats.registered_images), (3, 2));
    assert!((stats.mean_observations_per_image - 1.0).abs() < 1e-12);
}

#[test]
fn from_parts_checks_both_directions() {
    let cam = Camera::new(
        CameraId(1),
        CameraModel::SimplePinhole,
        100,
        100,
        vec![100.0, 50.0, 50.0],
    )
    .unwrap();
    let p2d = |pid: Option<u64>| Point2D {
        xy: Vector2::new(1.0, 1.0),
        point3d_id: pid.map(Point3DId),
    };
    let image = |id: u32, pts: Vec<Point2D>| {
        Image::with_points2d(ImageId(id), "x", CameraId(1), Rigid3::identity(), pts)
    };
    let point =
        |track: Vec<TrackElement>| Point3D::new(Vector3::new(0.0, 0.0, 1.0), [0; 3], 0.5, track);

    let good = Reconstruction::from_parts(
        vec![cam.clone()],
        vec![
            image(1, vec![p2d(Some(7)), p2d(None)]),
            image(2, vec![p2d(Some(7))]),
        ],
        vec![(Point3DId(7), point(vec![el(1, 0), el(2, 0)]))],
    )
    .unwrap();
    assert_consistent(&good);
    // New points take ids above the largest read.
    let mut good = good;
    let id = good
        .add_point3d(Vector3::zeros(), [0; 3], vec![el(1, 1)])
        .unwrap();
    assert_eq!(id, Point3DId(8));

    // A track naming a missing image.
    let err = Reconstruction::from_parts(
        vec![cam.clone()],
        vec![image(1, vec![p2d(Some(7))])],
        vec![(Point3DId(7), point(vec![el(1, 0), el(5, 0)]))],
    )
    .unwrap_err();
    assert_eq!(err, SceneError::MissingImage(ImageId(5)));

    // A keypoint naming a point whose track does not hold it.
    let err = Reconstruction::from_parts(
        vec![cam.clone()],
        vec![image(1, vec![p2d(Some(7)), p2d(Some(7))])],
        vec![(Point3DId(7), point(vec![el(1, 0)]))],
    )
    .unwrap_err();
    assert!(matches!(
        err,
        SceneError::InconsistentObservation { point2d_idx: 1, .. }
    ));

    // An image with a missing camera.
    let err = Reconstruction::from_parts(vec![], vec![image(1, vec![])], vec![]).unwrap_err();
    assert_eq!(err, SceneError::MissingCamera(CameraId(1)));
}

#[test]
fn reprojection_errors_and_stats() {
    let mut rec = model();
    let cam_from_world = Rigid3::identity();
    rec.set_pose(ImageId(1), cam_from_world).unwrap();
    let xyz = Vector3::new(0.2, -0.1, 4.0);
    let px = rec.camera(CameraId(1)).unwrap().img_from_cam(&xyz).unwrap();
    // Put image 1's keypoint 2 exactly on the projection and image 2's 3 px off.
    let mut parts_images: Vec<Image> = rec.images().cloned().collect();
    let shift = |img: &Image, idx: usize, xy: Vector2<f64>| {
        let mut pts = img.points2d().to_vec();
        pts[idx].xy = xy;
        Image::new(
            img.id(),
            img.name.clone(),
            img.camera_id(),
            img.cam_from_world,
            pts.iter().map(|p| p.xy),
        )
    };
    parts_images[0] = shift(&parts_images[0], 2, px);
    parts_images[1] = shift(&parts_images[1], 2, px + Vector2::new(3.0, 0.0));
    let mut rec2 = Reconstruction::new();
    rec2.add_camera(rec.camera(CameraId(1)).unwrap().clone())
        .unwrap();
    for img in parts_images {
        rec2.add_image(img).unwrap();
    }
    let pid = rec2
        .add_point3d(xyz, [1, 2, 3], vec![el(1, 2), el(2, 2)])
        .unwrap();
    let mean = rec2.update_reprojection_errors();
    assert!((mean - 1.5).abs() < 1e-9);
    assert!((rec2.point3d(pid).unwrap().error - 1.5).abs() < 1e-9);
    let stats = ModelStats::of(&rec2);
    assert_eq!(stats.points, 1);
    assert_eq!(stats.observations, 2);
    assert!((stats.mean_track_length - 2.0).abs() < 1e-12);
    assert!((stats.mean_reprojection_error_px - 1.5).abs() < 1e-9);
}
