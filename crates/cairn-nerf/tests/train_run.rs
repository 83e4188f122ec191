//! Training runs through the library's [`Trainer`], as the command line makes them: the same seed gives
//! the same checkpoint on any number of threads, and a resumed run the same as one that never stopped.

use std::path::Path;

use cairn_core::{Camera, CameraId, CameraModel, NoProgress, Vector3};
use cairn_nerf::{
    Checkpoint, ModelKind, NoImages, TrainOptions, Trainer, TrainingSet, View, look_at,
};

const SIZE: u64 = 12;

/// Eight small views around the origin of a scene whose colours vary over the image, so that every
/// step has a gradient.
fn training_set() -> TrainingSet {
    let views = (0..8)
        .map(|k| {
            let az = (k as f64 * 45.0).to_radians();
            let centre = 3.0 * Vector3::new(az.cos(), az.sin(), 0.4);
            let f = 14.0;
            let camera = Camera::new(
                CameraId(1),
                CameraModel::Pinhole,
                SIZE,
                SIZE,
                vec![f, f, 6.0, 6.0],
            )
            .unwrap();
            let rgb = (0..SIZE * SIZE * 3)
                .map(|i| ((i * 7 + k * 13) % 17) as f32 / 16.0)
                .collect();
            View {
                name: format!("v{k}"),
                camera,
                cam_from_world: look_at(&centre, &Vector3::zeros(), &Vector3::z()).unwrap(),
                rgb: Some(rgb),
                alpha: None,
            }
        })
        .collect();
    TrainingSet {
        views,
        near: 1.0,
        far: 5.0,
        scene_bound: Some(1.0),
        background: [1.0; 3],
    }
}

fn options(model: ModelKind, steps: u64) -> TrainOptions {
    TrainOptions {
        model,
        steps,
        samples_per_step: 2048,
        batch_rays: 64,
        n_coarse: 8,
        n_fine: 8,
        val_every: 0,
        // A fixed count: by default there is one worker per thread, and the result follows it.
        workers: Some(4),
        ..TrainOptions::default()
    }
}

/// Trains into `out` on `threads` threads; returns the checkpoint's bytes with its wall-clock seconds
/// zeroed (the only part that may differ between equal runs).
fn train(out: &Path, threads: usize, options: TrainOptions) -> Vec<u8> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let trainer = Trainer::new(training_set(), None, options, out).unwrap();
        trainer.run(&NoImages, &NoProgress).unwrap();
    });
    let mut ck = Checkpoint::read_file(&out.join("checkpoint.bin")).unwrap();
    ck.elapsed_s = 0.0;
    ck.to_bytes().unwrap()
}

#[test]
fn the_same_seed_gives_the_same_checkpoint_on_one_and_two_threads() {
    let tmp = tempfile::tempdir().unwrap();
    for model in ModelKind::ALL {
        let one = train(&tmp.path().join(format!("{model}-1")), 1, options(model, 3));
        let two = train(&tmp.path().join(format!("{model}-2")), 2, options(model, 3));
        assert!(
            one == two,
            "{model}: checkpoints differ between 1 and 2 threads"
        );
        // And the run did train: a different seed gives other parameters.
        let other = TrainOptions {
            seed: 1,
            ..options(model, 3)
        };
        let seeded = train(&tmp.path().join(format!("{model}-s")), 2, other);
        assert!(one != seeded, "{model}: the seed changes nothing");
    }
}

#[test]
fn a_resumed_run_ends_as_one_that_never_stopped() {
    let tmp = tempfile::tempdir().unwrap();
    let model = ModelKind::Vanilla;
    let straight = train(&tmp.path().join("straight"), 2, options(model, 4));
    let out = tmp.path().join("resumed");
    train(&out, 2, options(model, 2));
    let again = TrainOptions {
        resume: true,
        ..options(model, 4)
    };
    assert!(train(&out, 2, again) == straight);
    for f in ["config.json", "progress.csv", "checkpoint.bin"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let csv = std::fs::read_to_string(out.join("progress.csv")).unwrap();
    assert!(
        csv.starts_with("step,seconds,loss,batch_psnr,val_psnr\n"),
        "{csv}"
    );

    // A checkpoint for another model is refused, naming the file.
    let other = TrainOptions {
        resume: true,
        shared_field: true,
        ..options(model, 6)
    };
    let err = Trainer::new(training_set(), None, other, &out)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("checkpoint.bin") && err.contains("one field for both passes"),
        "{err}"
    );
}
