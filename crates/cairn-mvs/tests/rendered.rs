//! PatchMatch on rendered photos with their true cameras, against the rendered depth and normals.

use std::time::Instant;

use cairn_mvs::{
    DepthNormalMap, FusionImage, FusionMethod, FusionOptions, Gray, Intrinsics, PatchMatchOptions,
    Pyramid, StereoImage, StereoProblem, fuse,
};
use cairn_testkit::{RenderOptions, RenderScene, RenderedView, View, demo_views};

fn intrinsics(view: &View) -> Intrinsics {
    let p = &view.camera.params;
    Intrinsics {
        fx: p[0],
        fy: p[1],
        cx: p[2],
        cy: p[3],
    }
}

/// Ring neighbours: ±1 and ±2 positions.
fn sources_of(i: usize, n: usize) -> Vec<usize> {
    [n - 1, 1, n - 2, 2].iter().map(|d| (i + d) % n).collect()
}

struct Rendered {
    views: Vec<View>,
    photos: Vec<RenderedView>,
    pyramids: Vec<Pyramid>,
}

fn render(n: usize, width: u64, height: u64, levels: usize) -> Rendered {
    let scene = RenderScene::demo(3).unwrap();
    let views = demo_views(n, width, height, 0.9 * width as f64, 3, None).unwrap();
    let options = RenderOptions {
        noise_std_8bit: 1.0,
        ..RenderOptions::default()
    };
    let photos = scene.render_views(&views, &options).unwrap();
    let pyramids = photos
        .iter()
        .map(|p| Pyramid::new(Gray::from_rgb(p.width, p.height, &p.rgb), levels))
        .collect();
    Rendered {
        views,
        photos,
        pyramids,
    }
}

fn problem<'a>(r: &'a Rendered, i: usize) -> StereoProblem<'a> {
    let image = |j: usize| StereoImage {
        pyramid: &r.pyramids[j],
        intrinsics: intrinsics(&r.views[j]),
        cam_from_world: r.views[j].cam_from_world,
    };
    let truth = &r.photos[i].depth;
    let mut d: Vec<f32> = truth.iter().copied().filter(|&d| d > 0.0).collect();
    d.sort_unstable_by(f32::total_cmp);
    StereoProblem {
        reference: image(i),
        sources: sources_of(i, r.views.len())
            .into_iter()
            .map(image)
            .collect(),
        depth_range: [d[0] * 0.8, d[d.len() - 1] * 1.2],
        sparse_depths: Vec::new(),
    }
}

/// Median relative depth error where the map has a value, and the share of true pixels with a value.
fn depth_errors(map: &DepthNormalMap, truth: &RenderedView) -> (f64, f64, f64) {
    let mut errors = Vec::new();
    let mut within = 0;
    let mut truth_px = 0;
    for (&d, &t) in map.depth.iter().zip(&truth.depth) {
        if t > 0.0 {
            truth_px += 1;
        }
        if d > 0.0 && t > 0.0 {
            let e = ((d - t) / t).abs() as f64;
            errors.push(e);
            if e < 0.01 {
                within += 1;
            }
        }
    }
    errors.sort_unstable_by(f64::total_cmp);
    let median = errors.get(errors.len() / 2).copied().unwrap_or(1.0);
    (
        median,
        within as f64 / truth_px as f64,
        errors.len() as f64 / truth_px as f64,
    )
}

/// A fused point's depth in image `i` against the rendered depth at its pixel.
fn relative_depth_error(r: &Rendered, i: usize, p: &[f64; 3]) -> f64 {
    let view = &r.views[i];
    let cam = view
        .cam_from_world
        .apply(&nalgebra::Vector3::new(p[0], p[1], p[2]));
    let px = view.camera.img_from_cam(&cam).unwrap();
    let t = r.photos[i].depth_at(px.x as usize, px.y as usize) as f64;
    if t <= 0.0 {
        return 1.0;
    }
    (cam.z - t).abs() / t
}

#[test]
fn depth_maps_of_a_rendered_scene_match_the_truth() {
    let n = 8;
    let r = render(n, 480, 360, 2);
    let options = PatchMatchOptions::default();
    let t0 = Instant::now();
    let photometric: Vec<DepthNormalMap> = (0..n)
        .map(|i| problem(&r, i).photometric(&options, 7).unwrap())
        .collect();
    let t1 = Instant::now();
    for (i, map) in photometric.iter().enumerate().take(2) {
        let (median, within, cover) = depth_errors(map, &r.photos[i]);
        eprintln!(
            "photometric {i}: median rel err {median:.5}, within 1% {within:.3}, valid {cover:.3}"
        );
    }
    let geometric: Vec<DepthNormalMap> = (0..n)
        .map(|i| {
            let sources: Vec<&DepthNormalMap> = sources_of(i, n)
                .into_iter()
                .map(|j| &photometric[j])
                .collect();
            problem(&r, i)
                .geometric(&photometric[i], &sources, &options, 7)
                .unwrap()
        })
        .collect();
    let t2 = Instant::now();
    eprintln!(
        "photometric {:.2} s, geometric {:.2} s for {n} images of 480x360",
        (t1 - t0).as_secs_f64(),
        (t2 - t1).as_secs_f64()
    );
    let mut medians = Vec::new();
    for (i, map) in geometric.iter().enumerate() {
        let (median, within, cover) = depth_errors(map, &r.photos[i]);
        eprintln!(
            "geometric {i}: median rel err {median:.5}, within 1% {within:.3}, valid {cover:.3}"
        );
        medians.push(median);
        assert!(
            within > 0.65,
            "image {i}: only {within:.3} of the true pixels within 1 %"
        );
    }
    medians.sort_unstable_by(f64::total_cmp);
    assert!(
        medians[n / 2] < 0.003,
        "median relative error {}",
        medians[n / 2]
    );

    let neighbors: Vec<Vec<usize>> = (0..n).map(|i| sources_of(i, n)).collect();
    let images: Vec<FusionImage> = (0..n)
        .map(|i| FusionImage {
            width: geometric[i].width,
            height: geometric[i].height,
            intrinsics: intrinsics(&r.views[i]),
            cam_from_world: r.views[i].cam_from_world,
            depth: &geometric[i].depth,
            normals: &geometric[i].normals,
            rgb: &r.photos[i].rgb,
            neighbors: &neighbors[i],
        })
        .collect();
    let cloud = fuse(&images, &FusionOptions::default()).unwrap();
    eprintln!("fused {} points", cloud.positions.len());
    assert!(cloud.positions.len() > 20_000);
    // COLMAP's walk: fewer points, each from more pixels, all on the surface.
    let walked = fuse(
        &images,
        &FusionOptions {
            method: FusionMethod::Traversal,
            ..FusionOptions::default()
        },
    )
    .unwrap();
    eprintln!("fused by traversal {} points", walked.positions.len());
    assert!(walked.positions.len() > 5_000 && walked.positions.len() < cloud.positions.len());
    for (cloud, name) in [(&cloud, "neighbors"), (&walked, "traversal")] {
        let mut errors: Vec<f64> = cloud
            .positions
            .iter()
            .zip(&cloud.visibility)
            .map(|(p, vis)| relative_depth_error(&r, vis[0] as usize, p))
            .collect();
        errors.sort_unstable_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        eprintln!("{name}: median relative depth error of the points {median:.5}");
        assert!(median < 0.002, "{name}: {median}");
    }
}
