//! Synthetic scenes from `cairn-testkit`: a perturbed scene converges back to the truth; results are the
//! same for any thread count; constant blocks stay put; a problem with nothing to optimise says so.

use std::collections::HashMap;

use cairn_core::{CameraId, CameraModel, ImageId};
use cairn_optim::{
    BundleProblem, IntrinsicsGroups, IntrinsicsId, LinearSolverType, Loss, PointId, PoseId,
    SolverOptions, Termination, solve,
};
use cairn_scene::Reconstruction;
use cairn_testkit::{CameraLayout, Perturbation, SceneConfig, SyntheticScene, compare, perturb};

struct Built {
    problem: BundleProblem,
    images: Vec<ImageId>,
    points: Vec<cairn_core::Point3DId>,
}

/// The problem of a reconstruction: one pose per registered image, intrinsics per camera (held constant
/// unless `refine_intrinsics`), one point per 3-D point, one residual per track element. The gauge is
/// fixed by the first pose and the x coordinate of the second pose's translation.
fn build(rec: &Reconstruction, refine_intrinsics: bool) -> Built {
    let mut problem = BundleProblem::new();
    let mut cams: HashMap<CameraId, IntrinsicsId> = HashMap::new();
    for cam in rec.cameras() {
        let id = problem.add_intrinsics(cam.model, &cam.params).unwrap();
        let groups = if refine_intrinsics {
            IntrinsicsGroups::DEFAULT
        } else {
            IntrinsicsGroups::NONE
        };
        problem.set_intrinsics_free(id, groups).unwrap();
        cams.insert(cam.id, id);
    }
    let mut poses: HashMap<ImageId, (PoseId, IntrinsicsId)> = HashMap::new();
    let mut images = Vec::new();
    for image in rec.registered_images() {
        let id = problem.add_pose(image.cam_from_world).unwrap();
        poses.insert(image.id(), (id, cams[&image.camera_id()]));
        images.push(image.id());
    }
    problem.set_pose_constant(PoseId(0), true).unwrap();
    problem
        .set_translation_coordinate_constant(PoseId(1), 0, true)
        .unwrap();
    let mut points = Vec::new();
    for (pid, point) in rec.points3d() {
        let id = problem.add_point(point.xyz).unwrap();
        points.push(pid);
        for el in point.track() {
            let (pose, cam) = poses[&el.image_id];
            let xy = rec
                .image(el.image_id)
                .unwrap()
                .point2d(el.point2d_idx)
                .unwrap()
                .xy;
            problem.add_observation(pose, cam, id, xy).unwrap();
        }
    }
    Built {
        problem,
        images,
        points,
    }
}

fn write_back(built: &Built, rec: &mut Reconstruction) {
    for (i, &image) in built.images.iter().enumerate() {
        rec.set_pose(image, built.problem.pose(PoseId(i as u32)).unwrap());
    }
    for (i, &pid) in built.points.iter().enumerate() {
        if let Some((xyz, _, _)) = rec.point3d_attrs_mut(pid) {
            *xyz = built.problem.point(PointId(i as u32)).unwrap();
        }
    }
}

fn scene(model: CameraModel, noise_px: f64, seed: u64) -> SyntheticScene {
    SyntheticScene::generate(&SceneConfig {
        num_points: 300,
        num_cameras: 8,
        layout: CameraLayout::Ring,
        camera_model: model,
        noise_px,
        seed,
        ..SceneConfig::default()
    })
    .unwrap()
}

#[test]
fn perturbed_scene_converges_to_the_truth() {
    for (model, solver) in [
        (CameraModel::Pinhole, LinearSolverType::DenseSchur),
        (CameraModel::SimpleRadial, LinearSolverType::SparseSchur),
        (CameraModel::OpenCv, LinearSolverType::IterativeSchur),
    ] {
        let scene = scene(model, 0.0, 3);
        let start = perturb(
            &scene.truth,
            &Perturbation {
                rotation_deg: 2.0,
                center_offset: 0.05,
                point_offset: 0.05,
            },
            11,
        );
        let mut built = build(&start, false);
        // The gauge: the first pose and one coordinate of the second from the truth.
        let truth_built = build(&scene.truth, false);
        built
            .problem
            .set_pose(PoseId(0), truth_built.problem.pose(PoseId(0)).unwrap())
            .unwrap();
        let mut pose1 = built.problem.pose(PoseId(1)).unwrap();
        pose1.translation.x = truth_built.problem.pose(PoseId(1)).unwrap().translation.x;
        built.problem.set_pose(PoseId(1), pose1).unwrap();

        let options = SolverOptions {
            linear_solver: solver,
            function_tolerance: 1e-12,
            ..SolverOptions::default()
        };
        let summary = solve(&mut built.problem, &options, |_| {}).unwrap();
        assert!(summary.usable, "{model}: {}", summary.message);
        assert_eq!(summary.linear_solver, solver);
        assert!(
            summary.final_cost < 1e-12 * summary.initial_cost.max(1.0),
            "{model} {solver}: {summary:?}"
        );
        let mut estimate = start.clone();
        write_back(&built, &mut estimate);
        let cmp = compare(&estimate, &scene.truth).unwrap();
        assert!(cmp.max_rotation_error_deg < 1e-6, "{model}: {cmp:?}");
        assert!(cmp.max_relative_center_error < 1e-7, "{model}: {cmp:?}");
        // With the gauge fixed to the truth, the points are the true points.
        for (i, &pid) in built.points.iter().enumerate() {
            let got = built.problem.point(PointId(i as u32)).unwrap();
            let want = scene.truth.point3d(pid).unwrap().xyz;
            assert!((got - want).norm() < 1e-6, "{model}: point {pid:?}");
        }
    }
}

#[test]
fn noisy_scene_with_intrinsics_and_robust_loss() {
    let scene = scene(CameraModel::SimpleRadial, 0.5, 5);
    let start = perturb(
        &scene.truth,
        &Perturbation {
            rotation_deg: 1.0,
            center_offset: 0.02,
            point_offset: 0.02,
        },
        2,
    );
    for loss in [
        Loss::Trivial,
        Loss::Huber { scale_px: 1.0 },
        Loss::Cauchy { scale_px: 1.0 },
        Loss::SoftL1 { scale_px: 1.0 },
    ] {
        let mut built = build(&start, true);
        let options = SolverOptions {
            loss,
            ..SolverOptions::default()
        };
        let summary = solve(&mut built.problem, &options, |_| {}).unwrap();
        assert!(summary.usable, "{loss}: {}", summary.message);
        // About half a pixel of noise per coordinate: the RMS error ends near it.
        let (plain, _) = built.problem.cost(&Loss::Trivial);
        let rms = (2.0 * plain / (2.0 * built.problem.num_observations() as f64)).sqrt();
        assert!(rms < 0.6, "{loss}: rms {rms}");
        let mut estimate = start.clone();
        write_back(&built, &mut estimate);
        let cmp = compare(&estimate, &scene.truth).unwrap();
        assert!(cmp.max_rotation_error_deg < 0.1, "{loss}: {cmp:?}");
        assert!(summary.final_cost < summary.initial_cost);
        // The focal length comes back to within a fraction of a percent.
        let (_, params) = built.problem.intrinsics(IntrinsicsId(0)).unwrap();
        assert!((params[0] - 500.0).abs() < 2.5, "{loss}: f = {}", params[0]);
    }
}

#[test]
fn same_result_for_any_thread_count_and_solver_agreement() {
    let scene = scene(CameraModel::Radial, 0.5, 8);
    let start = perturb(
        &scene.truth,
        &Perturbation {
            rotation_deg: 1.0,
            center_offset: 0.03,
            point_offset: 0.03,
        },
        4,
    );
    let run = |threads: usize, solver: LinearSolverType| {
        let mut built = build(&start, true);
        let options = SolverOptions {
            num_threads: threads,
            linear_solver: solver,
            ..SolverOptions::default()
        };
        let summary = solve(&mut built.problem, &options, |_| {}).unwrap();
        (summary, built)
    };
    let (a, ba) = run(1, LinearSolverType::SparseSchur);
    let (b, bb) = run(3, LinearSolverType::SparseSchur);
    assert_eq!(a.final_cost.to_bits(), b.final_cost.to_bits());
    assert_eq!(a.num_iterations(), b.num_iterations());
    for i in 0..ba.problem.num_points() {
        let id = PointId(i as u32);
        assert_eq!(ba.problem.point(id), bb.problem.point(id));
    }
    let (d, _) = run(2, LinearSolverType::DenseSchur);
    let (p, _) = run(2, LinearSolverType::IterativeSchur);
    for s in [&d, &p] {
        assert!(
            (s.final_cost - a.final_cost).abs() <= 1e-6 * a.final_cost,
            "{s:?}"
        );
    }
}

#[test]
fn constant_blocks_stay_put() {
    let scene = scene(CameraModel::Pinhole, 0.5, 1);
    let start = perturb(
        &scene.truth,
        &Perturbation {
            rotation_deg: 0.5,
            center_offset: 0.01,
            point_offset: 0.01,
        },
        9,
    );
    let mut built = build(&start, false);
    built.problem.set_point_constant(PointId(0), true).unwrap();
    let before0 = built.problem.pose(PoseId(0)).unwrap();
    let before1 = built.problem.pose(PoseId(1)).unwrap();
    let point0 = built.problem.point(PointId(0)).unwrap();
    let (_, intr) = built.problem.intrinsics(IntrinsicsId(0)).unwrap();
    let intr = intr.to_vec();
    let summary = solve(&mut built.problem, &SolverOptions::default(), |_| {}).unwrap();
    assert!(summary.usable);
    assert_eq!(built.problem.pose(PoseId(0)).unwrap(), before0);
    let after1 = built.problem.pose(PoseId(1)).unwrap();
    assert_eq!(after1.translation.x, before1.translation.x);
    assert_ne!(after1.translation.y, before1.translation.y);
    assert_eq!(built.problem.point(PointId(0)).unwrap(), point0);
    assert_eq!(
        built.problem.intrinsics(IntrinsicsId(0)).unwrap().1,
        &intr[..]
    );
}

#[test]
fn nothing_to_optimise_says_so() {
    // No residuals at all.
    let mut empty = BundleProblem::new();
    let s = solve(&mut empty, &SolverOptions::default(), |_| {}).unwrap();
    assert_eq!(s.termination, Termination::NothingToOptimize);
    assert!(!s.usable && s.iterations.is_empty());
    assert!(s.message.contains("no residual"), "{}", s.message);

    // Everything constant.
    let scene = scene(CameraModel::Pinhole, 0.5, 2);
    let mut built = build(&scene.truth, false);
    for i in 0..built.problem.num_poses() {
        built
            .problem
            .set_pose_constant(PoseId(i as u32), true)
            .unwrap();
    }
    for i in 0..built.problem.num_points() {
        built
            .problem
            .set_point_constant(PointId(i as u32), true)
            .unwrap();
    }
    let s = solve(&mut built.problem, &SolverOptions::default(), |_| {}).unwrap();
    assert_eq!(s.termination, Termination::NothingToOptimize);
    assert!(!s.usable);
    assert!(s.message.contains("constant"), "{}", s.message);
    assert_eq!(s.initial_cost, s.final_cost);
    assert!(s.initial_cost > 0.0);

    // At the optimum already: converges at once, usable, cost unchanged to rounding.
    let mut built = build(&scene.truth, false);
    let s0 = solve(&mut built.problem, &SolverOptions::default(), |_| {}).unwrap();
    let s1 = solve(&mut built.problem, &SolverOptions::default(), |_| {}).unwrap();
    assert!(s1.usable);
    assert!(s1.final_cost <= s0.final_cost * (1.0 + 1e-9));
    assert!(s1.num_iterations() <= 3, "{s1:?}");
}

#[test]
fn bad_options_and_ids_are_errors() {
    let mut problem = BundleProblem::new();
    assert!(
        problem
            .add_intrinsics(CameraModel::Pinhole, &[1.0, 2.0])
            .is_err()
    );
    let pose = problem.add_pose(cairn_core::Rigid3::identity()).unwrap();
    let cam = problem
        .add_intrinsics(CameraModel::SimplePinhole, &[500.0, 0.0, 0.0])
        .unwrap();
    let point = problem
        .add_point(nalgebra::Vector3::new(0.0, 0.0, 1.0))
        .unwrap();
    assert!(
        problem
            .add_observation(PoseId(5), cam, point, nalgebra::Vector2::zeros())
            .is_err()
    );
    assert!(
        problem
            .add_observation(pose, cam, PointId(9), nalgebra::Vector2::zeros())
            .is_err()
    );
    assert!(
        problem
            .add_observation(pose, cam, point, nalgebra::Vector2::new(f64::NAN, 0.0))
            .is_err()
    );
    assert!(
        problem
            .add_point(nalgebra::Vector3::new(f64::INFINITY, 0.0, 1.0))
            .is_err()
    );
    let bad = SolverOptions {
        function_tolerance: -1.0,
        ..SolverOptions::default()
    };
    assert!(solve(&mut problem, &bad, |_| {}).is_err());
}

#[test]
fn every_point_behind_its_camera_is_not_a_solution() {
    // Two cameras at the origin's neighbourhood looking down +z, and points at z < 0: no residual exists,
    // so there is nothing to fit (not a cost of 0 reported as converged).
    let mut problem = BundleProblem::new();
    let intr = problem
        .add_intrinsics(CameraModel::Pinhole, &[500.0, 500.0, 320.0, 240.0])
        .unwrap();
    let poses = [
        problem.add_pose(cairn_core::Rigid3::identity()).unwrap(),
        problem
            .add_pose(cairn_core::Rigid3::new(
                nalgebra::UnitQuaternion::identity(),
                nalgebra::Vector3::new(-1.0, 0.0, 0.0),
            ))
            .unwrap(),
    ];
    for k in 0..5 {
        let point = problem
            .add_point(nalgebra::Vector3::new(k as f64 * 0.1, 0.0, -4.0))
            .unwrap();
        for &pose in &poses {
            problem
                .add_observation(pose, intr, point, nalgebra::Vector2::new(300.0, 240.0))
                .unwrap();
        }
    }
    let s = solve(&mut problem, &SolverOptions::default(), |_| {}).unwrap();
    assert_eq!(s.termination, Termination::NoValidResiduals);
    assert!(!s.usable && s.iterations.is_empty());
    assert_eq!(s.num_invalid_observations, 10);
    assert!(s.message.contains("behind its camera"), "{}", s.message);
}
