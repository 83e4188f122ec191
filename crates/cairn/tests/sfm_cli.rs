//! `cairn sfm` on the course data: the model, the cloud, the summary and every figure are written; a
//! malformed match file is an error that names its line and writes nothing.

use std::process::{Command, Output};

fn cairn(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args(args)
        .output()
        .expect("run cairn")
}

#[test]
fn unity_hall_writes_model_summary_and_figures() {
    let Some(dir) = cairn_testkit::data::dataset("unity-hall") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = cairn(&[
        &"sfm",
        &"--matches-dir",
        &dir,
        &"--calibration",
        &dir.join("calibration.txt"),
        &"--out",
        &out,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "cameras.bin",
        "images.bin",
        "points3D.bin",
        "cameras.txt",
        "images.txt",
        "points3D.txt",
        "points.ply",
    ] {
        assert!(out.join("sparse/0").join(f).is_file(), "{f}");
    }
    for f in [
        "summary.json",
        "matches_1_2_before.png",
        "matches_4_5_after.png",
        "initial_pair_triangulation.png",
        "model_top_side.png",
        "reprojection_error_histogram.png",
    ] {
        assert!(out.join("report").join(f).is_file(), "{f}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["num_registered_images"], 5);
    assert!(
        summary["mean_reprojection_error_after_final_ba_px"]
            .as_f64()
            .unwrap()
            < 1.0
    );
    let model = cairn_io::colmap::read_model(&out.join("sparse/0")).unwrap();
    assert_eq!(model.num_reg_images(), 5);

    // The course's figures are in the HTML report, with the cameras and their photos in the 3-D view.
    let page = std::fs::read_to_string(out.join("report/index.html")).unwrap();
    assert!(String::from_utf8_lossy(&o.stdout).contains("report/index.html"));
    for f in [
        "matches_1_2_before.png",
        "model_top_side.png",
        "<h2>Figures</h2>",
    ] {
        assert!(page.contains(f), "the report lacks {f}");
    }
    assert_eq!(
        page.matches("\"thumb\":\"data:image/jpeg;base64,").count(),
        5
    );

    // Against COLMAP 3.8 on the same images and K: every rotation within 0.5° once the model is aligned
    // by its poses (the five centres lie near a line, which leaves the centre-only alignment a roll).
    let Some(colmap) = cairn_testkit::data::dataset("colmap-reference/unity-hall-colmap-3.8/text")
    else {
        return;
    };
    let o = cairn(&[
        &"evaluate",
        &"--model",
        &out.join("sparse/0"),
        &"--ground-truth",
        &colmap,
        &"--format",
        &"colmap",
        &"--align",
        &"poses",
        &"--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(e["num_registered"], 5);
    let max = e["rotation_error_max_deg"].as_f64().unwrap();
    assert!(max < 0.5, "rotation error against COLMAP up to {max}°");
}

#[test]
fn malformed_match_file_names_its_line() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("calibration.txt"), "500 0 400\n0 500 300\n0 0 1\n").unwrap();
    std::fs::write(
        dir.join("matching1.txt"),
        "nFeatures: 2\n2 255 0 0 10.0 20.0 2 11.0 21.0\n2 255 0 0 x 20.0 2 11.0 21.0\n",
    )
    .unwrap();
    let out = dir.join("out");
    let o = cairn(&[
        &"sfm",
        &"--matches-dir",
        &dir,
        &"--calibration",
        &dir.join("calibration.txt"),
        &"--out",
        &out,
        &"--no-figures",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("line 3") || err.contains(":3"), "{err}");
    assert!(!out.exists());
}

/// `--mapper global` on the course matches: the same five images, every rotation within 0.5° of
/// COLMAP 3.8's after aligning poses; an unknown mapper is refused with the names it takes.
#[test]
fn unity_hall_with_the_global_mapper() {
    let o = cairn(&[
        &"sfm",
        &"--matches-dir",
        &"x",
        &"--calibration",
        &"y",
        &"--out",
        &"z",
        &"--mapper",
        &"glomap",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("incremental or global"));
    let (Some(dir), Some(colmap)) = (
        cairn_testkit::data::dataset("unity-hall"),
        cairn_testkit::data::dataset("colmap-reference/unity-hall-colmap-3.8/text"),
    ) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = cairn(&[
        &"sfm",
        &"--matches-dir",
        &dir,
        &"--calibration",
        &dir.join("calibration.txt"),
        &"--out",
        &out,
        &"--mapper",
        &"global",
        &"--no-figures",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["mapper"], "global");
    assert_eq!(summary["num_registered_images"], 5);
    let o = cairn(&[
        &"evaluate",
        &"--model",
        &out.join("sparse/0"),
        &"--ground-truth",
        &colmap,
        &"--format",
        &"colmap",
        &"--align",
        &"poses",
        &"--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let max = e["rotation_error_max_deg"].as_f64().unwrap();
    assert!(max < 0.5, "rotation error against COLMAP up to {max}°");
}
