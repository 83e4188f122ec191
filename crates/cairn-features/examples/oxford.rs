//! Correct-match counts on the Oxford affine sequences: for img1 -> img2..img6, the mutual nearest
//! neighbours passing the ratio test that lie within 3 px of the ground-truth homography.
//!
//! `cargo run -p cairn-features --release --example oxford [-- DATA_DIR [SEQ ...]]`
//!
//! `oxford --one IMAGE PREFIX [REPS]` extracts one image only: one untimed run (as in a process that has
//! already worked on an image), then `REPS` (default 3) timed ones, and writes `PREFIX.kp`, `PREFIX.desc`
//! and the fastest time to `PREFIX.ms`; `bench/features/compare.py` calls it next to the anchors for
//! each image, so that all three are timed under the same load.
//!
//! With `CAIRN_DUMP=DIR`, also writes each image's keypoints (`SEQ_imgN.kp`, float32 x, y in COLMAP's
//! pixel convention), descriptors (`SEQ_imgN.desc`, uint8 x 128) and extraction time (`SEQ_imgN.ms`) for
//! `bench/features/compare.py`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use cairn_features::{
    DescriptorMatrix, MatchOptions, SiftOptions, extract_sift, load_gray, match_descriptors,
};

fn read_h(path: &Path) -> [f64; 9] {
    let text = std::fs::read_to_string(path).expect("homography file");
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse().expect("number"))
        .collect();
    let mut h = [0.0; 9];
    h.copy_from_slice(&v[..9]);
    h
}

/// Writes the keypoints (x, y as float32) and descriptors of `f` to `PREFIX.kp` and `PREFIX.desc`.
fn dump(f: &cairn_features::Features, prefix: &str) {
    let kp: Vec<u8> = f
        .keypoints
        .iter()
        .flat_map(|k| [k.x.to_le_bytes(), k.y.to_le_bytes()].concat())
        .collect();
    std::fs::write(format!("{prefix}.kp"), kp).expect("dump");
    std::fs::write(format!("{prefix}.desc"), &f.descriptors).expect("dump");
}

fn one(args: &[String]) {
    let (path, prefix) = (&args[0], &args[1]);
    let reps: usize = args.get(2).map(|r| r.parse().expect("REPS")).unwrap_or(3);
    let img = load_gray(Path::new(path)).expect("image");
    let sift = SiftOptions::default();
    let mut f = extract_sift(&img, &sift).expect("sift");
    let mut best = f64::MAX;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        f = extract_sift(&img, &sift).expect("sift");
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    dump(&f, prefix);
    std::fs::write(format!("{prefix}.ms"), format!("{best}")).expect("dump");
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--one") {
        one(&args[1..]);
        return;
    }
    let root = args
        .first()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared/data/oxford-affine"));
    let seqs: Vec<String> = if args.len() > 1 {
        args[1..].to_vec()
    } else {
        vec!["graf".into(), "boat".into(), "bikes".into()]
    };
    let sift = SiftOptions::default();
    let mopts = MatchOptions {
        max_distance: f32::MAX,
        ..Default::default()
    };
    for seq in &seqs {
        let dir = root.join(seq);
        let ext = if dir.join("img1.ppm").exists() {
            "ppm"
        } else {
            "pgm"
        };
        let mut feats = Vec::new();
        let mut times = Vec::new();
        for i in 1..=6 {
            // Decoding is timed apart: the comparison is of SIFT itself.
            let img = load_gray(&dir.join(format!("img{i}.{ext}"))).expect("image");
            let t = Instant::now();
            let f = extract_sift(&img, &sift).expect("sift");
            let ms = t.elapsed().as_secs_f64() * 1e3;
            times.push(ms);
            if let Some(out) = std::env::var_os("CAIRN_DUMP").map(PathBuf::from) {
                let prefix = out.join(format!("{seq}_img{i}"));
                dump(&f, &prefix.to_string_lossy());
                std::fs::write(out.join(format!("{seq}_img{i}.ms")), format!("{ms}"))
                    .expect("dump");
            }
            feats.push(f);
        }
        let m1 = DescriptorMatrix::from_u8(&feats[0].descriptors).unwrap();
        let mut counts = Vec::new();
        for n in 2..=6 {
            let h = read_h(&dir.join(format!("H1to{n}p")));
            let mn = DescriptorMatrix::from_u8(&feats[n - 1].descriptors).unwrap();
            let m = match_descriptors(&m1, &mn, &mopts).unwrap();
            let good = m
                .iter()
                .filter(|&&[i, j]| {
                    let a = feats[0].keypoints[i as usize];
                    let b = feats[n - 1].keypoints[j as usize];
                    // Homographies use pixel-centre-at-integer coordinates.
                    let (x, y) = (a.x as f64 - 0.5, a.y as f64 - 0.5);
                    let w = h[6] * x + h[7] * y + h[8];
                    let px = (h[0] * x + h[1] * y + h[2]) / w;
                    let py = (h[3] * x + h[4] * y + h[5]) / w;
                    (px - (b.x as f64 - 0.5)).hypot(py - (b.y as f64 - 0.5)) <= 3.0
                })
                .count();
            counts.push(format!("{good}/{}", m.len()));
        }
        let nk: Vec<usize> = feats.iter().map(|f| f.len()).collect();
        println!(
            "{seq}: correct/putative {}   keypoints {:?}   ms/image {:?}",
            counts.join(" "),
            nk,
            times.iter().map(|t| t.round() as i64).collect::<Vec<_>>()
        );
    }
}
