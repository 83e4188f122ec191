//! Writes a COLMAP database for a folder of images: SIFT, exhaustive (or sequential) matching, geometric
//! verification. `cargo run -p cairn-pipeline --release --example colmap_db -- IMAGES DB [--sequential N]
//! [--no-verify]`

use std::path::PathBuf;

use cairn_core::NoProgress;
use cairn_features::pairs::PairSelection;
use cairn_features::{MatchOptions, SiftOptions};
use cairn_pipeline::{CameraOptions, Database, extract_folder, match_database, verify_database};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        eprintln!("usage: colmap_db IMAGES DB [--sequential N] [--no-verify]");
        std::process::exit(2);
    }
    let images = PathBuf::from(&args[0]);
    let db_path = PathBuf::from(&args[1]);
    let mut selection = PairSelection::Exhaustive;
    let mut verify = true;
    let mut i = 2;
    while i < args.len() {
        match args[i].as_str() {
            "--sequential" => {
                selection = PairSelection::Sequential {
                    overlap: args[i + 1].parse().expect("N"),
                };
                i += 1;
            }
            "--no-verify" => verify = false,
            a => panic!("unknown argument {a}"),
        }
        i += 1;
    }
    let mut db = Database::open(&db_path).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(1)
    });
    let ex = extract_folder(
        &images,
        &mut db,
        &SiftOptions::default(),
        &CameraOptions::default(),
        &NoProgress,
    )
    .expect("extract");
    for e in &ex.failed {
        eprintln!("skipped: {e}");
    }
    println!(
        "features: {} images, {} keypoints, {:.2} s ({:.0} ms/image)",
        ex.images,
        ex.keypoints,
        ex.seconds,
        1e3 * ex.seconds / ex.images.max(1) as f64
    );
    let m =
        match_database(&mut db, &selection, &MatchOptions::default(), &NoProgress).expect("match");
    println!(
        "matching: {} pairs, {} matches, {:.2} s",
        m.pairs, m.matches, m.seconds
    );
    if verify {
        let v = verify_database(&mut db, &Default::default(), 0, &NoProgress).expect("verify");
        println!(
            "verification: {} pairs, {} verified, {} inlier matches, {:.2} s",
            v.pairs, v.verified_pairs, v.inlier_matches, v.seconds
        );
        println!("match + verify: {:.2} s", m.seconds + v.seconds);
    }
}
