//! `report/index.html` of a keypoint-demo workspace: the viewer's data says what the model says (every
//! registered camera at its centre, every point at its place, observations that project where they were
//! seen), large clouds are sampled to the budget, the page refers to nothing outside itself, and bad input
//! is an error that names the file.

use std::path::Path;

use cairn_core::CameraModel;
use cairn_io::colmap::read_binary;
use cairn_pipeline::demo::keypoint_demo;
use cairn_pipeline::{ReportOptions, Workspace, write_report};
use cairn_testkit::{CameraLayout, SceneConfig};
use nalgebra::{UnitQuaternion, Vector3};
use serde_json::Value;

fn between<'a>(html: &'a str, open: &str) -> &'a str {
    let start = html.find(open).expect(open) + open.len();
    let len = html[start..].find("</script>").expect("script end");
    &html[start..start + len]
}

fn base64_decode(s: &str) -> Vec<u8> {
    let value = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => u32::from(c - b'A'),
            b'a'..=b'z' => u32::from(c - b'a') + 26,
            b'0'..=b'9' => u32::from(c - b'0') + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        }
    };
    let bytes = s.as_bytes();
    assert_eq!(bytes.len() % 4, 0);
    let mut out = Vec::with_capacity(bytes.len() / 4 * 3);
    for q in bytes.chunks(4) {
        let pad = q.iter().filter(|&&c| c == b'=').count();
        let n = q
            .iter()
            .map(|&c| if c == b'=' { 0 } else { value(c) })
            .fold(0u32, |a, v| (a << 6) | v);
        out.extend_from_slice(&n.to_be_bytes()[1..4 - pad]);
    }
    out
}

struct PageData {
    html: String,
    meta: Value,
    blob: Vec<u8>,
}

fn read_page(root: &Path) -> PageData {
    let html = std::fs::read_to_string(root.join("report/index.html")).unwrap();
    let meta: Value = serde_json::from_str(between(
        &html,
        "<script id=\"cairn-data\" type=\"application/json\">",
    ))
    .unwrap();
    let blob = base64_decode(between(
        &html,
        "<script id=\"cairn-bin\" type=\"text/plain\">",
    ));
    PageData { html, meta, blob }
}

fn f32s(d: &PageData, buf: &Value) -> Vec<f32> {
    let (o, l) = (
        buf["offset"].as_u64().unwrap() as usize,
        buf["length"].as_u64().unwrap() as usize,
    );
    assert_eq!(o % 4, 0, "arrays are 4-byte aligned");
    d.blob[o..o + l]
        .chunks(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn u32s(d: &PageData, buf: &Value) -> Vec<u32> {
    let (o, l) = (
        buf["offset"].as_u64().unwrap() as usize,
        buf["length"].as_u64().unwrap() as usize,
    );
    d.blob[o..o + l]
        .chunks(4)
        .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn v3(v: &Value) -> Vector3<f64> {
    Vector3::new(
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

fn demo_workspace(dir: &Path) -> Workspace {
    let workspace = Workspace::create(dir).unwrap();
    let config = SceneConfig {
        num_points: 600,
        num_cameras: 8,
        layout: CameraLayout::Ring,
        camera_model: CameraModel::Pinhole,
        distortion: None,
        noise_px: 0.5,
        seed: 3,
        ..SceneConfig::default()
    };
    keypoint_demo(&workspace, &config, 3, true).unwrap();
    workspace
}

#[test]
fn the_viewer_holds_the_model_and_the_page_needs_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let workspace = demo_workspace(dir.path());
    // The demo wrote the report itself.
    let d = read_page(workspace.root());
    let rec = read_binary(&workspace.sparse(0)).unwrap();
    let origin = v3(&d.meta["origin"]);

    let cameras = d.meta["cameras"].as_array().unwrap();
    assert_eq!(cameras.len(), rec.num_reg_images());
    let cloud = &d.meta["clouds"][0];
    assert_eq!(cloud["name"], "sparse");
    assert_eq!(
        cloud["count"].as_u64().unwrap() as usize,
        rec.num_points3d()
    );
    let positions = f32s(&d, &cloud["positions"]);
    assert_eq!(positions.len(), 3 * rec.num_points3d());
    // Every point is a model point, shifted by the origin (shuffled, so by nearest match).
    let model_points: Vec<Vector3<f64>> = rec.points3d().map(|(_, p)| p.xyz).collect();
    for p in positions.chunks(3).step_by(7) {
        let w = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) + origin;
        let nearest = model_points
            .iter()
            .map(|m| (m - w).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 1e-4,
            "a viewer point is {nearest} from every model point"
        );
    }

    let mut max_obs_error: f64 = 0.0;
    for cam in cameras {
        let image = rec
            .registered_images()
            .find(|im| im.name == cam["name"].as_str().unwrap())
            .expect("a camera of the model");
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            cam["q"][0].as_f64().unwrap(),
            cam["q"][1].as_f64().unwrap(),
            cam["q"][2].as_f64().unwrap(),
            cam["q"][3].as_f64().unwrap(),
        ));
        let t = v3(&cam["t"]);
        // The centre in the viewer's frame, back in the world's, is the model's.
        let center = -(q.inverse() * t) + origin;
        assert!(
            (center - image.cam_from_world.center()).norm() < 1e-9,
            "{}: centre off",
            image.name
        );
        // Each observation's point projects where the image saw it, within its reprojection error.
        let obs = f32s(&d, &cam["obs"]);
        let points = u32s(&d, &cam["points"]);
        assert_eq!(obs.len() / 3, points.len());
        assert_eq!(points.len(), image.num_points3d());
        let (fx, fy, cx, cy) = (
            cam["fx"].as_f64().unwrap(),
            cam["fy"].as_f64().unwrap(),
            cam["cx"].as_f64().unwrap(),
            cam["cy"].as_f64().unwrap(),
        );
        for (o, &i) in obs.chunks(3).zip(&points) {
            let p = &positions[3 * i as usize..3 * i as usize + 3];
            let x = q * Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) + t;
            let (u, v) = (fx * x.x / x.z + cx, fy * x.y / x.z + cy);
            let err = ((u - f64::from(o[0])).powi(2) + (v - f64::from(o[1])).powi(2)).sqrt();
            assert!(
                (err - f64::from(o[2])).abs() < 1e-2,
                "stored error {} against {err}",
                o[2]
            );
            max_obs_error = max_obs_error.max(err);
        }
        assert!(cam["mean_error_px"].as_f64().unwrap() < 1.5);
    }
    assert!(max_obs_error < 4.0, "an observation {max_obs_error} px off");

    // The scene's up is the cameras' up (the ring's cameras stand upright).
    let up = v3(&d.meta["up"]);
    assert!((up.norm() - 1.0).abs() < 1e-9);
    for section in ["Images", "Model"] {
        assert!(
            d.html.contains(&format!("<h2>{section}</h2>")),
            "no {section} section"
        );
    }
    for outside in [
        "src=\"http",
        "href=\"http",
        "url(http",
        "fetch(",
        "XMLHttpRequest",
        "import(",
    ] {
        assert!(
            !d.html.contains(outside),
            "the page reaches outside itself: {outside}"
        );
    }
}

#[test]
fn large_clouds_are_sampled_to_the_budget() {
    let dir = tempfile::tempdir().unwrap();
    let workspace = demo_workspace(dir.path());
    let rec = read_binary(&workspace.sparse(0)).unwrap();
    let s = write_report(
        workspace.root(),
        &ReportOptions {
            max_points: 100,
            ..ReportOptions::default()
        },
    )
    .unwrap();
    assert_eq!(s.points, 100);
    assert_eq!(s.cameras, rec.num_reg_images());
    let d = read_page(workspace.root());
    let cloud = &d.meta["clouds"][0];
    assert_eq!(cloud["count"], 100);
    assert_eq!(
        cloud["total"].as_u64().unwrap() as usize,
        rec.num_points3d()
    );
    for cam in d.meta["cameras"].as_array().unwrap() {
        assert!(u32s(&d, &cam["points"]).iter().all(|&i| i < 100));
    }
}

#[test]
fn bad_input_is_an_error_that_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing-here");
    let e = write_report(&missing, &ReportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("nothing-here"), "{e}");

    // A folder Cairn did not write (photos, say) gets no report folder.
    let photos = dir.path().join("photos");
    std::fs::create_dir(&photos).unwrap();
    let e = write_report(&photos, &ReportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("not a folder Cairn wrote"), "{e}");
    assert!(!photos.join("report").exists());

    let workspace = demo_workspace(&dir.path().join("ws"));
    // An unreadable summary is left out with a warning; the page is still written.
    std::fs::write(workspace.report().join("summary.json"), "{ not json").unwrap();
    write_report(workspace.root(), &ReportOptions::default()).unwrap();
    // A corrupt model is an error naming the file, and the previous page stays as it was.
    let before = std::fs::read(workspace.report().join("index.html")).unwrap();
    std::fs::write(workspace.sparse(0).join("images.bin"), [1u8, 2, 3]).unwrap();
    let e = write_report(workspace.root(), &ReportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("images.bin"), "{e}");
    assert_eq!(
        std::fs::read(workspace.report().join("index.html")).unwrap(),
        before
    );
}

#[test]
fn a_radiance_field_run_gets_its_curve_and_held_out_triplet() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path();
    std::fs::write(
        run.join("progress.csv"),
        "step,seconds,loss,batch_psnr,val_psnr\n50,10.00,0.01,20.000,\n100,20.00,0.005,23.000,21.500\n",
    )
    .unwrap();
    std::fs::create_dir(run.join("val")).unwrap();
    let photo = image::RgbImage::from_pixel(8, 6, image::Rgb([200, 100, 50]));
    let render = image::RgbImage::from_pixel(8, 6, image::Rgb([190, 100, 50]));
    photo.save(run.join("val/held_out.png")).unwrap();
    render.save(run.join("val/step_000100.png")).unwrap();
    let s = write_report(run, &ReportOptions::default()).unwrap();
    assert_eq!((s.points, s.cameras), (0, 0));
    assert_eq!(s.sections, ["Radiance field"]);
    let html = std::fs::read_to_string(run.join("report/index.html")).unwrap();
    assert!(html.contains("PSNR against training time"));
    assert!(html.contains("21.50 dB"), "the held-out PSNR card");
    assert!(html.contains("src=\"../val/held_out.png\""));
    assert!(html.contains("src=\"../val/step_000100.png\""));
    // The error image is computed and inlined.
    assert!(html.contains("src=\"data:image/png;base64,"));
}
