//! Times descriptor matching alone over every pair of a database's images (no writes):
//! `cargo run -p cairn-pipeline --release --example match_bench -- DB [REPEATS] [KERNEL]` with KERNEL one of
//! `detect` (default), `portable`, `avx2`, `avx512`, `reference` (the f32 matrix product), or `check`: every kernel against the reference on every pair.

use std::path::PathBuf;
use std::time::Instant;

use cairn_features::pairs::exhaustive_pairs;
use cairn_features::{
    DescriptorMatrix, Kernel, MatchOptions, match_descriptors_reference, match_descriptors_with,
};
use cairn_pipeline::Database;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(db_path) = args.first().map(PathBuf::from) else {
        eprintln!("usage: match_bench DB [REPEATS]");
        std::process::exit(2);
    };
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let db = Database::open(&db_path).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(1)
    });
    let images = db.images().expect("images");
    let mats: Vec<DescriptorMatrix> = images
        .iter()
        .map(|im| {
            DescriptorMatrix::from_u8(&db.read_descriptors(im.id).expect("read")).expect("len")
        })
        .collect();
    let pairs = exhaustive_pairs(mats.len());
    let opts = MatchOptions::default();
    let kernel = args.get(2).map(String::as_str).unwrap_or("detect");
    let k = match kernel {
        "portable" => Some(Kernel::Portable),
        "avx2" => Some(Kernel::Avx2),
        "avx512" => Some(Kernel::Avx512Vnni),
        "reference" => None,
        _ => Some(Kernel::detect()),
    };
    if kernel == "check" {
        let kernels = [Kernel::Portable, Kernel::Avx2, Kernel::Avx512Vnni];
        let mut n = 0;
        for &(i, j) in &pairs {
            let want = match_descriptors_reference(&mats[i], &mats[j], &opts).expect("match");
            for k in kernels.iter().filter(|k| k.is_available()) {
                let got = match_descriptors_with(&mats[i], &mats[j], &opts, *k).expect("match");
                assert_eq!(
                    got, want,
                    "{k:?} differs from the reference on pair {i} {j}"
                );
            }
            n += want.len();
        }
        println!(
            "{} pairs, {n} matches: every available kernel equals the reference",
            pairs.len()
        );
        return;
    }
    println!("kernel {k:?}");
    for _ in 0..repeats {
        let t = Instant::now();
        let mut n = 0;
        for &(i, j) in &pairs {
            let m = match k {
                Some(k) => match_descriptors_with(&mats[i], &mats[j], &opts, k),
                None => match_descriptors_reference(&mats[i], &mats[j], &opts),
            };
            n += m.expect("match").len();
        }
        println!(
            "{} pairs, {n} matches, {:.2} s",
            pairs.len(),
            t.elapsed().as_secs_f64()
        );
    }
}
