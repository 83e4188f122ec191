//! Figures of the database stages, for looking at what they did: each image's keypoints, and the
//! verified matches of the best pairs.

use std::collections::HashMap;
use std::path::Path;

use cairn_core::ImageId;
use cairn_plot::{Rgb, Segment, draw_disc, draw_line, draw_matches, save_png};
use image::RgbImage;

use crate::{Database, PipelineError};

fn create_dir(dir: &Path) -> Result<(), PipelineError> {
    std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

const KEYPOINT: Rgb = [0, 200, 0];
const INLIER: Rgb = [0, 170, 255];

fn load_rgb(path: &Path) -> Option<RgbImage> {
    image::open(path).ok().map(|i| i.to_rgb8())
}

/// Each database image's keypoints: a disc at the position and a line along the first affine axis
/// (its length the keypoint's scale).
pub fn draw_keypoints(db: &Database, images_dir: &Path, dir: &Path) -> Result<(), PipelineError> {
    create_dir(dir)?;
    for im in db.images()? {
        let path = images_dir.join(&im.name);
        let Some(mut img) = load_rgb(&path) else {
            continue;
        };
        for k in &db.read_keypoints(im.id)? {
            let (x, y) = (k.x as f64, k.y as f64);
            let (ax, ay) = (k.a11 as f64, k.a21 as f64);
            draw_line(
                &mut img,
                (x, y),
                (x + 3.0 * ax, y + 3.0 * ay),
                1.0,
                KEYPOINT,
            );
            draw_disc(&mut img, x, y, 1.5, KEYPOINT);
        }
        let out = dir.join(format!("{}.keypoints.png", im.name));
        save_png(&img, &out)?;
    }
    Ok(())
}

/// The `max_pairs` verified pairs with the most inliers, each as the two images side by side with a line
/// per inlier match.
pub fn draw_verified_pairs(
    db: &Database,
    images_dir: &Path,
    dir: &Path,
    max_pairs: usize,
) -> Result<(), PipelineError> {
    create_dir(dir)?;
    let names: HashMap<ImageId, String> =
        db.images()?.into_iter().map(|i| (i.id, i.name)).collect();
    let mut pairs = db.two_view_geometry_pairs()?;
    pairs.sort_by_key(|p| (std::cmp::Reverse(p.num_matches), p.image_a, p.image_b));
    let mut drawn = 0;
    for p in pairs {
        let (a, b) = (p.image_a, p.image_b);
        if drawn >= max_pairs {
            break;
        }
        let Some(g) = db.read_two_view_geometry(a, b)? else {
            continue;
        };
        if g.is_degenerate() || g.inlier_matches.is_empty() {
            continue;
        }
        let (Some(na), Some(nb)) = (names.get(&a), names.get(&b)) else {
            continue;
        };
        let (Some(ia), Some(ib)) = (
            load_rgb(&images_dir.join(na)),
            load_rgb(&images_dir.join(nb)),
        ) else {
            continue;
        };
        let (ka, kb) = (db.read_keypoints(a)?, db.read_keypoints(b)?);
        let segs: Vec<Segment> = g
            .inlier_matches
            .iter()
            .filter_map(|&(i, j)| {
                let (p, q) = (ka.get(i as usize)?, kb.get(j as usize)?);
                Some(((p.x as f64, p.y as f64), (q.x as f64, q.y as f64)))
            })
            .collect();
        let colors = vec![INLIER; segs.len()];
        let title = format!(
            "{na} - {nb}: {} inliers ({:?})",
            segs.len(),
            g.configuration
        );
        let img = draw_matches(&ia, &ib, &segs, &colors, &title);
        save_png(&img, &dir.join(format!("{na}--{nb}.matches.png")))?;
        drawn += 1;
    }
    Ok(())
}
