//! `cairn reconstruct` and `cairn evaluate` as a user runs them: real photos in, a model out, checked
//! against the ground truth; the same model on every run; bad input reported, never a panic.

use std::path::{Path, PathBuf};
use std::process::Output;

use cairn_testkit::data::dataset;

mod common;
use common::{cairn, text};

const UNITY_K: &str = "531.122155322710,531.541737503901,407.192550839899,313.308715048366";

/// The first `n` Unity Hall photos in a fresh folder.
fn unity_images(dir: &Path, n: usize) -> Option<PathBuf> {
    let src = dataset("unity-hall")?;
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for i in 1..=n {
        std::fs::copy(
            src.join(format!("{i}.png")),
            images.join(format!("{i}.png")),
        )
        .unwrap();
    }
    Some(images)
}

fn reconstruct_unity(images: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
        &"reconstruct",
        &"--images",
        &images,
        &"--out",
        &out,
        &"--camera-model",
        &"PINHOLE",
        &"--camera-params",
        &UNITY_K,
        &"--single-camera",
    ];
    for e in extra {
        args.push(e);
    }
    cairn(&args)
}

fn summary(out: &Path) -> serde_json::Value {
    let s = std::fs::read_to_string(out.join("report/summary.json")).expect("summary.json");
    serde_json::from_str(&s).unwrap()
}

#[test]
fn unity_hall_photos_to_a_model_below_the_error_target_and_identical_on_every_run() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(images) = unity_images(tmp.path(), 5) else {
        return;
    };
    let a = tmp.path().join("a");
    let o = reconstruct_unity(&images, &a, &["--threads", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&a);
    let m = &s["models"][0];
    assert_eq!(m["registered_images"], 5, "{}", text(&o));
    let err = m["mean_reprojection_error_px"].as_f64().unwrap();
    assert!(err <= 0.6, "mean reprojection error {err} px (COLMAP 0.54)");
    assert!(m["points"].as_u64().unwrap() > 800, "{m}");
    for f in [
        "cameras.bin",
        "images.bin",
        "points3D.bin",
        "cameras.txt",
        "points.ply",
    ] {
        assert!(a.join("sparse/0").join(f).is_file(), "{f} missing");
    }
    assert!(a.join("database.db").is_file());
    #[cfg(unix)]
    assert!(
        a.join("images/1.png").is_file(),
        "OUT/images links to the photos"
    );
    let stages: Vec<&str> = s["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|st| st["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        stages,
        ["features", "matching", "verification", "mapping", "outputs"]
    );

    // Same seed, one thread, from scratch: the same model, byte for byte.
    let b = tmp.path().join("b");
    let o = reconstruct_unity(&images, &b, &["--threads", "1"]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["cameras.bin", "images.bin", "points3D.bin"] {
        assert_eq!(
            std::fs::read(a.join("sparse/0").join(f)).unwrap(),
            std::fs::read(b.join("sparse/0").join(f)).unwrap(),
            "{f} differs between 2 threads and 1 thread"
        );
    }

    // Started again on the same output: the database is re-used and the model is the same.
    let o = reconstruct_unity(&images, &b, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&b);
    for st in s["stages"].as_array().unwrap().iter().take(3) {
        assert_eq!(st["reused"], true, "{st}");
    }
    assert_eq!(
        std::fs::read(a.join("sparse/0/points3D.bin")).unwrap(),
        std::fs::read(b.join("sparse/0/points3D.bin")).unwrap()
    );

    // The model against itself as ground truth (COLMAP format): perfect scores.
    let o = cairn(&[
        &"evaluate",
        &"--model",
        &a.join("sparse/0"),
        &"--ground-truth",
        &b.join("sparse/0"),
        &"--format",
        &"colmap",
        &"--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(e["num_registered"], 5);
    assert!(e["auc_pct"][0].as_f64().unwrap() > 99.9, "{e}");
}

#[test]
fn templering_registers_every_image_with_auc_at_1_degree_above_75() {
    let Some(data) = dataset("middlebury-templeRing") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("temple");
    let o = cairn(&[
        &"reconstruct",
        &"--images",
        &data,
        &"--out",
        &out,
        &"--camera-model",
        &"PINHOLE",
        &"--camera-params",
        &"1520.4,1525.9,302.32,246.87",
        &"--single-camera",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = cairn(&[
        &"evaluate",
        &"--model",
        &out.join("sparse/0"),
        &"--ground-truth",
        &data.join("templeR_par.txt"),
        &"--format",
        &"middlebury",
        &"--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(e["num_registered"], 47, "{e}");
    // COLMAP 4.2.1 reaches 70.2 / 89.8 / 93.8 at 1 / 3 / 5 degrees on these images.
    let auc1 = e["auc_pct"][0].as_f64().unwrap();
    let auc5 = e["auc_pct"][2].as_f64().unwrap();
    assert!(auc1 >= 75.0 && auc5 >= 93.8, "AUC {}", e["auc_pct"]);
    assert!(e["rotation_error_max_deg"].as_f64().unwrap() < 1.0, "{e}");
}

#[test]
fn bad_input_is_reported_and_what_can_be_built_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    // An empty folder.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = reconstruct_unity(&empty, &tmp.path().join("o1"), &[]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("no readable images"), "{t}");
    assert!(!t.contains("panicked"), "{t}");

    // A folder that does not exist.
    let o = reconstruct_unity(&tmp.path().join("nowhere"), &tmp.path().join("o0"), &[]);
    assert!(!o.status.success());
    assert!(text(&o).contains("not a folder"), "{}", text(&o));

    let Some(images) = unity_images(&tmp.path().join("set"), 5) else {
        return;
    };
    // A corrupt image and a text file among good photos: named, skipped, the model still built.
    std::fs::write(images.join("0-broken.png"), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    std::fs::write(images.join("notes.txt"), b"hello").unwrap();
    let out = tmp.path().join("o2");
    let o = reconstruct_unity(&images, &out, &[]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("0-broken.png"),
        "the corrupt file is not named:\n{t}"
    );
    let s = summary(&out);
    assert_eq!(s["models"][0]["registered_images"], 5, "{s}");
    assert_eq!(s["failed_images"].as_array().unwrap().len(), 1);

    // One image: nothing to reconstruct, a clear message, the report still written.
    let one = unity_images(&tmp.path().join("one"), 1).unwrap();
    let out = tmp.path().join("o3");
    let o = reconstruct_unity(&one, &out, &[]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("nothing could be reconstructed"),
        "{}",
        text(&o)
    );
    assert!(out.join("report/summary.json").is_file());
    assert!(!out.join("sparse/0").exists());
}

#[test]
fn photos_that_share_nothing_give_no_model_and_a_non_zero_status() {
    let (Some(unity), Some(temple)) = (dataset("unity-hall"), dataset("middlebury-templeRing"))
    else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::copy(unity.join("1.png"), images.join("a.png")).unwrap();
    std::fs::copy(temple.join("templeR0001.png"), images.join("b.png")).unwrap();
    let out = tmp.path().join("out");
    let o = cairn(&[&"reconstruct", &"--images", &images, &"--out", &out]);
    assert!(!o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("nothing could be reconstructed"), "{t}");
    let s = summary(&out);
    assert_eq!(s["unregistered_images"].as_array().unwrap().len(), 2, "{s}");
}

#[test]
fn two_unrelated_groups_of_photos_give_two_models() {
    let (Some(unity), Some(temple)) = (dataset("unity-hall"), dataset("middlebury-templeRing"))
    else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    for i in 1..=3 {
        std::fs::copy(
            unity.join(format!("{i}.png")),
            images.join(format!("{i}.png")),
        )
        .unwrap();
    }
    for i in 1..=4 {
        let name = format!("templeR000{i}.png");
        std::fs::copy(temple.join(&name), images.join(&name)).unwrap();
    }
    let out = tmp.path().join("out");
    let o = cairn(&[&"reconstruct", &"--images", &images, &"--out", &out]);
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&out);
    let models = s["models"].as_array().unwrap();
    assert_eq!(models.len(), 2, "{s}");
    // The larger group first; every image in one model or the other.
    assert_eq!(models[0]["registered_images"], 4);
    assert_eq!(models[1]["registered_images"], 3);
    assert!(out.join("sparse/1/points3D.bin").is_file());
    let rec0 = std::fs::read_to_string(out.join("sparse/0/images.txt")).unwrap();
    assert!(rec0.contains("templeR0001.png") && !rec0.contains(" 1.png"));
}
