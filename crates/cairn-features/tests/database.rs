//! The COLMAP database: Cairn's round trip, a database COLMAP 4.2.1 wrote, and refusal of other files.

use std::path::Path;

use cairn_features::database::{Database, TwoViewConfig, TwoViewGeometry, pair_id};

fn fixture() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/colmap-4.2.1-templeR0001-0002.db")
}

#[test]
fn round_trip_keeps_every_record_and_orients_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("db.db");
    let kp1: Vec<[f32; 6]> = (0..10)
        .map(|i| [i as f32 + 0.5, 2.0 * i as f32, 1.5, -0.1, 0.1, 1.5])
        .collect();
    let desc1: Vec<u8> = (0..10 * 128).map(|i| (i % 251) as u8).collect();
    let matches = vec![[0u32, 3u32], [4, 1], [9, 9]];
    let tvg = TwoViewGeometry {
        inlier_matches: vec![[0, 3], [9, 9]],
        config: TwoViewConfig::Calibrated,
        f: Some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]),
        e: None,
        h: Some([2.0, 0.0, 1.0, 0.0, 2.0, 3.0, 0.0, 0.0, 1.0]),
        qvec: Some([1.0, 0.0, 0.0, 0.0]),
        tvec: Some([0.0, 0.0, 1.0]),
    };
    {
        let mut db = Database::open(&path).unwrap();
        db.transaction(|db| {
            let cam = db.add_camera(2, 640, 480, &[768.0, 320.0, 240.0, 0.0], false)?;
            let a = db.add_image("a.png", cam)?;
            let b = db.add_image("b.png", cam)?;
            assert_eq!((a, b), (1, 2));
            db.write_keypoints(a, &kp1)?;
            db.write_descriptors(a, &desc1)?;
            // Written from the larger id's side: stored swapped, read back either way.
            db.write_matches(b, a, &matches)?;
            db.write_two_view_geometry(a, b, &tvg)?;
            Ok(())
        })
        .unwrap();
    }
    let db = Database::open(&path).unwrap();
    let cams = db.cameras().unwrap();
    assert_eq!(cams.len(), 1);
    assert_eq!(cams[0].params, vec![768.0, 320.0, 240.0, 0.0]);
    assert_eq!(
        (cams[0].width, cams[0].height, cams[0].model),
        (640, 480, 2)
    );
    let ims = db.images().unwrap();
    assert_eq!(
        ims.iter().map(|i| i.name.as_str()).collect::<Vec<_>>(),
        ["a.png", "b.png"]
    );
    assert_eq!(db.read_keypoints(1).unwrap(), kp1);
    assert_eq!(db.read_descriptors(1).unwrap(), desc1);
    assert!(db.read_keypoints(2).unwrap().is_empty());
    assert_eq!(db.read_matches(2, 1).unwrap(), matches);
    let flipped: Vec<[u32; 2]> = matches.iter().map(|&[a, b]| [b, a]).collect();
    assert_eq!(db.read_matches(1, 2).unwrap(), flipped);
    assert_eq!(db.match_pairs().unwrap(), vec![(1, 2, 3)]);
    assert_eq!(db.read_two_view_geometry(1, 2).unwrap().unwrap(), tvg);
    assert_eq!(db.two_view_geometry_pairs().unwrap(), vec![(1, 2, 2)]);
}

#[test]
fn reads_a_database_colmap_wrote() {
    let db = Database::open(&fixture()).unwrap();
    let ims = db.images().unwrap();
    assert_eq!(ims.len(), 2);
    assert_eq!(ims[0].name, "templeR0001.png");
    let cams = db.cameras().unwrap();
    assert_eq!(cams[0].params, vec![768.0, 320.0, 240.0, 0.0]);
    // Values printed by pycolmap 4.2.1 / numpy from the same file.
    let k = db.read_keypoints(1).unwrap();
    assert_eq!(k.len(), 201);
    let want = [
        176.05428f32,
        34.45198,
        2.7922757,
        -0.271_135_2,
        0.271_135_2,
        2.7922757,
    ];
    for (a, b) in k[0].iter().zip(want) {
        assert!((a - b).abs() < 1e-4, "{:?}", k[0]);
    }
    let d = db.read_descriptors(1).unwrap();
    assert_eq!(d.len(), 201 * 128);
    assert_eq!(&d[..8], &[73, 11, 0, 0, 0, 0, 12, 75]);
    assert_eq!(d.iter().map(|&v| v as u64).sum::<u64>(), 814765);
    let m = db.read_matches(1, 2).unwrap();
    assert_eq!(m.len(), 93);
    assert_eq!(&m[..3], &[[2, 3], [10, 9], [15, 14]]);
    let g = db.read_two_view_geometry(1, 2).unwrap().unwrap();
    assert_eq!(g.config, TwoViewConfig::Uncalibrated);
    assert_eq!(g.inlier_matches.len(), 91);
    assert!(g.f.is_some() && g.e.is_none());
    assert_eq!(pair_id(1, 2), 2147483649);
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
