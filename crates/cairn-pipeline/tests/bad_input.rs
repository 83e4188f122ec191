//! Bad input: unreadable, truncated, empty and tiny images, non-image files in the folder, a database
//! that is not COLMAP's. Each gives a message naming the file; the other images are still processed.

use cairn_core::{ImageId, NoProgress};
use cairn_features::{SiftOptions, extract_sift_file};
use cairn_pipeline::{CameraOptions, Database, extract_folder};

fn png(w: u32, h: u32) -> Vec<u8> {
    let mut img = image::GrayImage::new(w, h);
    for (x, y, p) in img.enumerate_pixels_mut() {
        // A checkerboard of 8 px cells has corners for SIFT to find.
        p.0[0] = if (x / 8 + y / 8) % 2 == 0 { 40 } else { 210 };
    }
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

#[test]
fn each_bad_file_is_named_and_the_rest_processed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = png(96, 80);
    std::fs::write(d.join("a_good.png"), &good).unwrap();
    std::fs::write(d.join("b_truncated.png"), &good[..good.len() / 2]).unwrap();
    std::fs::write(d.join("c_empty.jpg"), b"").unwrap();
    std::fs::write(d.join("d_tiny.png"), png(1, 1)).unwrap();
    std::fs::write(d.join("e_garbage.ppm"), b"P6 not really").unwrap();
    std::fs::write(d.join("notes.txt"), b"hello").unwrap();
    std::fs::write(d.join("z_good.png"), &good).unwrap();

    for (name, want) in [
        ("b_truncated.png", "b_truncated.png"),
        ("c_empty.jpg", "empty"),
        ("d_tiny.png", "1x1"),
        ("e_garbage.ppm", "e_garbage.ppm"),
    ] {
        let e = extract_sift_file(&d.join(name), &SiftOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains(name) && e.contains(want), "{e}");
    }
    let e = extract_sift_file(&d.join("missing.png"), &SiftOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.png"), "{e}");

    let out = tempfile::tempdir().unwrap();
    let mut db = Database::open(&out.path().join("db.db")).unwrap();
    let r = extract_folder(
        d,
        &mut db,
        &SiftOptions::default(),
        &CameraOptions::default(),
        &NoProgress,
    )
    .unwrap();
    assert_eq!(r.images, 2);
    assert_eq!(r.failed.len(), 4);
    assert_eq!(r.skipped_non_images.len(), 1);
    let names: Vec<String> = db.images().unwrap().into_iter().map(|i| i.name).collect();
    assert_eq!(names, ["a_good.png", "z_good.png"]);
    assert!(!db.read_keypoints(ImageId(1)).unwrap().is_empty());

    // Run again: the images already in the database are kept, not duplicated.
    let r = extract_folder(
        d,
        &mut db,
        &SiftOptions::default(),
        &CameraOptions::default(),
        &NoProgress,
    )
    .unwrap();
    assert_eq!((r.images, r.skipped_existing), (0, 2));
}

#[test]
fn sixteen_bit_and_colour_images_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let mut g16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(64, 48);
    let mut rgb = image::RgbImage::new(64, 48);
    for (x, y, p) in g16.enumerate_pixels_mut() {
        p.0[0] = ((x * 1000 + y * 300) % 65536) as u16;
    }
    for (x, y, p) in rgb.enumerate_pixels_mut() {
        p.0 = [(x * 4) as u8, (y * 5) as u8, 128];
    }
    g16.save(dir.path().join("g16.png")).unwrap();
    rgb.save(dir.path().join("rgb.png")).unwrap();
    let a = cairn_features::load_gray(&dir.path().join("g16.png")).unwrap();
    assert_eq!((a.width, a.height), (64, 48));
    assert!((a.data[1] - 1000.0 / 65535.0).abs() < 1e-6, "{}", a.data[1]);
    let b = cairn_features::load_gray(&dir.path().join("rgb.png")).unwrap();
    let want = (0.2126 * 4.0 + 0.7152 * 0.0 + 0.0722 * 128.0) / 255.0;
    assert!((b.data[1] - want).abs() < 1e-3, "{} vs {want}", b.data[1]);
}
