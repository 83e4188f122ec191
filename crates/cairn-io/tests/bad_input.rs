//! Bad input gets an error that names the file and the line or byte, and loses nothing.

use std::path::{Path, PathBuf};

use cairn_core::rotation::quat_from_angle_axis;
use cairn_core::{Camera, CameraId, CameraModel, ImageId, Rigid3, Vector2, Vector3};
use cairn_io::IoError;
use cairn_io::colmap::{ModelFormat, read_model, write_model};
use cairn_scene::{Image, Reconstruction, TrackElement};

fn small_model() -> Reconstruction {
    let mut rec = Reconstruction::new();
    let cam = Camera::new(
        CameraId(1),
        CameraModel::SimpleRadial,
        640,
        480,
        vec![500.0, 320.0, 240.0, 0.01],
    )
    .unwrap();
    rec.add_camera(cam).unwrap();
    for i in 1..=3u32 {
        let pose = Rigid3::new(
            quat_from_angle_axis(&Vector3::new(0.0, 0.1 * i as f64, 0.0)),
            Vector3::new(i as f64, 0.0, 4.0),
        );
        let kps = (0..5).map(|k| Vector2::new(10.5 * k as f64, 7.25 * i as f64));
        rec.add_image(Image::new(
            ImageId(i),
            format!("img{i}.png"),
            CameraId(1),
            pose,
            kps,
        ))
        .unwrap();
    }
    for k in 0..4u32 {
        let track = (1..=3).map(|i| TrackElement::new(ImageId(i), k)).collect();
        rec.add_point3d(Vector3::new(k as f64, 0.5, 1.0), [10, 20, 30], track)
            .unwrap();
    }
    rec.update_reprojection_errors();
    rec
}

/// The small model written in `format` into a fresh folder.
fn written(format: ModelFormat) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("model");
    write_model(&small_model(), &dir, format).unwrap();
    (tmp, dir)
}

fn edit_text(path: &Path, line: usize, f: impl FnOnce(&str) -> String) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[line - 1] = f(&lines[line - 1]);
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

fn text_error(dir: &Path) -> (PathBuf, usize, String) {
    match read_model(dir) {
        Err(IoError::Text {
            path,
            line,
            message,
        }) => (path, line, message),
        other => panic!("expected a text error, got {other:?}"),
    }
}

fn binary_error(dir: &Path) -> (PathBuf, u64, String) {
    match read_model(dir) {
        Err(IoError::Binary {
            path,
            offset,
            message,
        }) => (path, offset, message),
        other => panic!("expected a binary error, got {other:?}"),
    }
}

#[test]
fn good_model_round_trips() {
    for format in [ModelFormat::Text, ModelFormat::Binary] {
        let (_tmp, dir) = written(format);
        assert_eq!(read_model(&dir).unwrap(), small_model());
    }
}

#[test]
fn text_wrong_param_count() {
    let (_tmp, dir) = written(ModelFormat::Text);
    let cams = dir.join("cameras.txt");
    edit_text(&cams, 4, |l| l.rsplit_once(' ').unwrap().0.to_string());
    let (path, line, msg) = text_error(&dir);
    assert_eq!((path, line), (cams, 4));
    assert!(
        msg.contains("SIMPLE_RADIAL takes 4 parameters") && msg.contains("got 3"),
        "{msg}"
    );
}

#[test]
fn text_unknown_model() {
    let (_tmp, dir) = written(ModelFormat::Text);
    edit_text(&dir.join("cameras.txt"), 4, |l| {
        l.replace("SIMPLE_RADIAL", "THIN_PRISM_X")
    });
    let (_, line, msg) = text_error(&dir);
    assert_eq!(line, 4);
    assert!(msg.contains("THIN_PRISM_X"), "{msg}");
}

#[test]
fn text_nan_and_infinity() {
    for bad in ["nan", "inf", "-inf", "NaN"] {
        let (_tmp, dir) = written(ModelFormat::Text);
        let images = dir.join("images.txt");
        // The first image's QX.
        edit_text(&images, 5, |l| {
            let mut t: Vec<&str> = l.split(' ').collect();
            t[2] = bad;
            t.join(" ")
        });
        let (path, line, msg) = text_error(&dir);
        assert_eq!((path, line), (images, 5));
        assert!(
            msg.contains("QX") && msg.contains("not a finite number"),
            "{msg}"
        );
    }
}

#[test]
fn text_malformed_line() {
    let (_tmp, dir) = written(ModelFormat::Text);
    let points = dir.join("points3D.txt");
    edit_text(&points, 5, |l| l.replacen(' ', " abc ", 1));
    let (path, line, msg) = text_error(&dir);
    assert_eq!((path, line), (points.clone(), 5));
    assert!(
        msg.contains("expected a number") && msg.contains("abc"),
        "{msg}"
    );
    // A keypoint line with a missing field.
    let (_tmp, dir) = written(ModelFormat::Text);
    edit_text(&dir.join("images.txt"), 6, |l| {
        l.rsplit_once(' ').unwrap().0.to_string()
    });
    let (_, line, msg) = text_error(&dir);
    assert_eq!(line, 6);
    assert!(msg.contains("POINT3D_ID of keypoint 4"), "{msg}");
}

#[test]
fn text_counts_that_do_not_match() {
    let (_tmp, dir) = written(ModelFormat::Text);
    edit_text(&dir.join("points3D.txt"), 3, |l| {
        l.replace("Number of points: 4", "Number of points: 5")
    });
    let (_, line, msg) = text_error(&dir);
    assert_eq!(line, 3);
    assert!(
        msg.contains("announces 5") && msg.contains("holds 4"),
        "{msg}"
    );
}

#[test]
fn text_track_names_missing_image() {
    let (_tmp, dir) = written(ModelFormat::Text);
    let points = dir.join("points3D.txt");
    // Point line: id x y z r g b error (image idx)*; make the first track element name image 9.
    edit_text(&points, 6, |l| {
        let mut t: Vec<&str> = l.split(' ').collect();
        t[8] = "9";
        t.join(" ")
    });
    let (path, line, msg) = text_error(&dir);
    assert_eq!((path, line), (points, 6));
    assert!(msg.contains("names image 9"), "{msg}");
}

#[test]
fn text_inconsistent_tracks() {
    // A keypoint that names a point whose track does not hold it.
    let (_tmp, dir) = written(ModelFormat::Text);
    edit_text(&dir.join("images.txt"), 6, |l| {
        let mut t: Vec<String> = l.split(' ').map(String::from).collect();
        let last = t.len() - 1;
        t[last] = "0".into();
        t.join(" ")
    });
    match read_model(&dir) {
        Err(IoError::Inconsistent { source, .. }) => assert!(
            source.to_string().contains("keypoint 4 of image 1"),
            "{source}"
        ),
        other => panic!("{other:?}"),
    }
}

#[test]
fn binary_truncated() {
    for name in ["cameras.bin", "images.bin", "points3D.bin"] {
        let (_tmp, dir) = written(ModelFormat::Binary);
        let path = dir.join(name);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        let (p, offset, msg) = binary_error(&dir);
        assert_eq!(p, path);
        assert!(offset < bytes.len() as u64);
        assert!(
            msg.contains("the file ends") || msg.contains("bytes follow"),
            "{name}: {msg}"
        );
    }
}

#[test]
fn binary_count_too_large_and_trailing_bytes() {
    let (_tmp, dir) = written(ModelFormat::Binary);
    let path = dir.join("points3D.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let (_, offset, msg) = binary_error(&dir);
    assert_eq!(offset, 0);
    assert!(msg.contains("the number of points"), "{msg}");

    let (_tmp, dir) = written(ModelFormat::Binary);
    let path = dir.join("cameras.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    let len = bytes.len();
    bytes.extend([0u8; 5]);
    std::fs::write(&path, &bytes).unwrap();
    let (_, offset, msg) = binary_error(&dir);
    assert_eq!(offset, len as u64);
    assert!(msg.contains("5 bytes follow"), "{msg}");
}

#[test]
fn binary_unknown_model_id() {
    let (_tmp, dir) = written(ModelFormat::Binary);
    let path = dir.join("cameras.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    // count (8), camera id (4), then the model id.
    bytes[12..16].copy_from_slice(&42i32.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let (_, offset, msg) = binary_error(&dir);
    assert_eq!(offset, 12);
    assert!(msg.contains("unknown camera model id 42"), "{msg}");
}

#[test]
fn binary_nan() {
    let (_tmp, dir) = written(ModelFormat::Binary);
    let path = dir.join("points3D.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    // count (8), point id (8), then X.
    bytes[16..24].copy_from_slice(&f64::NAN.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let (_, offset, msg) = binary_error(&dir);
    assert_eq!(offset, 16);
    assert!(msg.contains("X is NaN"), "{msg}");
}

#[test]
fn binary_track_names_missing_image() {
    let (_tmp, dir) = written(ModelFormat::Binary);
    let path = dir.join("points3D.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    // count, id, xyz, rgb, error, track length, then the first element's image id.
    let at = 8 + 8 + 24 + 3 + 8 + 8;
    bytes[at..at + 4].copy_from_slice(&77u32.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let (_, offset, msg) = binary_error(&dir);
    assert_eq!(offset, at as u64);
    assert!(msg.contains("names image 77"), "{msg}");
}

#[test]
fn failed_writes_leave_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("out");
    let mut rec = small_model();
    let first = rec.points3d().next().unwrap().0;
    let (xyz, _, _) = rec.point3d_attrs_mut(first).unwrap();
    xyz.x = f64::NAN;
    for format in [ModelFormat::Text, ModelFormat::Binary] {
        assert!(matches!(
            write_model(&rec, &dir, format),
            Err(IoError::Invalid { .. })
        ));
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            0,
            "no file and no temporary left"
        );
    }
    // An existing good model is not touched by a failed write over it.
    write_model(&small_model(), &dir, ModelFormat::Binary).unwrap();
    let before = std::fs::read(dir.join("points3D.bin")).unwrap();
    assert!(write_model(&rec, &dir, ModelFormat::Binary).is_err());
    assert_eq!(std::fs::read(dir.join("points3D.bin")).unwrap(), before);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 3);
    // A writer that fails half way removes its temporary file.
    let target = dir.join("half.txt");
    let res = cairn_io::write_atomic(&target, |w| {
        use std::io::Write;
        w.write_all(b"partial").unwrap();
        Err(IoError::Invalid {
            path: target.clone(),
            message: "stop".into(),
        })
    });
    assert!(res.is_err());
    assert!(!target.exists());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 3);
}

#[test]
fn missing_model_names_the_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let err = read_model(tmp.path()).unwrap_err();
    assert!(err.to_string().contains("no COLMAP model here"), "{err}");
}
