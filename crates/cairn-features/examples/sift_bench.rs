//! SIFT extraction time per image (decoding excluded), the minimum over repetitions so that a shared
//! machine's noise matters less: `cargo run -p cairn-features --release --example sift_bench -- [REPS]
//! [IMAGE ...]` (default: the Oxford graf, boat and bikes img1, 5 repetitions).

use std::path::PathBuf;
use std::time::Instant;

use cairn_features::{SiftOptions, extract_sift, load_gray};

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let reps: usize = match args.first().and_then(|a| a.parse().ok()) {
        Some(r) => {
            args.remove(0);
            r
        }
        None => 5,
    };
    let paths: Vec<PathBuf> = if args.is_empty() {
        let root = PathBuf::from("../shared/data/oxford-affine");
        vec![
            root.join("graf/img1.ppm"),
            root.join("boat/img1.pgm"),
            root.join("bikes/img1.ppm"),
        ]
    } else {
        args.iter().map(PathBuf::from).collect()
    };
    let opts = SiftOptions::default();
    for p in &paths {
        let img = load_gray(p).expect("image");
        let mut best = f64::MAX;
        let mut n = 0;
        for _ in 0..reps {
            let t = Instant::now();
            let f = extract_sift(&img, &opts).expect("sift");
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
            n = f.len();
        }
        println!(
            "{}: {}x{} {n} features, min {best:.1} ms over {reps}",
            p.display(),
            img.width,
            img.height
        );
    }
}
