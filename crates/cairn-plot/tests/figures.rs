//! Figures render with their data where it belongs, and save as PNG files.

use cairn_plot::{Chart, PALETTE, draw_matches, save_png};
use image::RgbImage;

fn count_color(img: &RgbImage, c: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == c).count()
}

#[test]
fn scatter_and_lines_land_in_the_plot() {
    let pts: Vec<(f64, f64)> = (0..200)
        .map(|i| ((i as f64 * 0.1).cos() * 5.0, (i as f64 * 0.1).sin() * 3.0))
        .collect();
    let img = Chart::new(640, 480)
        .title("Points from above")
        .x_label("x (m)")
        .y_label("z (m)")
        .equal_aspect()
        .scatter("points", pts, PALETTE[0])
        .segments("cameras", vec![((0.0, 0.0), (1.0, 1.0))], PALETTE[5])
        .render();
    assert_eq!(img.dimensions(), (640, 480));
    assert!(count_color(&img, PALETTE[0]) > 200, "the scatter is drawn");
    assert!(count_color(&img, PALETTE[5]) > 10, "the segment is drawn");
    // The title is drawn in black near the top, centred.
    let black_top = (0..40)
        .flat_map(|y| (200..440).map(move |x| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y).0 == [0, 0, 0])
        .count();
    assert!(black_top > 50);
}

#[test]
fn histograms_share_bins() {
    let before: Vec<f64> = (0..500).map(|i| (i % 50) as f64 * 0.1).collect();
    let after: Vec<f64> = (0..500).map(|i| (i % 10) as f64 * 0.1).collect();
    let img = Chart::new(640, 400)
        .title("Reprojection error")
        .x_label("error (px)")
        .y_label("observations")
        .x_range(0.0, 5.0)
        .bins(25)
        .histogram("before BA", before, PALETTE[1])
        .histogram("after BA", after, PALETTE[2])
        .render();
    let (a, b) = (count_color(&img, PALETTE[1]), count_color(&img, PALETTE[2]));
    assert!(a > 500 && b > 500, "{a} {b}");
}

#[test]
fn matches_and_png() {
    let a = RgbImage::from_pixel(100, 80, image::Rgb([40, 40, 40]));
    let b = RgbImage::from_pixel(120, 90, image::Rgb([60, 60, 60]));
    let m = draw_matches(
        &a,
        &b,
        &[((10.0, 10.0), (20.0, 30.0))],
        &[[255, 0, 0]],
        "1-2: 1 match",
    );
    assert_eq!(m.dimensions(), (220, 90 + 28));
    let reddish = m.pixels().filter(|p| p.0[0] > 150 && p.0[1] < 100).count();
    assert!(reddish > 40, "{reddish}");
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("m.png");
    save_png(&m, &path).unwrap();
    let back = image::open(&path).unwrap().to_rgb8();
    assert_eq!(back, m);
}
