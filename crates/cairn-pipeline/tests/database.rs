//! The COLMAP database: Cairn's round trip, a database COLMAP 4.2.1 wrote, and refusal of other files.

use std::path::Path;

use cairn_core::{Camera, CameraId, CameraModel, ImageId, Rigid3};
use cairn_features::FeatureKeypoint;
use cairn_geometry::TwoViewConfiguration;
use cairn_pipeline::Database;
use cairn_pipeline::database::{PairRow, pair_id};
use cairn_sfm::{InlierCounts, PairGeometry};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

fn fixture() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/colmap-4.2.1-templeR0001-0002.db")
}

#[test]
fn round_trip_keeps_every_record_and_orients_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("db.db");
    let kp1: Vec<FeatureKeypoint> = (0..10)
        .map(|i| FeatureKeypoint {
            x: i as f32 + 0.5,
            y: 2.0 * i as f32,
            a11: 1.5,
            a12: -0.1,
            a21: 0.1,
            a22: 1.5,
        })
        .collect();
    let desc1: Vec<u8> = (0..10 * 128).map(|i| (i % 251) as u8).collect();
    let matches = vec![(0u32, 3u32), (4, 1), (9, 9)];
    let pose = Rigid3::new(
        UnitQuaternion::from_euler_angles(0.1, -0.2, 0.05),
        Vector3::new(0.6, 0.0, 0.8),
    );
    let g = PairGeometry {
        configuration: TwoViewConfiguration::Calibrated,
        inlier_matches: vec![(0, 3), (9, 9)],
        f: Some(Matrix3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0)),
        e: None,
        h: Some(Matrix3::new(2.0, 0.0, 1.0, 0.0, 2.0, 3.0, 0.0, 0.0, 1.0)),
        cam2_from_cam1: Some(pose),
        median_tri_angle_deg: Some(4.5),
        inlier_counts: Some(InlierCounts { e: 2, f: 2, h: 1 }),
    };
    let camera = Camera::new(
        CameraId(7),
        CameraModel::SimpleRadial,
        640,
        480,
        vec![768.0, 320.0, 240.0, 0.0],
    )
    .unwrap();
    let (a, b) = {
        let mut db = Database::open(&path).unwrap();
        db.transaction(|db| {
            let cam = db.add_camera(&camera, false)?;
            let a = db.add_image("a.png", cam)?;
            let b = db.add_image("b.png", cam)?;
            db.write_keypoints(a, &kp1)?;
            db.write_descriptors(a, &desc1)?;
            // Written from the larger id's side: stored swapped, read back either way.
            let flipped: Vec<(u32, u32)> = matches.iter().map(|&(x, y)| (y, x)).collect();
            db.write_matches(b, a, &flipped)?;
            db.write_two_view_geometry(a, b, &g)?;
            Ok((a, b))
        })
        .unwrap()
    };
    assert_eq!((a, b), (ImageId(1), ImageId(2)));
    let db = Database::open(&path).unwrap();
    let cams = db.cameras().unwrap();
    assert_eq!(cams.len(), 1);
    assert_eq!(cams[0].camera.params, camera.params);
    assert_eq!(
        cams[0].camera.id,
        CameraId(1),
        "the database chooses the id"
    );
    assert_eq!(
        (
            cams[0].camera.width,
            cams[0].camera.height,
            cams[0].camera.model
        ),
        (640, 480, CameraModel::SimpleRadial)
    );
    assert!(!cams[0].prior_focal_length);
    let ims = db.images().unwrap();
    assert_eq!(
        ims.iter().map(|i| i.name.as_str()).collect::<Vec<_>>(),
        ["a.png", "b.png"]
    );
    assert_eq!(db.read_keypoints(a).unwrap(), kp1);
    assert_eq!(db.read_descriptors(a).unwrap(), desc1);
    assert!(db.read_keypoints(b).unwrap().is_empty());
    assert_eq!(db.read_matches(a, b).unwrap(), matches);
    let flipped: Vec<(u32, u32)> = matches.iter().map(|&(x, y)| (y, x)).collect();
    assert_eq!(db.read_matches(b, a).unwrap(), flipped);
    let row = |n| PairRow {
        image_a: a,
        image_b: b,
        num_matches: n,
    };
    assert_eq!(db.match_pairs().unwrap(), vec![row(3)]);
    assert_eq!(db.read_two_view_geometry(a, b).unwrap().unwrap(), g);
    assert_eq!(db.two_view_geometry_pairs().unwrap(), vec![row(2)]);

    // Read from b's side: matches swapped, F and E transposed, H and the pose inverted.
    let back = db.read_two_view_geometry(b, a).unwrap().unwrap();
    assert_eq!(back.inlier_matches, vec![(3, 0), (9, 9)]);
    assert_eq!(back.f, g.f.map(|f| f.transpose()));
    let h = back.h.unwrap() * g.h.unwrap();
    assert!((h - Matrix3::identity()).norm() < 1e-12);
    let p = back.cam2_from_cam1.unwrap();
    let id = cairn_core::Rigid3::new(
        p.rotation * pose.rotation,
        p.rotation * pose.translation + p.translation,
    );
    assert!(id.translation.norm() < 1e-12 && id.rotation.angle() < 1e-12);
}

#[test]
fn reads_a_database_colmap_wrote() {
    let db = Database::open(&fixture()).unwrap();
    let ims = db.images().unwrap();
    assert_eq!(ims.len(), 2);
    assert_eq!(ims[0].name, "templeR0001.png");
    let cams = db.cameras().unwrap();
    assert_eq!(cams[0].camera.params, vec![768.0, 320.0, 240.0, 0.0]);
    // Values printed by pycolmap 4.2.1 / numpy from the same file.
    let (a, b) = (ImageId(1), ImageId(2));
    let k = db.read_keypoints(a).unwrap();
    assert_eq!(k.len(), 201);
    let want = [
        176.05428f32,
        34.45198,
        2.7922757,
        -0.271_135_2,
        0.271_135_2,
        2.7922757,
    ];
    let k0 = [k[0].x, k[0].y, k[0].a11, k[0].a12, k[0].a21, k[0].a22];
    for (got, want) in k0.iter().zip(want) {
        assert!((got - want).abs() < 1e-4, "{:?}", k[0]);
    }
    let d = db.read_descriptors(a).unwrap();
    assert_eq!(d.len(), 201 * 128);
    assert_eq!(&d[..8], &[73, 11, 0, 0, 0, 0, 12, 75]);
    assert_eq!(d.iter().map(|&v| v as u64).sum::<u64>(), 814765);
    let m = db.read_matches(a, b).unwrap();
    assert_eq!(m.len(), 93);
    assert_eq!(&m[..3], &[(2, 3), (10, 9), (15, 14)]);
    let g = db.read_two_view_geometry(a, b).unwrap().unwrap();
    assert_eq!(g.configuration, TwoViewConfiguration::Uncalibrated);
    assert_eq!(g.inlier_matches.len(), 91);
    assert!(g.f.is_some() && g.e.is_none());
    // COLMAP stores no inlier counts or angle: the mapper derives what it needs.
    assert_eq!((g.inlier_counts, g.median_tri_angle_deg), (None, None));
    assert_eq!(pair_id(a, b), 2147483649);
}

#[test]
fn other_files_are_refused_and_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.db");
    std::fs::write(&text, b"these are my notes, not a database\n").unwrap();
    let err = Database::open(&text).unwrap_err().to_string();
    assert!(
        err.contains("notes.db") && err.contains("not a COLMAP database"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&text).unwrap(),
        b"these are my notes, not a database\n"
    );

    // An SQLite database of something else.
    let other = dir.path().join("other.db");
    {
        let c = rusqlite::Connection::open(&other).unwrap();
        c.execute_batch("CREATE TABLE recipes (name TEXT); INSERT INTO recipes VALUES ('bread');")
            .unwrap();
    }
    let before = std::fs::read(&other).unwrap();
    let err = Database::open(&other).unwrap_err().to_string();
    assert!(
        err.contains("other.db") && err.contains("table cameras is missing"),
        "{err}"
    );
    assert_eq!(std::fs::read(&other).unwrap(), before);
}

#[test]
fn verification_names_the_database_of_matches_beyond_the_keypoints() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("corrupt.db");
    let mut db = Database::open(&path).unwrap();
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        64,
        48,
        vec![50.0, 50.0, 32.0, 24.0],
    )
    .unwrap();
    let kp: Vec<FeatureKeypoint> = (0..20)
        .map(|i| FeatureKeypoint::at(i as f32, 2.0 * i as f32))
        .collect();
    let (a, b) = db
        .transaction(|db| {
            let cam = db.add_camera(&camera, true)?;
            let (a, b) = (db.add_image("a.png", cam)?, db.add_image("b.png", cam)?);
            db.write_keypoints(a, &kp)?;
            db.write_keypoints(b, &kp)?;
            let mut m: Vec<(u32, u32)> = (0..20).map(|i| (i, i)).collect();
            m.push((3, 99));
            db.write_matches(a, b, &m)?;
            Ok((a, b))
        })
        .unwrap();
    let e =
        cairn_pipeline::verify_database(&mut db, &Default::default(), 0, &cairn_core::NoProgress)
            .unwrap_err()
            .to_string();
    assert!(e.contains("corrupt.db") && e.contains("99"), "{e}");
    assert!(
        db.read_two_view_geometry(a, b).unwrap().is_none(),
        "nothing written"
    );
}
