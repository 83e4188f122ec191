//! The course's match files: the real Unity Hall data and malformed files.

use std::path::Path;

use cairn_core::ImageId;
use cairn_io::IoError;
use cairn_io::course::{read_calibration, read_course_matches};
use cairn_testkit::data::dataset;

#[test]
fn unity_hall_matches_and_calibration() {
    let Some(dir) = dataset("unity-hall") else {
        return;
    };
    let m = read_course_matches(&dir, 5).unwrap();
    assert_eq!(m.num_images(), 5);
    // Distinct matches per pair, duplicates removed (counted independently with a short script).
    let counts: Vec<((u32, u32), usize)> = m
        .pairs
        .iter()
        .map(|p| ((p.image_a.0, p.image_b.0), p.matches.len()))
        .collect();
    assert_eq!(
        counts,
        vec![
            ((1, 2), 636),
            ((1, 3), 299),
            ((1, 4), 339),
            ((1, 5), 202),
            ((2, 3), 505),
            ((2, 4), 556),
            ((2, 5), 290),
            ((3, 4), 1102),
            ((3, 5), 621),
            ((4, 5), 570),
        ]
    );
    let kps: Vec<usize> = m.keypoints.iter().map(|(_, k)| k.xy.len()).collect();
    assert_eq!(kps, vec![903, 1038, 1403, 1375, 843]);
    assert_eq!(
        m.num_features,
        vec![
            (ImageId(1), 3930),
            (ImageId(2), 3865),
            (ImageId(3), 3572),
            (ImageId(4), 3519)
        ]
    );
    // Every keypoint lies inside the 800x600 images.
    for (_, k) in &m.keypoints {
        assert!(
            k.xy.iter()
                .all(|p| (0.0..800.0).contains(&p.x) && (0.0..600.0).contains(&p.y))
        );
    }
    let k = read_calibration(&dir.join("calibration.txt")).unwrap();
    assert_eq!(
        k,
        [
            531.122155322710,
            531.541737503901,
            407.192550839899,
            313.308715048366
        ]
    );
}

fn write_files(dir: &Path, files: &[&str]) {
    for (i, text) in files.iter().enumerate() {
        std::fs::write(dir.join(format!("matching{}.txt", i + 1)), text).unwrap();
    }
}

fn line_error(files: &[&str], num_images: usize) -> (String, usize, String) {
    let tmp = tempfile::tempdir().unwrap();
    write_files(tmp.path(), files);
    match read_course_matches(tmp.path(), num_images) {
        Err(IoError::Text {
            path,
            line,
            message,
        }) => (
            path.file_name().unwrap().to_string_lossy().into_owned(),
            line,
            message,
        ),
        other => panic!("expected a line error, got {other:?}"),
    }
}

#[test]
fn small_files_with_crlf_and_duplicates() {
    let tmp = tempfile::tempdir().unwrap();
    write_files(
        tmp.path(),
        &[
            "nFeatures: 10\r\n3 1 2 3 10.5 20 2 11 21 3 12 22 \r\n3 1 2 3 10.5 20 2 11 21 3 12 22\r\n2 9 9 9 10.5 20 3 50 60\r\n",
            "nFeatures: 4\n2 0 0 0 11 21 3 12 22\n",
        ],
    );
    let m = read_course_matches(tmp.path(), 3).unwrap();
    let kp = |i| m.keypoints_of(ImageId(i)).unwrap().xy.len();
    assert_eq!((kp(1), kp(2), kp(3)), (1, 1, 2));
    let pairs: Vec<_> = m
        .pairs
        .iter()
        .map(|p| (p.image_a.0, p.image_b.0, p.matches.clone()))
        .collect();
    assert_eq!(
        pairs,
        vec![
            (1, 2, vec![(0, 0)]),
            (1, 3, vec![(0, 0), (0, 1)]),
            (2, 3, vec![(0, 0)])
        ]
    );
    assert_eq!(m.keypoints_of(ImageId(1)).unwrap().colors, vec![[1, 2, 3]]);
}

#[test]
fn malformed_files_name_the_line() {
    let ok2 = "nFeatures: 3\n2 0 0 0 1 1 3 2 2\n";
    let cases: [(&str, &str, usize, &str); 7] = [
        (
            "nFeatures: 3\n3 0 0 0 1 1 2 5 5\n",
            "matching1.txt",
            2,
            "needs 12 numbers",
        ),
        (
            "nFeatures: 3\n2 0 0 0 1 x 2 5 5\n",
            "matching1.txt",
            2,
            "expected a number, found \"x\"",
        ),
        (
            "nFeatures: 3\n2 0 0 0 1 1 4 5 5\n",
            "matching1.txt",
            2,
            "image id 4",
        ),
        (
            "nFeatures: 3\n2 0 0 0 1 1 1 5 5\n",
            "matching1.txt",
            2,
            "image id 1",
        ),
        ("2 0 0 0 1 1 2 5 5\n", "matching1.txt", 1, "nFeatures"),
        (
            "nFeatures: 1\n2 0 0 0 1 1 2 5 5\n2 0 0 0 7 7 2 6 6\n",
            "matching1.txt",
            1,
            "announces 1 features",
        ),
        (
            "nFeatures: 3\n2 300 0 0 1 1 2 5 5\n",
            "matching1.txt",
            2,
            "R = 300",
        ),
    ];
    for (file1, want_file, want_line, want) in cases {
        let (file, line, msg) = line_error(&[file1, ok2], 3);
        assert_eq!((file.as_str(), line), (want_file, want_line), "{msg}");
        assert!(msg.contains(want), "{msg}");
    }
    // A missing file is named.
    let tmp = tempfile::tempdir().unwrap();
    write_files(tmp.path(), &[ok2]);
    let err = read_course_matches(tmp.path(), 3).unwrap_err().to_string();
    assert!(err.contains("matching2.txt"), "{err}");
}

#[test]
fn malformed_calibration() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("calibration.txt");
    for (text, want) in [
        ("500 0 320\n0 500 240\n", "expected 3 rows"),
        ("500 0 320\n0 500\n0 0 1\n", "expected 3 numbers in row 2"),
        ("500 0 320\n0 five 240\n0 0 1\n", "K[1][1]"),
        ("500 1 320\n0 500 240\n0 0 1\n", "zero skew"),
    ] {
        std::fs::write(&p, text).unwrap();
        let err = read_calibration(&p).unwrap_err().to_string();
        assert!(
            err.contains(want) && err.contains("calibration.txt"),
            "{err}"
        );
    }
}
