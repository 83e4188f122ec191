//! Matching: the database's images over a pair selection, putative matches written to the database.

use std::time::Instant;

use cairn_core::{Progress, Stage};
use cairn_features::matching::{DescriptorMatrix, MatchOptions, match_descriptors};
use cairn_features::pairs::PairSelection;
use rayon::prelude::*;

use crate::PipelineError;
use crate::database::Database;

/// What [`match_database`] did.
#[derive(Debug, Default)]
pub struct MatchReport {
    pub images: usize,
    pub pairs: usize,
    pub matches: usize,
    pub seconds: f64,
}

/// Matches the database's images (in id order) over `selection` and writes the putative matches.
/// Reports [`Stage::Matching`], one unit per pair.
pub fn match_database(
    db: &mut Database,
    selection: &PairSelection,
    opts: &MatchOptions,
    progress: &dyn Progress,
) -> Result<MatchReport, PipelineError> {
    opts.validate()?;
    let t0 = Instant::now();
    let images = db.images()?;
    let mats: Vec<DescriptorMatrix> = images
        .iter()
        .map(|im| Ok(DescriptorMatrix::from_u8(&db.read_descriptors(im.id)?)?))
        .collect::<Result<_, PipelineError>>()?;
    let pairs = selection.pairs(images.len());
    let total = pairs.len();
    let mut report = MatchReport {
        images: images.len(),
        ..Default::default()
    };
    progress.begin(Stage::Matching, total as u64);
    let done = std::sync::atomic::AtomicUsize::new(0);
    // Batches of pairs keep the written order fixed and the memory of pending results small.
    for batch in pairs.chunks(64) {
        crate::stop_if_asked(progress, Stage::Matching)?;
        let results: Vec<Result<Vec<[u32; 2]>, _>> = batch
            .par_iter()
            .map(|&(i, j)| {
                let m = match_descriptors(&mats[i], &mats[j], opts);
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress.advance_to(d as u64);
                m
            })
            .collect();
        db.transaction(|db| {
            for (&(i, j), m) in batch.iter().zip(results) {
                let m: Vec<(u32, u32)> = m?.into_iter().map(|[a, b]| (a, b)).collect();
                db.write_matches(images[i].id, images[j].id, &m)?;
                report.pairs += 1;
                report.matches += m.len();
            }
            Ok(())
        })?;
    }
    progress.end();
    report.seconds = t0.elapsed().as_secs_f64();
    Ok(report)
}
