//! Golden tests on models that COLMAP wrote: read them, write them back, compare byte for byte.

use std::path::Path;

use cairn_io::colmap::{
    ModelFormat, read_binary, read_cameras_binary, read_points3d_binary, read_text, write_model,
};
use cairn_scene::ModelStats;
use cairn_testkit::data::dataset;

fn assert_same_files(ours: &Path, theirs: &Path, format: ModelFormat) {
    for (a, b) in format.paths(ours).iter().zip(format.paths(theirs)) {
        let x = std::fs::read(a).unwrap();
        let y = std::fs::read(&b).unwrap();
        if x != y {
            let at = x
                .iter()
                .zip(&y)
                .position(|(p, q)| p != q)
                .unwrap_or(x.len().min(y.len()));
            panic!(
                "{} differs from {} at byte {at} (sizes {} and {})",
                a.display(),
                b.display(),
                x.len(),
                y.len()
            );
        }
    }
}

/// The files' lines with trailing white space removed, sorted: the same records in any order. COLMAP
/// writes its hash maps in no fixed order (3.8) or sorted by id (4.x), and 4.x ends keypoint lines with a
/// space, so text written from COLMAP's binary files matches COLMAP's text only up to that.
fn assert_same_records(ours: &Path, theirs: &Path) {
    for (a, b) in ModelFormat::Text
        .paths(ours)
        .iter()
        .zip(ModelFormat::Text.paths(theirs))
    {
        let lines = |p: &Path| {
            let text = std::fs::read_to_string(p).unwrap();
            let mut v: Vec<String> = text.lines().map(|l| l.trim_end().to_string()).collect();
            v.sort();
            v
        };
        assert!(
            lines(a) == lines(&b),
            "{} and {} hold different records",
            a.display(),
            b.display()
        );
    }
}

/// Equal counts; means equal up to the order of summation (the files list records in different orders).
fn assert_same_stats(a: &ModelStats, b: &ModelStats) {
    assert_eq!(
        (
            a.cameras,
            a.images,
            a.registered_images,
            a.points,
            a.observations
        ),
        (
            b.cameras,
            b.images,
            b.registered_images,
            b.points,
            b.observations
        )
    );
    for (x, y) in [
        (a.mean_track_length, b.mean_track_length),
        (a.mean_observations_per_image, b.mean_observations_per_image),
        (a.mean_reprojection_error_px, b.mean_reprojection_error_px),
    ] {
        assert!((x - y).abs() <= 1e-12 * x.abs().max(1.0), "{x} vs {y}");
    }
}

#[test]
fn unity_hall_colmap_38_round_trips_byte_for_byte() {
    let Some(root) = dataset("colmap-reference/unity-hall-colmap-3.8") else {
        return;
    };
    let bin = read_binary(&root.join("bin")).unwrap();
    let stats = ModelStats::of(&bin);
    // COLMAP's own figures for this model (PROVENANCE.md).
    assert_eq!(
        (
            stats.cameras,
            stats.registered_images,
            stats.points,
            stats.observations
        ),
        (1, 5, 766, 2793)
    );
    assert!(
        (stats.mean_reprojection_error_px - 0.54).abs() < 0.005,
        "{}",
        stats.mean_reprojection_error_px
    );
    let text = read_text(&root.join("text")).unwrap();
    assert_same_stats(&ModelStats::of(&text), &stats);

    let tmp = tempfile::tempdir().unwrap();
    let dir = |name: &str| tmp.path().join(name);
    // COLMAP's binary -> text -> binary is byte-identical to COLMAP's binary files.
    write_model(&bin, &dir("t"), ModelFormat::Text).unwrap();
    assert_same_records(&dir("t"), &root.join("text"));
    write_model(
        &read_text(&dir("t")).unwrap(),
        &dir("b"),
        ModelFormat::Binary,
    )
    .unwrap();
    assert_same_files(&dir("b"), &root.join("bin"), ModelFormat::Binary);
    // COLMAP's text -> binary -> text is byte-identical to COLMAP's text files.
    write_model(&text, &dir("b2"), ModelFormat::Binary).unwrap();
    write_model(
        &read_binary(&dir("b2")).unwrap(),
        &dir("t2"),
        ModelFormat::Text,
    )
    .unwrap();
    assert_same_files(&dir("t2"), &root.join("text"), ModelFormat::Text);
}

#[test]
fn temple_ring_pycolmap_421_reads_and_round_trips() {
    let Some(root) = dataset("colmap-reference/templeRing-pycolmap-4.2.1") else {
        return;
    };
    let bin = read_binary(&root.join("bin")).unwrap();
    let stats = ModelStats::of(&bin);
    assert_eq!((stats.registered_images, stats.points), (47, 7597));
    assert!((stats.mean_track_length - 6.26).abs() < 0.005);
    let text = read_text(&root.join("text")).unwrap();
    assert_same_stats(&ModelStats::of(&text), &stats);
    let tmp = tempfile::tempdir().unwrap();
    write_model(&bin, tmp.path(), ModelFormat::Binary).unwrap();
    assert_same_files(tmp.path(), &root.join("bin"), ModelFormat::Binary);
    write_model(&bin, tmp.path(), ModelFormat::Text).unwrap();
    assert_same_records(tmp.path(), &root.join("text"));
}

#[test]
fn llff_fern_cameras_and_points_read() {
    let Some(root) = dataset("llff-fern/sparse/0") else {
        return;
    };
    let cameras = read_cameras_binary(&root.join("cameras.bin")).unwrap();
    assert_eq!(cameras.len(), 1);
    let cam = &cameras[0];
    assert_eq!(cam.model.name(), "SIMPLE_RADIAL");
    assert_eq!((cam.width, cam.height), (4032, 3024));
    assert!((cam.params[0] - 3260.526).abs() < 1e-3 && (cam.params[3] - 0.019750).abs() < 1e-6);
    // Its images.bin is missing, so tracks are taken unchecked.
    let points = read_points3d_binary(&root.join("points3D.bin"), None).unwrap();
    assert!(points.len() > 1000, "{}", points.len());
    assert!(points.iter().all(|(_, p)| !p.track().is_empty()));
}
