//! Undistortion: each registered image resampled to a PINHOLE camera (COLMAP's `image_undistorter`), so
//! that stereo works with straight lines and homographies, and so that the dense workspace is what
//! COLMAP's and OpenMVS's tools expect.

use cairn_core::{Camera, CameraModel};
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

use crate::MvsError;
use crate::image::bilinear_rgb;

/// The PINHOLE camera an image is undistorted to: the same size and intrinsics (the focal lengths and
/// principal point of `camera`), scaled so that the longer side is at most `max_image_size` pixels (0: no
/// limit). Returns the camera and its scale.
pub fn undistorted_camera(
    camera: &Camera,
    max_image_size: usize,
) -> Result<(Camera, f64), MvsError> {
    let longer = camera.width.max(camera.height) as f64;
    let scale = if max_image_size > 0 && longer > max_image_size as f64 {
        max_image_size as f64 / longer
    } else {
        1.0
    };
    let width = ((camera.width as f64 * scale).round() as u64).max(1);
    let height = ((camera.height as f64 * scale).round() as u64).max(1);
    // The scale actually applied to each axis, so that the image corners stay the corners.
    let (sx, sy) = (
        width as f64 / camera.width as f64,
        height as f64 / camera.height as f64,
    );
    let (fx, fy) = match camera.model.focal_idxs() {
        [f] => (camera.params[*f], camera.params[*f]),
        [fx, fy] => (camera.params[*fx], camera.params[*fy]),
        _ => unreachable!("every model has one or two focal lengths"),
    };
    let pp = camera.principal_point();
    let params = vec![fx * sx, fy * sy, pp.x * sx, pp.y * sy];
    let pinhole =
        Camera::new(camera.id, CameraModel::Pinhole, width, height, params).map_err(|e| {
            MvsError::Camera {
                camera: camera.id.0,
                message: e.to_string(),
            }
        })?;
    Ok((pinhole, scale))
}

/// `rgb` (as `source` took it) resampled to `target` (a PINHOLE camera from [`undistorted_camera`]):
/// each target pixel's ray is distorted by `source`'s model and the photo read there (bilinear; black
/// where the ray leaves the photo). Images already in `target`'s model and size are copied.
pub fn undistort_rgb(rgb: &[u8], source: &Camera, target: &Camera) -> Result<Vec<u8>, MvsError> {
    let (sw, sh) = (source.width as usize, source.height as usize);
    if rgb.len() != 3 * sw * sh {
        return Err(MvsError::Camera {
            camera: source.id.0,
            message: format!("the photo holds {} bytes, not 3 x {sw} x {sh}", rgb.len()),
        });
    }
    if source == target {
        return Ok(rgb.to_vec());
    }
    let (tw, th) = (target.width as usize, target.height as usize);
    // Downscaling by more than 2 reads a box of source pixels per target pixel (a simple anti-alias).
    let taps = ((source.width as f64 / target.width as f64).floor() as usize).clamp(1, 8);
    let mut out = vec![0u8; 3 * tw * th];
    out.par_chunks_mut(3 * tw)
        .enumerate()
        .for_each(|(row, out_row)| {
            for col in 0..tw {
                let mut acc = [0u32; 3];
                for j in 0..taps {
                    for i in 0..taps {
                        let px = Vector2::new(
                            col as f64 + (i as f64 + 0.5) / taps as f64,
                            row as f64 + (j as f64 + 0.5) / taps as f64,
                        );
                        let c = target
                            .cam_from_img(&px)
                            .and_then(|xy| source.img_from_cam(&Vector3::new(xy.x, xy.y, 1.0)))
                            .map_or([0; 3], |uv| {
                                bilinear_rgb(rgb, sw, sh, uv.x - 0.5, uv.y - 0.5)
                            });
                        for k in 0..3 {
                            acc[k] += c[k] as u32;
                        }
                    }
                }
                let n = (taps * taps) as u32;
                for k in 0..3 {
                    out_row[3 * col + k] = ((acc[k] + n / 2) / n) as u8;
                }
            }
        });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cairn_core::CameraId;

    #[test]
    fn a_distorted_line_becomes_straight() {
        let source = Camera::new(
            CameraId(1),
            CameraModel::SimpleRadial,
            200,
            100,
            vec![150.0, 100.0, 50.0, -0.15],
        )
        .unwrap();
        let (target, scale) = undistorted_camera(&source, 0).unwrap();
        assert_eq!(scale, 1.0);
        assert_eq!(target.model, CameraModel::Pinhole);
        // Draw the straight world line y_cam = 0.13 z as `source` sees it (a curve), then undistort.
        let mut rgb = vec![0u8; 3 * 200 * 100];
        for col in 0..2000 {
            let x = (col as f64 / 2000.0 - 0.5) * 1.2;
            let uv = source.img_from_cam(&Vector3::new(x, 0.13, 1.0)).unwrap();
            let (c, r) = (uv.x.floor() as usize, uv.y.floor() as usize);
            if c < 200 && r < 100 {
                rgb[3 * (r * 200 + c)..3 * (r * 200 + c) + 3].fill(255);
            }
        }
        let out = undistort_rgb(&rgb, &source, &target).unwrap();
        // In the pinhole image the line is at y = 150 * 0.13 + 50 = 69.5, the centre of row 69.
        for col in (20..180).step_by(10) {
            let best = (0..100).max_by_key(|&r| out[3 * (r * 200 + col)]).unwrap();
            assert!((best as i64 - 69).abs() <= 1, "column {col}: row {best}");
        }
        let (half, s) = undistorted_camera(&source, 100).unwrap();
        assert_eq!((half.width, half.height, s), (100, 50, 0.5));
        assert_eq!(half.params, vec![75.0, 75.0, 50.0, 25.0]);
    }
}
