//! EXIF focal lengths of the real photos in `../shared/data` (skipped when the data is absent).

use cairn_features::exif::read_exif_focal;
use cairn_testkit::data::{dataset, first_jpeg};

#[test]
fn exif_of_the_real_photos() {
    for name in [
        "sceaux-castle/images",
        "strecha-herzjesu-P8/images",
        "balbianello/images",
    ] {
        let Some(dir) = dataset(name) else {
            eprintln!("skipped: {name} is not in the data folder");
            continue;
        };
        let path = first_jpeg(&dir);
        let e = read_exif_focal(&path);
        let (w, h) = image::image_dimensions(&path).unwrap();
        let f = e
            .as_ref()
            .and_then(|e| e.focal_px(w as usize, h as usize, None));
        eprintln!("{}: {w}x{h} {e:?} -> {f:?}", path.display());
        match name {
            // Kodak Z612: FocalLengthIn35mmFilm 35 → 35 / 43.27 · diagonal. (5.85 mm on its 1/2.5"
            // sensor, 5.76 mm wide, would give 2876 px.)
            "sceaux-castle/images" => {
                let f = f.expect("sceaux-castle has a 35 mm equivalent focal length");
                assert!(
                    (f - 35.0 / 43.27 * (2832f64.hypot(2128.0))).abs() < 1e-6,
                    "{f}"
                );
            }
            // Strecha's photos carry no EXIF.
            "strecha-herzjesu-P8/images" => assert_eq!(f, None),
            // 640 px resized copies that kept the original's focal-plane resolution: dropped.
            _ => assert_eq!(f, None),
        }
    }
}
