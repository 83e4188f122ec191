//! Extraction marks a camera whose focal length came from EXIF as a trusted prior (COLMAP's
//! `prior_focal_length`), and one from the default guess as not.

use cairn_core::NoProgress;
use cairn_pipeline::{Database, extract_folder};
use cairn_testkit::data::{dataset, first_jpeg};

#[test]
fn extraction_takes_the_exif_focal_length_as_a_known_prior() {
    let Some(dir) = dataset("sceaux-castle/images") else {
        eprintln!("skipped: sceaux-castle is not in the data folder");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    let photo = first_jpeg(&dir);
    std::fs::copy(&photo, images.join("castle.jpg")).unwrap();
    // A PNG has no EXIF: the default prior, not marked as known.
    image::GrayImage::from_fn(96, 80, |x, y| {
        image::Luma([((x / 8 + y / 8) % 2 * 200) as u8])
    })
    .save(images.join("checker.png"))
    .unwrap();
    let mut db = Database::open(&tmp.path().join("db.db")).unwrap();
    let sift = cairn_features::SiftOptions {
        max_image_size: 640,
        ..Default::default()
    };
    let r = extract_folder(&images, &mut db, &sift, &Default::default(), &NoProgress).unwrap();
    assert_eq!((r.images, r.exif_focal), (2, 1));
    let cams = db.cameras().unwrap();
    let castle = cams
        .iter()
        .find(|c| c.camera.width == 2832)
        .expect("full-size camera");
    assert!(castle.prior_focal_length);
    let want = 35.0 / 43.27 * 2832f64.hypot(2128.0);
    assert!(
        (castle.camera.params[0] - want).abs() < 1e-6,
        "{:?}",
        castle.camera.params
    );
    let checker = cams.iter().find(|c| c.camera.width == 96).unwrap();
    assert!(!checker.prior_focal_length);
    assert!((checker.camera.params[0] - 1.2 * 96.0).abs() < 1e-9);
}
