//! Times reading and writing a COLMAP model, for `bench/model_io.py` (which times pycolmap beside it).
//!
//! Usage: `model_io_bench MODEL_DIR REPEATS` — prints one JSON object of median seconds per operation.

use std::path::PathBuf;
use std::time::Instant;

use cairn_io::colmap::{ModelFormat, read_binary, read_text, write_model};

fn median_secs(repeats: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .ok_or("usage: model_io_bench MODEL_DIR REPEATS")?,
    );
    let repeats: usize = args.next().map_or(Ok(9), |s| s.parse())?;
    let tmp = tempfile::tempdir()?;
    let rec = read_binary(&dir)?;
    write_model(&rec, &tmp.path().join("t"), ModelFormat::Text)?;
    let read_bin = median_secs(repeats, || {
        read_binary(&dir).expect("read");
    });
    let write_bin = median_secs(repeats, || {
        write_model(&rec, &tmp.path().join("b"), ModelFormat::Binary).expect("write");
    });
    let read_txt = median_secs(repeats, || {
        read_text(&tmp.path().join("t")).expect("read");
    });
    let write_txt = median_secs(repeats, || {
        write_model(&rec, &tmp.path().join("t2"), ModelFormat::Text).expect("write");
    });
    println!(
        "{{\"read_bin\": {read_bin}, \"write_bin\": {write_bin}, \"read_text\": {read_txt}, \"write_text\": {write_txt}}}"
    );
    Ok(())
}
