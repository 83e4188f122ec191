//! Photos to a model as a library call: Middlebury's templeRing (47 photos, K given) reconstructed by
//! `cairn_pipeline::reconstruct` registers every image with a relative-pose AUC@1° above COLMAP 4.2.1's
//! 70.5 (BENCHMARKS.md), and the run's seed reaches geometric verification.

use std::sync::Mutex;

use cairn_core::{CameraModel, NoProgress, Progress, Stage};
use cairn_io::ground_truth::GroundTruthFormat;
use cairn_pipeline::{
    Align, CameraOptions, Database, ReconstructOptions, Workspace, evaluate_model, reconstruct,
    verify_database,
};
use cairn_testkit::data::dataset;

#[test]
fn temple_ring_reconstructs_every_image_above_colmaps_auc() {
    let Some(images) = dataset("middlebury-templeRing") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let workspace = Workspace::create(tmp.path().join("out")).unwrap();
    let options = ReconstructOptions {
        cameras: CameraOptions {
            model: CameraModel::Pinhole,
            params: Some(vec![1520.4, 1525.9, 302.32, 246.87]),
            single_camera: true,
        },
        ..ReconstructOptions::default()
    };
    let progress = Recorder::default();
    let out = reconstruct(&images, &workspace, &options, &progress).unwrap();
    // Each stage reported its work from start to end: (stage, total, last count, ended).
    let stages = progress.stages.into_inner().unwrap();
    let want = [
        (Stage::Features, 47),
        (Stage::Matching, 1081),
        (Stage::Verification, 1081),
        (Stage::Mapping, 47),
        (Stage::Outputs, 1),
    ];
    assert_eq!(stages.len(), want.len(), "{stages:?}");
    for ((stage, total, done, ended), (want_stage, want_total)) in stages.iter().zip(want) {
        assert_eq!(
            (*stage, *total, *done, *ended),
            (want_stage, want_total, want_total, true)
        );
    }
    assert_eq!(out.report.num_images, 47);
    assert_eq!(
        out.models[0].num_reg_images(),
        47,
        "{:?}",
        out.report.unregistered_images
    );
    let e = evaluate_model(
        &workspace.sparse(0),
        &images.join("templeR_par.txt"),
        GroundTruthFormat::Middlebury,
        Align::Centers,
    )
    .unwrap();
    eprintln!("{e}");
    assert_eq!(e.num_registered, 47);
    assert!(e.auc_pct[0] > 75.0, "AUC@1 {}", e.auc_pct[0]);
    assert!(workspace.report().join("summary.json").is_file());

    // The seed reaches verification: the same seed gives the stored geometries again, another seed
    // other RANSAC draws (and so, somewhere among the 1081 pairs, other models).
    let stored = geometries(&workspace.database());
    let copy = tmp.path().join("copy.db");
    for (seed, same) in [(0, true), (1, false)] {
        std::fs::copy(workspace.database(), &copy).unwrap();
        let mut db = Database::open(&copy).unwrap();
        verify_database(&mut db, &options.mapper.two_view, seed, &NoProgress).unwrap();
        drop(db);
        assert_eq!(geometries(&copy) == stored, same, "seed {seed}");
    }
}

fn geometries(path: &std::path::Path) -> Vec<cairn_sfm::PairGeometry> {
    let db = Database::open(path).unwrap();
    db.two_view_geometry_pairs()
        .unwrap()
        .iter()
        .map(|p| {
            db.read_two_view_geometry(p.image_a, p.image_b)
                .unwrap()
                .unwrap()
        })
        .collect()
}

/// Records each stage's total, its last count and whether it ended.
#[derive(Default)]
struct Recorder {
    stages: Mutex<Vec<(Stage, u64, u64, bool)>>,
}

impl Progress for Recorder {
    fn begin(&self, stage: Stage, total: u64) {
        self.stages.lock().unwrap().push((stage, total, 0, false));
    }
    fn advance_to(&self, done: u64) {
        if let Some(s) = self.stages.lock().unwrap().last_mut() {
            s.2 = s.2.max(done);
        }
    }
    fn end(&self) {
        if let Some(s) = self.stages.lock().unwrap().last_mut() {
            s.3 = true;
        }
    }
}
