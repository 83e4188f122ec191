//! `cairn nerf train|render|orbit` as a user runs them, on the lego scene at a tiny size and a few steps:
//! the files each command promises, a resumed run continuing where it stopped, and bad input reported.

use std::path::Path;
use std::process::Output;

use cairn_testkit::data::dataset;

mod common;
use common::{cairn, text};

fn train(data: &Path, out: &Path, model: &str, steps: &str, extra: &[&str]) -> Output {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
        &"nerf",
        &"train",
        &"--data",
        &data,
        &"--out",
        &out,
        &"--model",
        &model,
        &"--downscale",
        &"16",
        &"--steps",
        &steps,
        &"--batch-rays",
        &"64",
        &"--n-coarse",
        &"8",
        &"--n-fine",
        &"8",
        &"--val-every",
        &"2",
        &"--ckpt-every",
        &"2",
        &"--threads",
        &"2",
    ];
    for e in extra {
        args.push(e);
    }
    cairn(&args)
}

/// `cairn nerf mesh` of the checkpoint in `out` at 24³ into `ply`.
fn nerf_mesh(out: &Path, ply: &Path, threshold: &str) -> Output {
    cairn(&[
        &"nerf",
        &"mesh",
        &"--checkpoint",
        &out.join("checkpoint.bin"),
        &"--out",
        &ply,
        &"--resolution",
        &"24",
        &"--density-threshold",
        &threshold,
    ])
}

/// `cairn nerf orbit` of the checkpoint in `out` into `gif`, with the options in `extra`.
fn orbit(
    out: &Path,
    gif: &Path,
    frames: &str,
    size: &str,
    extra: &[&dyn AsRef<std::ffi::OsStr>],
) -> Output {
    let ckpt = out.join("checkpoint.bin");
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
        &"nerf",
        &"orbit",
        &"--checkpoint",
        &ckpt,
        &"--out",
        &gif,
        &"--frames",
        &frames,
        &"--size",
        &size,
    ];
    args.extend_from_slice(extra);
    cairn(&args)
}

/// `cairn nerf render` of the checkpoint in `out` into `dest`, with the cameras and options in `extra`.
fn render(out: &Path, dest: &Path, extra: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let ckpt = out.join("checkpoint.bin");
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> =
        vec![&"nerf", &"render", &"--checkpoint", &ckpt, &"--out", &dest];
    args.extend_from_slice(extra);
    cairn(&args)
}

/// `cairn nerf render` of lego's test views that have images, which must succeed.
fn render_test_views(lego: &Path, out: &Path, dest: &Path) {
    let test_views = lego.join("transforms_test.json");
    let o = render(
        out,
        dest,
        &[&"--cameras", &test_views, &"--with-images-only"],
    );
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn train_resume_render_and_orbit_the_vanilla_field() {
    let Some(lego) = dataset("nerf-synthetic-lego") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("vanilla");
    let o = train(&lego, &out, "vanilla", "4", &[]);
    assert!(o.status.success(), "{}", text(&o));
    for f in [
        "config.json",
        "checkpoint.bin",
        "progress.csv",
        "val/step_000002.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing\n{}", text(&o));
    }
    // Started again with more steps: it continues from the checkpoint, not from scratch.
    let o = train(&lego, &out, "vanilla", "6", &["--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("resumed from") && t.contains("step 4"), "{t}");
    assert!(t.contains("step 6"), "{t}");

    let renders = tmp.path().join("renders");
    render_test_views(&lego, &out, &renders);
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(renders.join("metrics.json")).unwrap())
            .unwrap();
    let psnr = m["mean_psnr"].as_f64().unwrap();
    assert!(psnr.is_finite() && psnr > 0.0, "{m}");
    assert!(!m["frames"].as_array().unwrap().is_empty());
    assert_eq!(m["checkpoint_step"], 6);
    // Held-out views by dataset are for LLFF and COLMAP data; a Blender scene names its transforms file.
    let o = render(&out, &renders, &[&"--data", &lego]);
    assert!(!o.status.success());
    assert!(text(&o).contains("pass --cameras"), "{}", text(&o));

    // Zero frames would make a GIF that no reader opens: refused, nothing written.
    let empty = tmp.path().join("empty.gif");
    let o = orbit(&out, &empty, "0", "16", &[]);
    assert!(!o.status.success());
    assert!(text(&o).contains("frames"), "{}", text(&o));
    assert!(!empty.exists());

    let gif = tmp.path().join("orbit.gif");
    let o = orbit(&out, &gif, "2", "16", &[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(std::fs::read(&gif).unwrap().starts_with(b"GIF8"));

    // A mesh of the barely trained field's density, at the first of these densities that it crosses
    // inside the box: a coloured PLY mesh with normals inside the box sampled.
    let ply = tmp.path().join("mesh.ply");
    let o = ["0.01", "0.1", "1", "10", "100"]
        .iter()
        .map(|t| nerf_mesh(&out, &ply, t))
        .find(|o| o.status.success())
        .expect("the field crosses one of the densities");
    let m = cairn_io::ply::read_mesh_ply(&ply).unwrap();
    assert!(!m.faces.is_empty() && m.colors.is_some() && m.normals.is_some());
    // "… grid over [-B, B]³ …": every vertex inside the box sampled.
    let said = text(&o);
    let bound: f64 = said
        .split("over [-")
        .nth(1)
        .and_then(|r| r.split(',').next())
        .and_then(|b| b.parse().ok())
        .unwrap_or_else(|| panic!("no box in {said}"));
    assert!(
        m.positions
            .iter()
            .flatten()
            .all(|v| v.abs() <= bound * (1.0 + 1e-6))
    );
}

#[test]
fn the_hash_grid_field_trains_and_renders_from_the_command_line() {
    let Some(lego) = dataset("nerf-synthetic-lego") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("hash");
    let budget = ["--samples-per-step", "4096"];
    let o = train(&lego, &out, "hash", "2", &budget);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("4096 samples per step marched through a 128³ × 1 occupancy grid"),
        "{}",
        text(&o)
    );
    let cfg = std::fs::read_to_string(out.join("config.json")).unwrap();
    for want in [
        "\"model\": \"hash\"",
        "\"sampler\": \"occupancy\"",
        // Lego's PNGs have alpha: each ray trains on a random background.
        "\"random_background\": true",
    ] {
        assert!(cfg.contains(want), "{want} not in {cfg}");
    }
    // Resuming restores the occupancy grid with the parameters.
    let resumed = [&budget[..], &["--resume"]].concat();
    let o = train(&lego, &out, "hash", "4", &resumed);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("step 4"), "{}", text(&o));
    let renders = tmp.path().join("renders");
    render_test_views(&lego, &out, &renders);
    assert!(renders.join("metrics.json").is_file());
    let gif = tmp.path().join("orbit.gif");
    let o = orbit(&out, &gif, "1", "8", &[]);
    assert!(o.status.success(), "{}", text(&o));
    // Around the training cameras instead of the origin.
    let o = orbit(&out, &gif, "1", "8", &[&"--data", &lego]);
    assert!(o.status.success(), "{}", text(&o));
    // A mesh of the field's density: four steps leave the occupancy grid empty, which is said so, and
    // nothing is written.
    let ply = tmp.path().join("mesh.ply");
    let o = nerf_mesh(&out, &ply, "25");
    assert!(!o.status.success());
    assert!(
        text(&o).contains("no surface at this density"),
        "{}",
        text(&o)
    );
    assert!(!ply.exists());
    let o = nerf_mesh(&out, &ply, "0");
    assert!(!o.status.success());
    assert!(text(&o).contains("density_threshold"), "{}", text(&o));
    // The hash field with NeRF's coarse and fine passes instead.
    let o = train(
        &lego,
        &tmp.path().join("hier"),
        "hash",
        "2",
        &["--sampler", "hierarchical"],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("24 samples per ray"), "{}", text(&o));
}

/// `--shared-field`: one field's parameters, 8 + 8 evaluations per ray; a resumed run must say it again,
/// and rendering may use more samples than training.
#[test]
fn one_field_for_both_passes_trains_resumes_and_renders_with_more_samples() {
    let Some(lego) = dataset("nerf-synthetic-lego") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (shared, two) = (tmp.path().join("shared"), tmp.path().join("two"));
    let o = train(&lego, &shared, "vanilla", "2", &["--shared-field"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("16 samples per ray"), "{}", text(&o));
    let o = train(&lego, &two, "vanilla", "2", &[]);
    assert!(text(&o).contains("24 samples per ray"), "{}", text(&o));
    let size = |d: &Path| std::fs::metadata(d.join("checkpoint.bin")).unwrap().len();
    // Parameters, Adam's two moments: half of the two-field checkpoint, give or take the header.
    assert!(
        size(&shared) * 2 < size(&two) + 4096,
        "{} vs {}",
        size(&shared),
        size(&two)
    );

    // A resumed run is the same command again: without the flag it is refused, naming the difference.
    let o = train(&lego, &shared, "vanilla", "4", &["--resume"]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("one field for both passes"),
        "{}",
        text(&o)
    );
    let o = train(
        &lego,
        &shared,
        "vanilla",
        "4",
        &["--resume", "--shared-field"],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("step 4"), "{}", text(&o));
    assert!(text(&o).contains("16 samples per ray"), "{}", text(&o));
    let cfg = std::fs::read_to_string(shared.join("config.json")).unwrap();
    assert!(cfg.contains("\"shared_field\": true"), "{cfg}");

    let renders = tmp.path().join("renders");
    let test_views = lego.join("transforms_test.json");
    let o = render(
        &shared,
        &renders,
        &[
            &"--cameras",
            &test_views,
            &"--with-images-only",
            &"--n-coarse",
            &"16",
            &"--n-fine",
            &"32",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(renders.join("metrics.json").is_file());
}

#[test]
fn bad_input_is_a_message_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("no-such-dataset");
    let o = train(&missing, &tmp.path().join("o"), "vanilla", "1", &[]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("no-such-dataset") && !t.contains("panicked"),
        "{t}"
    );

    let Some(lego) = dataset("nerf-synthetic-lego") else {
        return;
    };
    let o = train(&lego, &tmp.path().join("o2"), "nosuch", "1", &[]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("unknown model") && !t.contains("panicked"),
        "{t}"
    );

    let bad = tmp.path().join("bad.bin");
    std::fs::write(&bad, b"not a checkpoint").unwrap();
    let o = cairn(&[
        &"nerf",
        &"orbit",
        &"--checkpoint",
        &bad,
        &"--out",
        &tmp.path().join("x.gif"),
    ]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("bad.bin") && !t.contains("panicked"), "{t}");
}
