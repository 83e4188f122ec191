//! # cairn-plot: the figures of Cairn's reports
//!
//! Small and dependency-light: raster drawing on [`image::RgbImage`] (lines, discs, text in an embedded
//! 8×8 bitmap font), a [`Chart`] with axes, "nice" ticks, labels, a title and a legend for scatter plots,
//! polylines, segments and histograms, match drawings of two images side by side, and PNG files written
//! atomically. Figures are meant to read like the ones a person puts in a report.

mod chart;
mod draw;
mod maps;
pub mod report;

pub use chart::{Chart, Series};
pub use draw::{Rgb, Segment, draw_disc, draw_line, draw_matches, draw_text, hstack, text_width};
pub use maps::{depth_image, normal_image, turbo};

use std::path::Path;

use cairn_io::{IoError, write_atomic};
use image::RgbImage;

/// Colours that stay apart in print and for most colour-blind readers (Okabe-Ito).
pub const PALETTE: [Rgb; 8] = [
    [0, 114, 178],
    [230, 159, 0],
    [0, 158, 115],
    [204, 121, 167],
    [86, 180, 233],
    [213, 94, 0],
    [240, 228, 66],
    [0, 0, 0],
];

/// Writes `img` as a PNG file, atomically.
pub fn save_png(img: &RgbImage, path: &Path) -> Result<(), IoError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| IoError::Invalid {
        path: path.to_path_buf(),
        message: format!("encoding the PNG: {e}"),
    })?;
    write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| IoError::Io {
            path: path.to_path_buf(),
            source: e,
        })
    })
}
