//! Dataset readers for radiance fields: real data (lego, fern) and bad input.

use std::path::Path;

use cairn_core::Vector3;
use cairn_io::nerf_data::{self, Format, ImagePolicy, LoadOptions};

fn write_png(path: &Path, w: u32, h: u32, rgba: [u8; 4]) {
    let img = image::RgbaImage::from_pixel(w, h, image::Rgba(rgba));
    img.save(path).unwrap();
}

const IDENTITY: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";

fn scene(json: &str, images: &[(&str, u32, u32)]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("train")).unwrap();
    std::fs::write(dir.path().join("transforms_train.json"), json).unwrap();
    for (name, w, h) in images {
        write_png(
            &dir.path().join(format!("train/{name}.png")),
            *w,
            *h,
            [255, 0, 0, 128],
        );
    }
    dir
}

fn err(json: &str, images: &[(&str, u32, u32)]) -> String {
    let dir = scene(json, images);
    nerf_data::read_blender(dir.path(), "train", &LoadOptions::default())
        .unwrap_err()
        .to_string()
}

#[test]
fn blender_reads_and_composites() {
    let json = format!(
        r#"{{"camera_angle_x": 0.69, "frames": [{{"file_path": "./train/r_0", "transform_matrix": {IDENTITY}}}]}}"#
    );
    let dir = scene(&json, &[("r_0", 8, 6)]);
    let opts = LoadOptions {
        downscale: 2,
        ..LoadOptions::default()
    };
    let d = nerf_data::read_blender(dir.path(), "train", &opts).unwrap();
    let im = &d.images[0];
    assert_eq!(im.name, "r_0");
    assert_eq!((im.camera.width, im.camera.height), (4, 3));
    // Focal from the full width, halved; principal point at the centre.
    let f = 0.5 * 8.0 / (0.5f64 * 0.69).tan() / 2.0;
    assert!(
        (im.camera.params[0] - f).abs() < 1e-9
            && im.camera.params[2] == 2.0
            && im.camera.params[3] == 1.5
    );
    // Half-transparent red on white: (1, 0.5, 0.5).
    let rgb = im.rgb.as_ref().unwrap();
    assert!(
        (rgb[0] - 1.0).abs() < 1e-2 && (rgb[1] - 0.5).abs() < 1e-2 && (rgb[2] - 0.5).abs() < 1e-2,
        "{:?}",
        &rgb[..3]
    );
    // The OpenGL camera at z = 4 looks down -z: the origin is in front, on the optical axis.
    let p = im.cam_from_world.apply(&Vector3::zeros());
    assert!((p - Vector3::new(0.0, 0.0, 4.0)).norm() < 1e-12, "{p:?}");
}

#[test]
fn blender_bad_input_names_file_and_field() {
    let e = err(r#"{"frames": []}"#, &[]);
    assert!(
        e.contains("transforms_train.json")
            && e.contains("camera_angle_x")
            && e.contains("missing"),
        "{e}"
    );
    let e = err(r#"{"camera_angle_x": "wide", "frames": []}"#, &[]);
    assert!(
        e.contains("camera_angle_x") && e.contains("expected a number"),
        "{e}"
    );
    let bad_matrix = r#"{"camera_angle_x": 0.7, "frames": [{"file_path": "./train/r_0", "transform_matrix": [[1,0,0,0],[0,1,"x",0],[0,0,1,4],[0,0,0,1]]}]}"#;
    let e = err(bad_matrix, &[("r_0", 4, 4)]);
    assert!(
        e.contains("frames[0].transform_matrix[1][2]") && e.contains("expected a number"),
        "{e}"
    );
    let no_path =
        format!(r#"{{"camera_angle_x": 0.7, "frames": [{{"transform_matrix": {IDENTITY}}}]}}"#);
    let e = err(&no_path, &[]);
    assert!(
        e.contains("frames[0].file_path") && e.contains("missing"),
        "{e}"
    );
    let missing_image = format!(
        r#"{{"camera_angle_x": 0.7, "frames": [{{"file_path": "./train/r_9", "transform_matrix": {IDENTITY}}}]}}"#
    );
    let e = err(&missing_image, &[]);
    assert!(e.contains("r_9.png") && e.contains("missing"), "{e}");
    let two = format!(
        r#"{{"camera_angle_x": 0.7, "frames": [{{"file_path": "./train/a", "transform_matrix": {IDENTITY}}}, {{"file_path": "./train/b", "transform_matrix": {IDENTITY}}}]}}"#
    );
    let e = err(&two, &[("a", 4, 4), ("b", 6, 4)]);
    assert!(
        e.contains("b.png") && e.contains("6x4") && e.contains("4x4"),
        "{e}"
    );
    let e = err("{ not json", &[]);
    assert!(
        e.contains("transforms_train.json") && e.contains("JSON"),
        "{e}"
    );
}

#[test]
fn render_cameras_without_images_use_file_size() {
    let json = format!(
        r#"{{"camera_angle_x": 0.7, "w": 40, "h": 20, "frames": [{{"file_path": "./test/r_1", "transform_matrix": {IDENTITY}}}]}}"#
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cams.json");
    std::fs::write(&path, json).unwrap();
    let opts = LoadOptions {
        images: ImagePolicy::IfPresent,
        downscale: 4,
        ..LoadOptions::default()
    };
    let d = nerf_data::read_blender_transforms(&path, &opts).unwrap();
    assert_eq!(
        (d.images[0].camera.width, d.images[0].camera.height),
        (10, 5)
    );
    assert!(d.images[0].rgb.is_none());
}

/// A lego 3-D point projects to the same pixel through the file's OpenGL camera (computed here from the
/// raw JSON) and through Cairn's converted pose and camera.
#[test]
fn lego_projection_agrees_with_opengl_formula() {
    let Some(dir) = cairn_testkit::data::dataset("nerf-synthetic-lego") else {
        return;
    };
    let opts = LoadOptions {
        downscale: 8,
        ..LoadOptions::default()
    };
    let d = nerf_data::read_blender(
        &dir,
        "test",
        &LoadOptions {
            images: ImagePolicy::IfPresent,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(d.images.len(), 200);
    assert_eq!(d.images.iter().filter(|i| i.rgb.is_some()).count(), 25);
    let raw: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("transforms_test.json")).unwrap())
            .unwrap();
    let angle = raw["camera_angle_x"].as_f64().unwrap();
    let f = 0.5 * 100.0 / (0.5 * angle).tan();
    let p = Vector3::new(0.3, -0.4, 0.5);
    for (k, im) in d.images.iter().enumerate().step_by(17) {
        let m = &raw["frames"][k]["transform_matrix"];
        let g = |r: usize, c: usize| m[r][c].as_f64().unwrap();
        // OpenGL camera coordinates: Rᵀ (p - t); pixel (cx + f x / -z, cy - f y / -z).
        let d3 = p - Vector3::new(g(0, 3), g(1, 3), g(2, 3));
        let q: Vec<f64> = (0..3)
            .map(|c| (0..3).map(|r| g(r, c) * d3[r]).sum())
            .collect();
        let (u, v) = (50.0 + f * q[0] / -q[2], 50.0 - f * q[1] / -q[2]);
        let uv = im
            .camera
            .img_from_cam(&im.cam_from_world.apply(&p))
            .unwrap();
        assert!(
            (uv.x - u).abs() < 1e-3 && (uv.y - v).abs() < 1e-3,
            "frame {k}: {uv:?} vs ({u}, {v})"
        );
    }
}

#[test]
fn fern_llff_loads_in_cairn_axes() {
    let Some(dir) = cairn_testkit::data::dataset("llff-fern") else {
        return;
    };
    let opts = LoadOptions {
        downscale: 8,
        ..LoadOptions::default()
    };
    let d = nerf_data::read_llff(&dir, &opts).unwrap();
    assert_eq!(d.images.len(), 20);
    let im = &d.images[0];
    assert_eq!((im.camera.width, im.camera.height), (504, 378));
    assert!(
        (im.camera.params[0] - 3260.526 / 8.0).abs() < 0.5,
        "{}",
        im.camera.params[0]
    );
    // Forward-facing: every camera looks the same way, and the scene (at the mean depth bound) is in front.
    let axis0 = im.cam_from_world.viewing_direction();
    for im in &d.images {
        assert!(im.cam_from_world.viewing_direction().dot(&axis0) > 0.95);
        let ahead = im.cam_from_world.center() + axis0 * (0.5 * (d.near + d.far));
        assert!(im.cam_from_world.apply(&ahead).z > 0.0);
    }
    // Scaled so that 0.75 · min(near) = 1; the reader keeps a 10 % margin: near = 0.9 / 0.75.
    assert!(
        (d.near - 1.2).abs() < 1e-9 && d.far > 4.0 * d.near,
        "{} {}",
        d.near,
        d.far
    );
}

#[test]
fn npy_errors_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("poses_bounds.npy");
    std::fs::write(&p, b"not numpy").unwrap();
    let e = nerf_data::read_npy_f64(&p).unwrap_err().to_string();
    assert!(e.contains("poses_bounds.npy") && e.contains("magic"), "{e}");
    let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 17), }";
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(&[0u8; 8 * 17]);
    std::fs::write(&p, &bytes).unwrap();
    let e = nerf_data::read_npy_f64(&p).unwrap_err().to_string();
    assert!(e.contains("expected 272 bytes"), "{e}");
}

/// A COLMAP model with a distorted camera and its images: the reader's normalised scene and downscaled
/// camera project a model point to the same pixel (divided by the downscale) as the original model.
#[test]
fn colmap_model_projects_the_same_both_ways() {
    use cairn_core::{
        Camera, CameraId, CameraModel, ImageId, Rigid3, rotation::quat_from_angle_axis,
    };
    use cairn_scene::{Image, Reconstruction};
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("images")).unwrap();
    let cam = Camera::new(
        CameraId(1),
        CameraModel::SimpleRadial,
        40,
        30,
        vec![35.0, 20.0, 15.0, 0.05],
    )
    .unwrap();
    let mut images = Vec::new();
    for k in 0..3u32 {
        let pose = Rigid3::new(
            quat_from_angle_axis(&Vector3::new(0.05 * k as f64, 0.1, 0.0)),
            Vector3::new(k as f64, 0.2, 3.0),
        );
        images.push(Image::new(
            ImageId(k + 1),
            format!("im{k}.png"),
            CameraId(1),
            pose,
            std::iter::empty(),
        ));
        write_png(
            &dir.path().join(format!("images/im{k}.png")),
            40,
            30,
            [10, 20, 30, 255],
        );
    }
    let point = Vector3::new(0.2, -0.1, 0.4);
    // No 3-D points (a track needs observations): near/far fall back to the defaults.
    let rec = Reconstruction::from_parts(vec![cam.clone()], images.clone(), Vec::new()).unwrap();
    cairn_io::colmap::write_model(
        &rec,
        &dir.path().join("sparse/0"),
        cairn_io::colmap::ModelFormat::Binary,
    )
    .unwrap();
    let d = nerf_data::read_colmap(
        dir.path(),
        &LoadOptions {
            downscale: 2,
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(d.images.len(), 3);
    for (im, orig) in d.images.iter().zip(&images) {
        assert_eq!((im.camera.width, im.camera.height), (20, 15));
        let want = cam
            .img_from_cam(&orig.cam_from_world.apply(&point))
            .unwrap()
            / 2.0;
        let p_scene = (point - d.center) * d.scale;
        let got = im
            .camera
            .img_from_cam(&im.cam_from_world.apply(&p_scene))
            .unwrap();
        assert!((got - want).norm() < 1e-9, "{got:?} vs {want:?}");
        assert_eq!(im.rgb.as_ref().unwrap().len(), 20 * 15 * 3);
    }
    assert!(d.near > 0.0 && d.far > d.near);
    // A missing image names its file.
    std::fs::remove_file(dir.path().join("images/im1.png")).unwrap();
    let e = nerf_data::read_colmap(dir.path(), &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("im1.png") && e.contains("missing"), "{e}");
}

#[test]
fn format_is_detected_from_the_folder_and_missing_data_is_named() {
    let frame = format!(
        r#"{{"camera_angle_x": 0.69, "frames": [{{"file_path": "./train/r_0", "transform_matrix": {IDENTITY}}}]}}"#
    );
    let dir = scene(&frame, &[("r_0", 4, 4)]);
    assert_eq!(Format::detect(dir.path()).unwrap(), Format::Blender);
    // The val split names the training image: it has pixels, so it is the held-out view.
    std::fs::write(dir.path().join("transforms_val.json"), &frame).unwrap();
    let split = nerf_data::read_split(dir.path(), None, &LoadOptions::default(), 8).unwrap();
    assert_eq!(split.train.images.len(), 1);
    assert_eq!(split.held_out.len(), 1);
    assert!(split.held_out[0].rgb.is_some());

    let empty = tempfile::tempdir().unwrap();
    let e = Format::detect(empty.path()).unwrap_err().to_string();
    assert!(
        e.contains(&empty.path().display().to_string()) && e.contains("transforms_train.json"),
        "{e}"
    );
    let missing = empty.path().join("no-such-dataset");
    let e = nerf_data::read_split(&missing, None, &LoadOptions::default(), 8)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no-such-dataset"), "{e}");
    assert_eq!("llff".parse::<Format>().unwrap(), Format::Llff);
    assert!("ply".parse::<Format>().unwrap_err().contains("blender"));
}

#[test]
fn llff_holds_out_every_nth_image_from_the_first() {
    let Some(dir) = cairn_testkit::data::dataset("llff-fern") else {
        return;
    };
    let opts = LoadOptions {
        downscale: 8,
        ..LoadOptions::default()
    };
    assert_eq!(Format::detect(&dir).unwrap(), Format::Llff);
    let split = nerf_data::read_split(&dir, None, &opts, 8).unwrap();
    // 20 images: 0, 8 and 16 held out.
    assert_eq!(split.train.images.len(), 17);
    let all = nerf_data::read_llff(&dir, &opts).unwrap();
    let names: Vec<_> = split.held_out.iter().map(|im| im.name.as_str()).collect();
    let want: Vec<_> = [0, 8, 16]
        .iter()
        .map(|&i| all.images[i].name.as_str())
        .collect();
    assert_eq!(names, want);
    let none = nerf_data::read_split(&dir, Some(Format::Llff), &opts, 1).unwrap();
    assert!(none.held_out.is_empty() && none.train.images.len() == 20);
}
