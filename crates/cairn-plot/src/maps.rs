//! Depth and normal maps as pictures.

use image::RgbImage;

use crate::Rgb;

/// Turbo-like colour for `t` in [0, 1] (blue → cyan → green → yellow → red), a piecewise-linear fit of
/// Google's Turbo map: even steps in lightness read as even steps in depth.
pub fn turbo(t: f32) -> Rgb {
    const STOPS: [[f32; 3]; 7] = [
        [48.0, 18.0, 59.0],
        [70.0, 134.0, 251.0],
        [27.0, 229.0, 181.0],
        [164.0, 252.0, 60.0],
        [251.0, 185.0, 56.0],
        [228.0, 70.0, 10.0],
        [122.0, 4.0, 3.0],
    ];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (t as usize).min(STOPS.len() - 2);
    let f = t - i as f32;
    let mix = |k: usize| (STOPS[i][k] + f * (STOPS[i + 1][k] - STOPS[i][k])).round() as u8;
    [mix(0), mix(1), mix(2)]
}

/// A depth map (row-major, 0 for none) in [`turbo`] colours from its 2nd to 98th percentile, near red and
/// far blue; pixels without a depth are black.
pub fn depth_image(width: usize, height: usize, depth: &[f32]) -> RgbImage {
    let mut valid: Vec<f32> = depth.iter().copied().filter(|&d| d > 0.0).collect();
    let (lo, hi) = if valid.is_empty() {
        (0.0, 1.0)
    } else {
        valid.sort_unstable_by(f32::total_cmp);
        let at = |q: f64| valid[((valid.len() - 1) as f64 * q).round() as usize];
        (at(0.02), at(0.98).max(at(0.02) * 1.0001))
    };
    RgbImage::from_fn(width as u32, height as u32, |x, y| {
        let d = depth[y as usize * width + x as usize];
        if d > 0.0 {
            image::Rgb(turbo(1.0 - (d - lo) / (hi - lo)))
        } else {
            image::Rgb([0, 0, 0])
        }
    })
}

/// A normal map (three planes of camera-frame unit normals) as colours `(n + 1) / 2` with y and z
/// flipped, the usual picture (surfaces facing the camera are blue-violet); zero normals are black.
pub fn normal_image(width: usize, height: usize, normals: &[f32]) -> RgbImage {
    let n = width * height;
    RgbImage::from_fn(width as u32, height as u32, |x, y| {
        let i = y as usize * width + x as usize;
        let v = [normals[i], -normals[n + i], -normals[2 * n + i]];
        // -0.0 == 0.0, so this catches the flipped zeros too.
        if v == [0.0; 3] {
            return image::Rgb([0, 0, 0]);
        }
        image::Rgb(v.map(|c| ((c + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn near_is_red_far_is_blue_missing_is_black() {
        let depth = [1.0, 2.0, 3.0, 0.0];
        let img = depth_image(4, 1, &depth);
        let (near, far) = (img.get_pixel(0, 0).0, img.get_pixel(2, 0).0);
        assert!(near[0] > near[2] && far[2] > far[0], "{near:?} {far:?}");
        assert_eq!(img.get_pixel(3, 0).0, [0, 0, 0]);
        // Pixel 0 faces the camera, (0, 0, -1); pixel 1 has no normal.
        let img = normal_image(2, 1, &[0.0, 0.0, 0.0, 0.0, -1.0, 0.0]);
        assert_eq!(img.get_pixel(0, 0).0, [128, 128, 255]);
        assert_eq!(img.get_pixel(1, 0).0, [0, 0, 0]);
    }
}
