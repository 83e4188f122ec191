//! Property tests of the camera models: undistortion inverts distortion, the analytic Jacobians match
//! central differences, and points behind the camera do not project.

use cairn_core::{CameraModel, Vector2, Vector3};
use proptest::prelude::*;

/// Random draws shared by every model in one case; [`params_for`] turns them into realistic intrinsics.
#[derive(Clone, Debug)]
struct Draw {
    focal: f64,
    aspect: f64,
    width: u64,
    height: u64,
    pp_offset: (f64, f64),
    /// In [-1, 1], scaled per model and parameter to a moderate distortion.
    unit: [f64; 8],
}

fn draw() -> impl Strategy<Value = Draw> {
    (
        300.0..2000.0f64,
        0.9..1.1f64,
        320u64..4000,
        240u64..3000,
        (-40.0..40.0f64, -40.0..40.0f64),
        proptest::array::uniform8(-1.0..1.0f64),
    )
        .prop_map(|(focal, aspect, width, height, pp_offset, unit)| Draw {
            focal,
            aspect,
            width,
            height,
            pp_offset,
            unit,
        })
}

/// Largest magnitude of each distortion parameter, in the model's order.
fn distortion_scale(model: CameraModel) -> &'static [f64] {
    match model {
        CameraModel::SimplePinhole | CameraModel::Pinhole => &[],
        CameraModel::SimpleRadial => &[0.1],
        CameraModel::Radial => &[0.1, 0.02],
        // k1, k2, p1, p2
        CameraModel::OpenCv => &[0.2, 0.05, 0.005, 0.005],
        // k1..k4
        CameraModel::OpenCvFisheye => &[0.05, 0.01, 0.005, 0.001],
        // k1, k2, p1, p2, k3, k4, k5, k6
        CameraModel::FullOpenCv => &[0.2, 0.05, 0.005, 0.005, 0.01, 0.1, 0.02, 0.005],
    }
}

fn params_for(model: CameraModel, d: &Draw) -> Vec<f64> {
    let mut params = model.default_params(d.focal, d.width, d.height);
    let focal = model.focal_idxs();
    if focal.len() == 2 {
        params[focal[1]] = d.focal * d.aspect;
    }
    let pp = model.principal_point_idxs();
    params[pp[0]] += d.pp_offset.0;
    params[pp[1]] += d.pp_offset.1;
    for ((&i, &scale), &unit) in model
        .extra_idxs()
        .iter()
        .zip(distortion_scale(model))
        .zip(&d.unit)
    {
        params[i] = scale * unit;
    }
    params
}

/// Half-width of the normalised field of view tested: about ±31° for the perspective models, ±56° for
/// the fisheye (within which every drawn distortion is monotonic).
fn fov(model: CameraModel) -> f64 {
    if model == CameraModel::OpenCvFisheye {
        1.5
    } else {
        0.6
    }
}

/// A point in front of the camera whose normalised coordinates are `fov(model) · (su, sv)`.
fn point(model: CameraModel, su: f64, sv: f64, z: f64) -> Vector3<f64> {
    let f = fov(model);
    Vector3::new(su * f * z, sv * f * z, z)
}

/// `|analytic - numeric|` within `rel` of their size, with an absolute floor `abs`.
fn agrees(analytic: f64, numeric: f64, rel: f64, abs: f64) -> bool {
    (analytic - numeric).abs() <= rel * analytic.abs().max(numeric.abs()) + abs
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn cam_from_img_inverts_img_from_cam(
        d in draw(), su in -1.0..1.0f64, sv in -1.0..1.0f64, z in 0.05..100.0f64,
    ) {
        for model in CameraModel::ALL {
            let params = params_for(model, &d);
            let p = point(model, su, sv, z);
            let pixel = model.img_from_cam(&params, &p);
            prop_assert!(pixel.is_some(), "{model} {params:?} {p}");
            let pixel = pixel.unwrap();
            let uv = model.cam_from_img(&params, &pixel);
            prop_assert!(uv.is_some(), "{model} {params:?} {p} -> {pixel}");
            let uv = uv.unwrap();
            let expect = Vector2::new(p.x / p.z, p.y / p.z);
            prop_assert!((uv - expect).norm() <= 1e-9 * (1.0 + expect.norm()),
                "{model} {params:?}: {expect} -> {pixel} -> {uv}");
        }
    }

    #[test]
    fn img_from_cam_inverts_cam_from_img(d in draw(), sx in -1.0..1.0f64, sy in -1.0..1.0f64) {
        // Pixels whose distorted normalised point lies in a disc that every drawn distortion covers:
        // radius 0.5 for the perspective models, θ_d <= 1 rad for the fisheye.
        let norm = (sx * sx + sy * sy).sqrt().max(1.0);
        let (sx, sy) = (sx / norm, sy / norm);
        for model in CameraModel::ALL {
            let params = params_for(model, &d);
            let reach = if model == CameraModel::OpenCvFisheye { 1.0 } else { 0.5 };
            let f = model.focal_idxs();
            let (fx, fy) = (params[f[0]], params[f[f.len() - 1]]);
            let pp = model.principal_point_idxs();
            let pixel = Vector2::new(params[pp[0]] + sx * reach * fx, params[pp[1]] + sy * reach * fy);
            let uv = model.cam_from_img(&params, &pixel);
            prop_assert!(uv.is_some(), "{model} {params:?} {pixel}");
            let uv = uv.unwrap();
            let back = model.img_from_cam(&params, &Vector3::new(uv.x, uv.y, 1.0));
            prop_assert!(back.is_some());
            let back = back.unwrap();
            prop_assert!((back - pixel).norm() <= 1e-9 * (1.0 + pixel.norm()),
                "{model} {params:?}: {pixel} -> {uv} -> {back}");
        }
    }

    #[test]
    fn jacobians_match_central_differences(
        d in draw(), su in -1.0..1.0f64, sv in -1.0..1.0f64, z in 0.05..100.0f64,
    ) {
        for model in CameraModel::ALL {
            let n = model.num_params();
            let params = params_for(model, &d);
            let p = point(model, su, sv, z);
            let mut d_params = vec![0.0; 2 * n];
            let out = model.img_from_cam_with_jacobians(&params, &p, &mut d_params);
            prop_assert!(out.is_some());
            let (pixel, d_point) = out.unwrap();
            prop_assert_eq!(Some(pixel), model.img_from_cam(&params, &p));

            // d pixel / d point, step relative to the point's distance.
            let h = 1e-6 * p.norm();
            for c in 0..3 {
                let mut plus = p;
                let mut minus = p;
                plus[c] += h;
                minus[c] -= h;
                let numeric = (model.img_from_cam(&params, &plus).unwrap()
                    - model.img_from_cam(&params, &minus).unwrap())
                    / (2.0 * h);
                for r in 0..2 {
                    let row_max = d_point.row(r).abs().max();
                    prop_assert!(agrees(d_point[(r, c)], numeric[r], 1e-6, 1e-8 * row_max),
                        "{model} {params:?} {p}: d pixel[{r}] / d point[{c}] = {} vs {}",
                        d_point[(r, c)], numeric[r]);
                }
            }

            // d pixel / d params, step relative to the parameter (at least 1e-5 absolute).
            for i in 0..n {
                let h = 1e-5 * params[i].abs().max(1.0);
                let mut plus = params.clone();
                let mut minus = params.clone();
                plus[i] += h;
                minus[i] -= h;
                let numeric = (model.img_from_cam(&plus, &p).unwrap()
                    - model.img_from_cam(&minus, &p).unwrap())
                    / (2.0 * h);
                for r in 0..2 {
                    let analytic = d_params[r * n + i];
                    prop_assert!(agrees(analytic, numeric[r], 1e-6, 1e-6),
                        "{model} {params:?} {p}: d pixel[{r}] / d {} = {analytic} vs {}",
                        model.param_name(i), numeric[r]);
                }
            }
        }
    }

    #[test]
    fn behind_the_camera_is_none(
        d in draw(), x in -100.0..100.0f64, y in -100.0..100.0f64, z in -100.0..0.0f64,
    ) {
        for model in CameraModel::ALL {
            let params = params_for(model, &d);
            let mut d_params = vec![0.0; 2 * model.num_params()];
            for z in [z, 0.0] {
                let p = Vector3::new(x, y, z);
                prop_assert_eq!(model.img_from_cam(&params, &p), None);
                prop_assert_eq!(model.img_from_cam_with_jacobians(&params, &p, &mut d_params), None);
            }
        }
    }
}
