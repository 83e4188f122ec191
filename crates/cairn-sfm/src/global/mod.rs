//! The global mapper (GLOMAP's pipeline): the view graph from the verified pairs, cleaned by the loop
//! consistency of rotations ([`view_graph`]); every rotation at once ([`rotation`]); every camera centre
//! and point at once from those rotations ([`positioning`]); then the model is handed to the shared
//! bundle adjustment, filtering and retriangulation ([`crate::builder`]) that the incremental mapper's
//! final rounds use too.

mod cg;
mod positioning;
mod rotation;
mod view_graph;

use std::collections::{BTreeMap, HashMap};

use cairn_core::{ImageId, Progress, Rigid3};
use cairn_scene::TrackElement;
use nalgebra::{UnitQuaternion, Vector3};
use tracing::{info, warn};

use crate::SfmError;
use crate::builder::ModelBuilder;
use crate::mapper::Lap;
use crate::prepare::{Lookup, VerifiedPair};
use crate::summary::{GlobalReport, PhaseSeconds, SfmSummary};
use positioning::{PositioningOptions, Ray, position};
use rotation::{RotationOptions, average, edge_error_rad};

/// Builds the model into `builder` (whose images are all unregistered): every image of the largest
/// consistent part of the view graph is registered at once. Returns why each other image was not.
pub(crate) fn build(
    builder: &mut ModelBuilder<'_>,
    verified: &mut [VerifiedPair],
    lookup: &Lookup<'_>,
    summary: &mut SfmSummary,
    seconds: &mut PhaseSeconds,
    clock: &mut Lap,
    progress: &dyn Progress,
) -> Result<BTreeMap<ImageId, String>, SfmError> {
    let opts = builder.opts;
    let g = &opts.global;
    let all_images: Vec<ImageId> = builder.rec.images().map(|i| i.id()).collect();
    let mut failures: BTreeMap<ImageId, String> = BTreeMap::new();
    let fail_all = |failures: &mut BTreeMap<ImageId, String>, reason: &str| {
        for &id in &all_images {
            failures.entry(id).or_insert_with(|| reason.to_string());
        }
    };
    let mut report = GlobalReport::default();

    // ---- view graph ----
    let mut graph = view_graph::build(verified, lookup, opts);
    report.num_view_graph_pairs = graph.edges.len() + graph.num_triplet_rejected;
    report.num_triplet_rejected_pairs = graph.num_triplet_rejected;
    for &id in &all_images {
        if graph.images.binary_search(&id).is_err() {
            failures.insert(
                id,
                format!(
                    "in no pair with a relative pose and at least {} inliers",
                    g.min_pair_inliers
                ),
            );
        }
    }
    let component = graph.largest_component();
    let not_connected: Vec<ImageId> = (0..graph.images.len())
        .filter(|n| component.binary_search(n).is_err())
        .map(|n| graph.images[n])
        .collect();
    graph.restrict(&component);

    // ---- rotation averaging, then again without the pairs that disagree ----
    let rotation_options = RotationOptions {
        max_iterations: g.rotation_max_iterations,
        loss_scale_rad: g.rotation_loss_scale_deg.to_radians(),
    };
    let mut averaged = None;
    for _ in 0..2 {
        if graph.images.len() < 2 {
            break;
        }
        let root = best_connected(&graph);
        let a = average(&graph, root, &rotation_options);
        report.rotation_iterations += a.iterations;
        let max_error = g.max_rotation_error_deg.to_radians();
        let before = graph.edges.len();
        let keep: Vec<bool> = (0..before)
            .map(|k| edge_error_rad(&graph, &a.rotations, k) <= max_error)
            .collect();
        let rejected = graph.retain_edges(&keep);
        report.num_rotation_rejected_pairs += rejected;
        averaged = Some(a);
        if rejected == 0 {
            break;
        }
        // Rejected pairs may cut images off: keep the largest part and average once more.
        let component = graph.largest_component();
        let rotations = averaged
            .as_ref()
            .map(|a| a.rotations.clone())
            .unwrap_or_default();
        for n in (0..graph.images.len()).filter(|n| component.binary_search(n).is_err()) {
            failures.insert(
                graph.images[n],
                "its pairs disagree with the averaged rotations".into(),
            );
        }
        graph.restrict(&component);
        averaged = Some(rotation::Averaged {
            rotations: component.iter().map(|&n| rotations[n]).collect(),
            iterations: 0,
        });
    }
    for id in not_connected {
        failures.entry(id).or_insert_with(|| {
            "not connected to the largest part of the view graph (a separate model)".into()
        });
    }
    seconds.rotation_averaging = clock.lap();
    if progress.stop_requested() {
        return Err(SfmError::Interrupted);
    }
    let Some(averaged) = averaged.filter(|_| graph.images.len() >= 2) else {
        fail_all(
            &mut failures,
            "the view graph has fewer than two connected images",
        );
        summary.global = Some(report);
        return Ok(failures);
    };
    let rotations = averaged.rotations;
    let residuals: Vec<f64> = (0..graph.edges.len())
        .map(|k| edge_error_rad(&graph, &rotations, k).to_degrees())
        .collect();
    report.rotation_residual_median_deg = median(&residuals);
    report.rotation_residual_max_deg = residuals.iter().copied().fold(0.0, f64::max);
    report.num_connected_images = graph.images.len();
    report.num_independent_loops = (graph.edges.len() + 1).saturating_sub(graph.images.len());
    if report.num_independent_loops == 0 {
        warn!(
            images = graph.images.len(),
            "the view graph is a tree (a chain of pairs?): no loop checks its rotations, which drift along it"
        );
    }
    let widest = graph
        .edges
        .iter()
        .map(|e| e.median_tri_angle_deg)
        .fold(0.0, f64::max);
    if widest < opts.init_min_tri_angle_deg {
        fail_all(
            &mut failures,
            &format!(
                "no pair of the view graph has a median triangulation angle of {}° or more (the widest has \
                 {widest:.2}°): without a baseline (a camera that only turned) positions cannot be found",
                opts.init_min_tri_angle_deg
            ),
        );
        summary.global = Some(report);
        return Ok(failures);
    }
    info!(
        images = graph.images.len(),
        pairs = graph.edges.len(),
        triplet_rejected = report.num_triplet_rejected_pairs,
        rotation_rejected = report.num_rotation_rejected_pairs,
        residual_median_deg = report.rotation_residual_median_deg,
        "rotations averaged"
    );

    // ---- global positioning on a subset of the tracks ----
    let node_of: HashMap<ImageId, usize> = graph
        .images
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i))
        .collect();
    let chosen = choose_tracks(builder, &node_of, g.positioning_max_tracks_per_image);
    let mut rays = Vec::new();
    let mut ray_nodes = Vec::new();
    let mut points_used = 0;
    for &t in &chosen {
        let start = rays.len();
        for &(image, k) in &builder.tracks.tracks[t] {
            let Some(&node) = node_of.get(&image) else {
                continue;
            };
            let Some(xy) = builder
                .rec
                .image(image)
                .and_then(|i| i.point2d(k))
                .map(|p| p.xy)
            else {
                continue;
            };
            let Some(xn) = lookup.camera(image).and_then(|c| c.cam_from_img(&xy)) else {
                continue;
            };
            let in_cam = Vector3::new(xn.x, xn.y, 1.0).normalize();
            rays.push(Ray {
                camera: node,
                point: points_used,
                direction: rotations[node].inverse() * in_cam,
            });
            ray_nodes.push((image, k));
        }
        if rays.len() - start >= 2 {
            points_used += 1;
        } else {
            rays.truncate(start);
            ray_nodes.truncate(start);
        }
    }
    report.positioning_tracks = points_used;
    report.positioning_observations = rays.len();
    // Centres start from the spanning tree of the view graph, each pair's baseline taken as one: a
    // random start (GLOMAP's) folds long sequences (on a 1000-image street, rotations up to 28° off
    // after bundle adjustment); chained directions give the sequence's shape, and positioning then
    // fixes the baselines' lengths.
    let root = best_connected(&graph);
    let mut centers = vec![Vector3::zeros(); graph.images.len()];
    for (k, from, to) in graph.spanning_tree(root) {
        centers[to] = centers[from] + rotations[from].inverse() * graph.center_direction(k, from);
    }
    let positioned = position(
        graph.images.len(),
        points_used,
        &rays,
        &PositioningOptions {
            initial_centers: Some(centers),
            max_iterations: g.positioning_max_iterations,
            loss_scale: g.positioning_loss_scale,
            seed: opts.seed,
        },
        &|| progress.stop_requested(),
    )
    .ok_or(SfmError::Interrupted)?;
    report.positioning_iterations = positioned.iterations;
    let angles_deg: Vec<f64> = positioned
        .angles_rad
        .iter()
        .map(|a| a.to_degrees())
        .collect();
    report.positioning_median_angle_deg = median(&angles_deg);
    info!(
        tracks = points_used,
        observations = rays.len(),
        iterations = positioned.iterations,
        median_angle_deg = report.positioning_median_angle_deg,
        "cameras and points positioned"
    );
    seconds.global_positioning = clock.lap();
    let median = report.positioning_median_angle_deg;
    if median.is_nan() || median > g.positioning_max_angle_deg {
        fail_all(
            &mut failures,
            &format!(
                "global positioning did not converge: the median angle between a ray and its point is {:.2}° \
                 (at most {}° expected)",
                report.positioning_median_angle_deg, g.positioning_max_angle_deg
            ),
        );
        summary.global = Some(report);
        return Ok(failures);
    }

    // ---- the model: every positioned image registered, the positioned points kept where they agree ----
    for (node, &id) in graph.images.iter().enumerate() {
        let rotation = UnitQuaternion::from_rotation_matrix(&rotations[node]);
        let center = positioned.centers[node];
        builder
            .rec
            .set_pose(id, Rigid3::new(rotation, -(rotation * center)));
        builder.rec.register_image(id)?;
        failures.remove(&id);
    }
    let max_angle = g.positioning_max_angle_deg;
    let mut start = 0;
    while start < rays.len() {
        let point = rays[start].point;
        let mut end = start;
        while end < rays.len() && rays[end].point == point {
            end += 1;
        }
        let track: Vec<TrackElement> = (start..end)
            .filter(|&o| angles_deg[o] <= max_angle)
            .map(|o| TrackElement::new(ray_nodes[o].0, ray_nodes[o].1))
            .collect();
        if track.len() >= 2 {
            let color = builder.color(ray_nodes[start]);
            builder
                .rec
                .add_point3d(positioned.points[point], color, track)?;
        }
        start = end;
    }
    // The gauge: the best-connected image (the spanning tree's root) and its strongest neighbour.
    let partner = graph
        .edges
        .iter()
        .filter(|e| e.a == root || e.b == root)
        .max_by_key(|e| e.num_inliers)
        .map(|e| if e.a == root { e.b } else { e.a });
    builder.gauge = partner.map(|p| (graph.images[root], graph.images[p]));
    progress.advance_to(graph.images.len() as u64);

    // ---- the shared final rounds adjust it ----
    // The positioned points keep every observation within `positioning_max_angle_deg` of its ray.
    // Where the rotations were averaged over loops, the model is good to a fraction of a pixel and
    // the observations beyond the filter's threshold are wrong matches: they go before the first
    // adjustment, which then converges in fewer steps (templeRing: 1.5 → 0.9 s of mapping). Without a
    // loop (a chain of pairs) the rotations drift, pixels are far off until bundle adjustment has
    // moved the poses, and a pixel filter would take the observations that can move them.
    // Retriangulation first, so that the first adjustment has every track.
    if report.num_independent_loops > 0 {
        builder.filter(None)?;
    }
    let (created, _) = builder.retriangulate()?;
    info!(
        positioned = builder.rec.num_points3d() - created,
        created, "positioned model triangulated"
    );
    seconds.global_ba = clock.lap();
    summary.registered_images = graph.images.iter().map(|&id| lookup.name(id)).collect();
    summary.global = Some(report);
    Ok(failures)
}

/// The node with the most inliers over its pairs (the lowest index on a tie).
fn best_connected(graph: &view_graph::ViewGraph) -> usize {
    let mut support = vec![0usize; graph.images.len()];
    for e in &graph.edges {
        support[e.a] += e.num_inliers;
        support[e.b] += e.num_inliers;
    }
    (0..support.len())
        .max_by(|&x, &y| support[x].cmp(&support[y]).then(y.cmp(&x)))
        .unwrap_or(0)
}

/// Tracks for positioning: those with at least two observations in positioned images, the longest
/// first, each taken while one of its images has fewer than `per_image` tracks.
fn choose_tracks(
    builder: &ModelBuilder<'_>,
    node_of: &HashMap<ImageId, usize>,
    per_image: usize,
) -> Vec<usize> {
    let length = |t: usize| {
        builder.tracks.tracks[t]
            .iter()
            .filter(|n| node_of.contains_key(&n.0))
            .count()
    };
    let mut candidates: Vec<(usize, usize)> = (0..builder.tracks.len())
        .map(|t| (t, length(t)))
        .filter(|&(_, n)| n >= 2)
        .collect();
    candidates.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut count = vec![0usize; node_of.len()];
    let mut chosen = Vec::new();
    for (t, _) in candidates {
        let nodes: Vec<usize> = builder.tracks.tracks[t]
            .iter()
            .filter_map(|n| node_of.get(&n.0).copied())
            .collect();
        if nodes.iter().any(|&n| count[n] < per_image) {
            for n in nodes {
                count[n] += 1;
            }
            chosen.push(t);
        }
    }
    chosen.sort();
    chosen
}

fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}
