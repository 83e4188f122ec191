//! The dense and surface stages on rendered photos, end to end: reconstruct, then `dense`, `mesh` (both
//! methods) and `texture`, scored against the rendered surface and held-out photos; a second run keeps
//! every map; a lost map is computed again to the same cloud; bad workspaces are refused with the file
//! named.

use cairn_core::{NoProgress, Rigid3};
use cairn_io::colmap::{ModelFormat, read_model, write_model};
use cairn_pipeline::demo::{PhotoDemoOptions, photo_demo};
use cairn_pipeline::dense::{DenseWorkspace, MapKind};
use cairn_pipeline::mesh::{MeshMethod, MeshOptions, TextureStageOptions, mesh, texture};
use cairn_pipeline::{DenseOptions, PipelineError, Workspace, dense};
use cairn_scene::{Image, Reconstruction};

fn demo_options() -> PhotoDemoOptions {
    // The demo's photos (smaller ones register fewer images), depth maps at 480 × 360.
    PhotoDemoOptions {
        dense: Some(DenseOptions {
            max_image_size: 480,
            ..DenseOptions::default()
        }),
        ..PhotoDemoOptions::default()
    }
}

#[test]
fn dense_cloud_of_rendered_photos_matches_the_surface_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let workspace = Workspace::create(dir.path()).unwrap();
    let t = std::time::Instant::now();
    let report = photo_demo(&workspace, &demo_options(), &NoProgress).unwrap();
    eprintln!("{report}");
    eprintln!("demo with dense: {:.1} s", t.elapsed().as_secs_f64());
    assert!(report.kept_its_promise());
    let d = report.dense.as_ref().expect("the demo ran the dense stage");
    let at_1pct = d.scores[1];
    assert!(at_1pct.f1 >= 0.9, "F1 at 1 %: {at_1pct:?}");
    assert!(
        d.median_depth_error <= 0.003,
        "median depth error {}",
        d.median_depth_error
    );
    assert!(
        d.report
            .images
            .iter()
            .all(|i| i.skipped.is_none() && !i.reused)
    );

    // The layout COLMAP's tools read.
    let out = DenseWorkspace {
        root: workspace.dense(0),
    };
    let first = &d.report.images[0].name;
    for kind in [MapKind::Photometric, MapKind::Geometric] {
        assert!(out.depth_map(first, kind).is_file());
        assert!(out.normal_map(first, kind).is_file());
    }
    for f in [
        "stereo/patch-match.cfg",
        "stereo/fusion.cfg",
        "fused.ply",
        "fused.ply.vis",
    ] {
        assert!(out.root.join(f).is_file(), "{f}");
    }
    let model = read_model(&out.sparse()).unwrap();
    assert!(
        model
            .cameras()
            .all(|c| c.model == cairn_core::CameraModel::Pinhole)
    );
    let vis = cairn_io::colmap::read_fusion_visibility(&out.fused_visibility()).unwrap();
    assert_eq!(vis.len(), d.report.num_points);
    assert!(vis.iter().all(|v| v.len() >= 3));
    assert!(
        workspace
            .report()
            .join("depth")
            .join(format!("{first}.png"))
            .is_file()
    );

    // Surfaces: both meshes lie on the rendered surface and cover it; the Poisson mesh is edge-manifold
    // (marching cubes' promise; the Delaunay cut may pinch two sheets at an edge);
    // the texture beats the vertex colours in photos it was not made from.
    let s = d.surfaces.as_ref().expect("the demo meshed and textured");
    for m in &s.meshes {
        let at_1pct = m.scores[1];
        assert!(at_1pct.f1 >= 0.9, "{:?}: F1 at 1 %: {at_1pct:?}", m.method);
        assert!(
            m.chamfer.chamfer <= 0.005 * d.extent,
            "{:?}: Chamfer {:?} of extent {}",
            m.method,
            m.chamfer,
            d.extent
        );
        if m.method == MeshMethod::Poisson {
            assert_eq!(m.topology.non_manifold_edges, 0);
        }
    }
    let held_out = s
        .texture
        .held_out
        .as_ref()
        .expect("scored in held-out photos");
    let vertex_db = held_out.psnr_vertex_colors_db.expect("Poisson has colours");
    assert!(
        held_out.psnr_textured_db > vertex_db,
        "textured {} dB, vertex colours {vertex_db} dB",
        held_out.psnr_textured_db
    );
    let dense_dir = DenseWorkspace {
        root: workspace.dense(0),
    };
    let poisson = cairn_io::ply::read_mesh_ply(&dense_dir.mesh(MeshMethod::Poisson)).unwrap();
    assert_eq!(poisson.faces.len(), s.meshes[0].faces);
    let delaunay = cairn_io::ply::read_mesh_ply(&dense_dir.mesh(MeshMethod::Delaunay)).unwrap();
    assert_eq!(delaunay.faces.len(), s.meshes[1].faces);
    let obj = cairn_io::obj::read_obj(&dense_dir.textured_obj()).unwrap();
    let glb = cairn_io::glb::read_glb(&dense_dir.textured_glb()).unwrap();
    assert_eq!(obj.faces.len(), delaunay.faces.len());
    assert_eq!(glb.faces.len(), delaunay.faces.len());
    assert_eq!(obj.pages, glb.pages);
    for side in ["front", "back"] {
        for name in ["mesh-poisson", "mesh-delaunay", "mesh-textured"] {
            let png = workspace.report().join(format!("{name}-{side}.png"));
            assert!(png.is_file(), "{}", png.display());
        }
    }
    // No dense cloud, no mesh: each refused with the file named.
    let bare = tempfile::tempdir().unwrap();
    let bare_ws = Workspace::create(bare.path()).unwrap();
    let err = mesh(&bare_ws, &MeshOptions::default(), &NoProgress).unwrap_err();
    assert!(matches!(err, PipelineError::NoDenseCloud { .. }), "{err}");
    assert!(err.to_string().contains("fused.ply"), "{err}");
    let err = texture(&bare_ws, &TextureStageOptions::default(), &NoProgress).unwrap_err();
    assert!(matches!(err, PipelineError::NoMesh { .. }), "{err}");
    assert!(err.to_string().contains("meshed-poisson.ply"), "{err}");

    // Started again: every map is kept, the same cloud comes out. (The demo runs dense with its seed.)
    let options = DenseOptions {
        seed: demo_options().seed,
        ..demo_options().dense.unwrap()
    };
    let again = dense(&workspace.images(), &workspace, &options, &NoProgress).unwrap();
    assert!(again.report.images.iter().all(|i| i.reused));
    assert_eq!(again.report.num_points, d.report.num_points);

    // A lost map is computed again, to the same cloud (the photometric maps it starts from are on disk).
    std::fs::remove_file(out.depth_map(first, MapKind::Geometric)).unwrap();
    let redone = dense(&workspace.images(), &workspace, &options, &NoProgress).unwrap();
    assert!(!redone.report.images[0].reused);
    assert!(redone.report.images[1..].iter().all(|i| i.reused));
    assert_eq!(redone.report.num_points, d.report.num_points);
    assert_eq!(redone.cloud.positions, again.cloud.positions);

    // Bad inputs, each refused with the file named.
    let images = workspace.images();
    let empty = tempfile::tempdir().unwrap();
    let err = dense(&images, &Workspace::at(empty.path()), &options, &NoProgress).unwrap_err();
    assert!(matches!(err, PipelineError::NoModel { .. }), "{err}");
    assert!(err.to_string().contains("sparse/0"), "{err}");

    let photos = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(&images).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, photos.path().join(path.file_name().unwrap())).unwrap();
    }
    let missing = photos.path().join(first);
    std::fs::remove_file(&missing).unwrap();
    let err = dense(photos.path(), &workspace, &options, &NoProgress).unwrap_err();
    assert!(err.to_string().contains(first.as_str()), "{err}");
    image::RgbImage::new(100, 80).save(&missing).unwrap();
    let err = dense(photos.path(), &workspace, &options, &NoProgress).unwrap_err();
    assert!(err.to_string().contains("100x80"), "{err}");
    assert!(err.to_string().contains(first.as_str()), "{err}");

    // A model of one image.
    let one = tempfile::tempdir().unwrap();
    let one_ws = Workspace::create(one.path()).unwrap();
    let sparse = read_model(&workspace.sparse(0)).unwrap();
    let camera = sparse.cameras().next().unwrap().clone();
    let mut single = Reconstruction::new();
    let camera_id = camera.id;
    single.add_camera(camera).unwrap();
    single
        .add_image(Image::new(
            cairn_core::ImageId(1),
            first.clone(),
            camera_id,
            Rigid3::identity(),
            std::iter::empty(),
        ))
        .unwrap();
    write_model(&single, &one_ws.sparse(0), ModelFormat::Binary).unwrap();
    let err = dense(&images, &one_ws, &options, &NoProgress).unwrap_err();
    assert!(err.to_string().contains("1 registered image"), "{err}");
}
