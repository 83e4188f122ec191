//! The command line as a user runs it.

use std::path::Path;
use std::process::{Command, Output};

use cairn_testkit::data::dataset;

fn cairn(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args(args.iter().map(|a| a.as_ref()))
        .output()
        .expect("runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn same_files(a: &Path, b: &Path, names: &[&str]) {
    for n in names {
        assert!(
            std::fs::read(a.join(n)).unwrap() == std::fs::read(b.join(n)).unwrap(),
            "{n} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// `cairn demo` as a new user runs it: photos rendered, reconstructed by the real pipeline, every one
/// registered within 0.1° of its true rotation.
#[test]
fn demo_reconstructs_its_rendered_photos() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let o = cairn(&[&"demo", &"-q", &"--out", &out]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/demo.json")).unwrap())
            .unwrap();
    let c = &report["comparison"];
    assert_eq!(
        (c["num_common"].as_u64(), c["num_missing"].as_u64()),
        (Some(12), Some(0)),
        "{c}"
    );
    assert!(c["max_rotation_error_deg"].as_f64().unwrap() < 0.1, "{c}");
    assert_eq!(report["reconstruct"]["models"][0]["registered_images"], 12);
    assert!(out.join("images/image0001.png").is_file());
    assert!(out.join("truth/cameras.bin").is_file());
    assert!(out.join("sparse/0/points.ply").is_file());
    assert!(
        stdout(&o).contains("12/12 photos registered"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn demo_writes_a_model_that_reads_back() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let o = cairn(&[
        &"demo",
        &"--keypoints",
        &"--out",
        &out,
        &"--seed",
        &"3",
        &"--cameras",
        &"8",
        &"--points",
        &"300",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("Registered images: 8") && text.contains("Points: "),
        "{text}"
    );
    for f in [
        "cameras.bin",
        "images.bin",
        "points3D.bin",
        "cameras.txt",
        "points.ply",
    ] {
        assert!(out.join("sparse/0").join(f).is_file(), "{f}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["stats"]["registered_images"], 8);
    // The scene reconstructed from its noisy keypoints, against the truth.
    let r = &summary["reconstruction"];
    assert_eq!(r["num_missing"], 0, "{r}");
    assert!(r["max_rotation_error_deg"].as_f64().unwrap() < 0.2, "{r}");
    assert!(
        r["max_relative_center_error"].as_f64().unwrap() < 1e-2,
        "{r}"
    );
    assert!(out.join("truth/images.bin").is_file());
    // The true model's error against keypoints with 0.5 px Gaussian noise is about 0.5·√(π/2) ≈ 0.63 px.
    let err = summary["truth_reprojection_error_px"].as_f64().unwrap();
    assert!((0.5..0.75).contains(&err), "{err}");
    assert!(
        summary["read_back"]["max_rotation_error_deg"]
            .as_f64()
            .unwrap()
            < 1e-9
    );

    // The same seed gives the same files.
    let again = tmp.path().join("again");
    assert!(
        cairn(&[
            &"demo",
            &"--keypoints",
            &"--out",
            &again,
            &"--seed",
            &"3",
            &"--cameras",
            &"8",
            &"--points",
            &"300"
        ])
        .status
        .success()
    );
    same_files(
        &out.join("sparse/0"),
        &again.join("sparse/0"),
        &["cameras.bin", "images.bin", "points3D.bin", "points.ply"],
    );

    // model stats reads it, as text and JSON.
    let o = cairn(&[&"model", &"stats", &out.join("sparse/0"), &"--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stats: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(stats["registered_images"], 8);
}

#[test]
fn convert_colmap_model_text_and_back_is_byte_identical() {
    let Some(root) = dataset("colmap-reference/unity-hall-colmap-3.8") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (text, bin, ply) = (
        tmp.path().join("text"),
        tmp.path().join("bin"),
        tmp.path().join("cloud.ply"),
    );
    let names = ["cameras.bin", "images.bin", "points3D.bin"];
    assert!(
        cairn(&[
            &"model",
            &"convert",
            &root.join("bin"),
            &text,
            &"--to",
            &"text"
        ])
        .status
        .success()
    );
    assert!(
        cairn(&[&"model", &"convert", &text, &bin, &"--to", &"bin"])
            .status
            .success()
    );
    same_files(&bin, &root.join("bin"), &names);
    // COLMAP's text → binary → text is exact too.
    let (bin2, text2) = (tmp.path().join("bin2"), tmp.path().join("text2"));
    assert!(
        cairn(&[
            &"model",
            &"convert",
            &root.join("text"),
            &bin2,
            &"--to",
            &"bin"
        ])
        .status
        .success()
    );
    assert!(
        cairn(&[&"model", &"convert", &bin2, &text2, &"--to", &"text"])
            .status
            .success()
    );
    same_files(
        &text2,
        &root.join("text"),
        &["cameras.txt", "images.txt", "points3D.txt"],
    );

    let o = cairn(&[
        &"model",
        &"convert",
        &root.join("bin"),
        &ply,
        &"--to",
        &"ply",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cloud = cairn_io::ply::read_ply(&ply).unwrap();
    assert_eq!(cloud.len(), 766);

    let o = cairn(&[&"model", &"stats", &root.join("bin")]);
    let s = stdout(&o);
    assert!(
        s.contains("Registered images: 5")
            && s.contains("Points: 766")
            && s.contains("Observations: 2793"),
        "{s}"
    );
}

#[test]
fn bad_input_fails_with_a_message_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let model = tmp.path().join("model");
    assert!(
        cairn(&[
            &"demo",
            &"--keypoints",
            &"--out",
            &tmp.path().join("d"),
            &"--cameras",
            &"4",
            &"--points",
            &"50"
        ])
        .status
        .success()
    );
    std::fs::create_dir_all(&model).unwrap();
    for f in ["cameras.bin", "images.bin", "points3D.bin"] {
        std::fs::copy(tmp.path().join("d/sparse/0").join(f), model.join(f)).unwrap();
    }
    // Truncate images.bin.
    let images = model.join("images.bin");
    let bytes = std::fs::read(&images).unwrap();
    std::fs::write(&images, &bytes[..bytes.len() / 2]).unwrap();

    let out = tmp.path().join("converted");
    let o = cairn(&[&"model", &"convert", &model, &out, &"--to", &"text"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("images.bin") && err.contains("at byte"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "nothing is written when the input is bad");

    let o = cairn(&[&"model", &"stats", &tmp.path().join("nowhere")]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no COLMAP model here"),
        "{}",
        stderr(&o)
    );
}

/// Options that would be read wrongly are refused before anything is written: parameters without the model
/// they belong to (four numbers read as SIMPLE_RADIAL's f, cx, cy, k), a negative focal length, an orbit of
/// zero frames.
#[test]
fn ambiguous_or_impossible_options_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let photos = tmp.path().join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    let out = tmp.path().join("out");
    let o = cairn(&[
        &"reconstruct",
        &"--images",
        &photos,
        &"--out",
        &out,
        &"--camera-params",
        &"531,531,407,313",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("needs the camera model named"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "nothing is written");
    let db = tmp.path().join("database.db");
    let o = cairn(&[
        &"features",
        &"--images",
        &photos,
        &"--database",
        &db,
        &"--camera-model",
        &"PINHOLE",
        &"--camera-params",
        &"-531,531,407,313",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("focal length and must be positive"),
        "{}",
        stderr(&o)
    );
    assert!(!db.exists(), "nothing is written");
}
