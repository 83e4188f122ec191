//! Texturing a mesh from its photos, after Waechter, Moehrle & Goesele 2014, "Let There Be Color!
//! Large-Scale Texturing of 3D Reconstructions" (the method of mvs-texturing and OpenMVS's TextureMesh).
//!
//! [`texture_mesh`] runs these steps:
//! 1. **Visibility and data term** (`views`): the mesh is rasterised into every view (a z-buffer); a face
//!    is a candidate for a view when it faces the camera (`min_view_cos`), all its corners project inside
//!    the image and are not occluded. Its quality is Waechter's gradient magnitude integral: the projected
//!    area times the mean Sobel gradient magnitude over the face's pixels ([`DataTerm::GradientMagnitude`]),
//!    or the projected area alone ([`DataTerm::Area`]). Optionally (`photo_consistency`), views whose
//!    colour of a face disagrees with the face's dominant colour (mean-shift) are dropped as outliers.
//! 2. **View labelling** (`labeling`): an MRF over the face adjacency graph, data cost
//!    `1 - quality / best quality of the face` plus a Potts cost `smoothness` per edge between faces of
//!    different views, minimised by loopy belief propagation (min-sum, in-place sweeps) over each face's
//!    candidate views.
//!    Faces seen by no view get no label.
//! 3. **Charts and patches** (`patches`): connected faces with the same view form a chart; its projection
//!    into the view, cut in pieces where it would not fit a page, gives a patch copied from the photo at
//!    integer offsets (no resampling). A single face larger than a page gets a flat colour.
//! 4. **Seam levelling** (`leveling`): Lempitsky & Ivanov's global adjustment as Waechter uses it, an
//!    additive colour correction per (vertex, view) minimising the colour differences between views at seam
//!    vertices plus the differences of the correction along chart edges (sparse least squares by conjugate
//!    gradients), interpolated over each patch; then, optionally, local blending: the seam difference left
//!    at each seam vertex (against the mean of the views there) is drawn along the patch's seam edges and
//!    feathered linearly to zero over a strip (a simpler stand-in for Waechter's Poisson editing).
//! 5. **Atlas** (`atlas`): patches sorted by height and packed on shelves into pages of `page_size_px`
//!    (each page trimmed to what it holds), pixels outside the faces filled by dilation so that bilinear and mipmap
//!    sampling at a chart's border does not pick up the photo's unrelated pixels or the page's background.
//!    Faces seen by no view sample a small flat cell of their vertices' mean colour (or `none_color`).

// Colour channels are indexed 0..3 across several arrays at once; iterator chains would hide that.
#![allow(clippy::needless_range_loop)]

mod atlas;
mod labeling;
mod leveling;
mod patches;
mod views;

use std::time::Instant;

use cairn_core::camera::Camera;
use cairn_core::rigid::Rigid3;

use crate::render::Pinhole;
use crate::{MeshError, TexturedMesh, TriangleMesh};

/// One undistorted photo and its pose.
#[derive(Clone, Copy, Debug)]
pub struct TextureView<'a> {
    /// A `PINHOLE` (or `SIMPLE_PINHOLE`) camera with the image's size.
    pub camera: &'a Camera,
    pub cam_from_world: Rigid3,
    /// `width × height × 3` bytes, row-major, top row first.
    pub rgb: &'a [u8],
}

/// How a face's quality in a view is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum DataTerm {
    /// Waechter's gradient magnitude integral: projected area × mean Sobel gradient magnitude (plus one grey
    /// level, so that flat regions still prefer the closer, more frontal view). Prefers sharp, close views.
    GradientMagnitude,
    /// The projected area in pixels: cheaper, blind to blur.
    Area,
}

/// Texturing options.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TextureOptions {
    /// Width and height of an atlas page in pixels (default 4096); each page is trimmed to what it holds.
    pub page_size_px: u32,
    /// Potts weight: the cost of a label change across an edge, against data costs in [0, 1] (default 0.5).
    pub smoothness: f64,
    /// Global seam levelling (default true).
    pub seam_leveling: bool,
    /// Local (strip) blending along the seams (default false). On its own it lowers seam jumps almost as much as
    /// global levelling; after global levelling it adds a little noise on our synthetic tests (its seam
    /// targets come from the same few samples per vertex), hence off by default.
    pub local_blending: bool,
    /// Width of the local blending strip in pixels (default 12).
    pub blend_strip_px: u32,
    /// Least cosine between a face's normal and its direction to the camera (default 0.1, about 84°).
    pub min_view_cos: f64,
    /// Pixels kept around each patch for filtering (default 2).
    pub padding_px: u32,
    /// Worker threads; 0 for rayon's default (all cores); default 0.
    pub threads: usize,
    /// The data term (default [`DataTerm::GradientMagnitude`]).
    pub data_term: DataTerm,
    /// Photo-consistency check (default true): for faces seen by three views or more, drop the views whose mean
    /// colour of the face is far (> 50 grey levels, RGB distance) from the dominant colour found by
    /// mean-shift, so that occluders seen by a minority of views (pedestrians, trees before a facade) are
    /// not painted on the surface. On by default (mvs-texturing leaves it off): it raised the held-out PSNR
    /// on every scene of BENCHMARKS.md (demo +0.8 dB, Herz-Jesu +0.1 dB, Sceaux castle +3.4 dB).
    pub photo_consistency: bool,
    /// Belief propagation sweeps (sequential, alternating forward and backward over the faces); default 6.
    pub labeling_iterations: usize,
    /// Conjugate gradient iterations of the levelling solve (default 400).
    pub leveling_max_iterations: usize,
    /// Colour of faces that no view sees, when the mesh has no vertex colours (default 128, 128, 128).
    pub none_color: [u8; 3],
}

impl Default for TextureOptions {
    fn default() -> Self {
        Self {
            page_size_px: 4096,
            smoothness: 0.5,
            seam_leveling: true,
            local_blending: false,
            blend_strip_px: 12,
            min_view_cos: 0.1,
            padding_px: 2,
            threads: 0,
            data_term: DataTerm::GradientMagnitude,
            photo_consistency: true,
            labeling_iterations: 6,
            leveling_max_iterations: 400,
            none_color: [128, 128, 128],
        }
    }
}

impl TextureOptions {
    pub fn validate(&self) -> Result<(), MeshError> {
        let bad = |field: &'static str, message: &str| {
            Err(MeshError::InvalidOption {
                field,
                message: message.to_string(),
            })
        };
        if self.page_size_px < 16 || self.page_size_px > 16384 {
            return bad("page_size_px", "must be in [16, 16384]");
        }
        if self.padding_px > self.page_size_px / 8 {
            return bad("padding_px", "must be at most page_size_px / 8");
        }
        if !(self.smoothness.is_finite() && self.smoothness >= 0.0) {
            return bad("smoothness", "must be finite and ≥ 0");
        }
        if !(self.min_view_cos.is_finite() && (0.0..1.0).contains(&self.min_view_cos)) {
            return bad("min_view_cos", "must be in [0, 1)");
        }
        if self.blend_strip_px == 0 || self.blend_strip_px > 256 {
            return bad("blend_strip_px", "must be in [1, 256]");
        }
        if self.labeling_iterations > 1000 {
            return bad("labeling_iterations", "must be at most 1000");
        }
        if self.leveling_max_iterations > 100_000 {
            return bad("leveling_max_iterations", "must be at most 100000");
        }
        Ok(())
    }
}

/// Seconds spent in each step.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct TextureTimes {
    pub visibility_s: f64,
    pub labeling_s: f64,
    pub patches_s: f64,
    pub leveling_s: f64,
    pub atlas_s: f64,
    pub total_s: f64,
}

/// What texturing did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct TextureReport {
    /// Faces that sample a photo.
    pub faces_textured: usize,
    /// Faces that no view sees (flat colour).
    pub faces_without_view: usize,
    /// Charts: connected faces with the same view.
    pub charts: usize,
    /// Patches in the atlas (charts, some cut to fit a page, plus the cells of faces without a view).
    pub patches: usize,
    pub pages: usize,
    /// Edges between faces of different views (or a view and none).
    pub seam_edges: usize,
    /// Mean absolute colour difference (grey levels, over RGB) between the views meeting at seam vertices,
    /// before and after global levelling (equal when levelling is off).
    pub seam_jump_before: f64,
    pub seam_jump_after: f64,
    /// Conjugate gradient iterations of the levelling solve.
    pub leveling_iterations: usize,
    /// Fraction of the pages' pixels that patches occupy.
    pub atlas_fill: f64,
    pub times_s: TextureTimes,
}

/// A view checked and with its intrinsics extracted.
pub(crate) struct PreparedView<'a> {
    pub view: &'a TextureView<'a>,
    pub pinhole: Pinhole,
    pub width: usize,
    pub height: usize,
}

/// Textures `mesh` (world coordinates) from `views`. Errors: invalid options, an inconsistent mesh, a view
/// whose camera is not pinhole or whose image does not match its camera's size.
pub fn texture_mesh(
    mesh: &TriangleMesh,
    views: &[TextureView],
    options: &TextureOptions,
) -> Result<(TexturedMesh, TextureReport), MeshError> {
    options.validate()?;
    mesh.check().map_err(MeshError::InvalidInput)?;
    if mesh.faces.len() >= u32::MAX as usize / 4 {
        return Err(MeshError::InvalidInput(format!(
            "{} faces: too many",
            mesh.faces.len()
        )));
    }
    if views.len() >= labeling::NO_LABEL as usize {
        return Err(MeshError::InvalidInput(format!(
            "{} views: at most {} are supported",
            views.len(),
            labeling::NO_LABEL - 1
        )));
    }
    let prepared = views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let pinhole = Pinhole::from_camera(v.camera)
                .map_err(|e| MeshError::InvalidInput(format!("view {i}: {e}")))?;
            let (w, h) = (v.camera.width as usize, v.camera.height as usize);
            if v.rgb.len() != w * h * 3 {
                return Err(MeshError::InvalidInput(format!(
                    "view {i}: {} bytes of RGB for a {w}×{h} camera (expected {})",
                    v.rgb.len(),
                    w * h * 3
                )));
            }
            if !v.cam_from_world.is_finite() {
                return Err(MeshError::InvalidInput(format!(
                    "view {i}: the pose is not finite"
                )));
            }
            Ok(PreparedView {
                view: v,
                pinhole,
                width: w,
                height: h,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()
        .map_err(|e| MeshError::InvalidInput(format!("cannot start worker threads: {e}")))?;
    pool.install(|| run(mesh, &prepared, options))
}

fn run(
    mesh: &TriangleMesh,
    views: &[PreparedView],
    options: &TextureOptions,
) -> Result<(TexturedMesh, TextureReport), MeshError> {
    let t_start = Instant::now();
    let mut report = TextureReport::default();

    let t = Instant::now();
    let adjacency = labeling::face_adjacency(&mesh.faces);
    let candidates = views::candidates(mesh, views, options)?;
    report.times_s.visibility_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let mut labels = labeling::label_faces(&candidates, &adjacency, options);
    report.times_s.labeling_s = t.elapsed().as_secs_f64();
    report.seam_edges = adjacency
        .iter()
        .enumerate()
        .flat_map(|(f, nb)| nb.iter().map(move |&g| (f, g)))
        .filter(|&(f, g)| {
            g != labeling::NO_FACE && (f as u32) < g && labels[f] != labels[g as usize]
        })
        .count();

    let t = Instant::now();
    let charts = patches::charts(&labels, &adjacency);
    report.charts = charts.len();
    let (mut patch_list, oversized) =
        patches::build_patches(mesh, views, &labels, &charts, options);
    // A face whose own projection is larger than a page gets a flat colour.
    for f in oversized {
        labels[f as usize] = labeling::NO_LABEL;
    }
    report.times_s.patches_s = t.elapsed().as_secs_f64();
    report.faces_without_view = labels.iter().filter(|&&l| l == labeling::NO_LABEL).count();
    report.faces_textured = labels.len() - report.faces_without_view;

    let t = Instant::now();
    let leveling = leveling::global_leveling(mesh, views, &labels, &adjacency, options);
    report.seam_jump_before = leveling.jump_before;
    report.seam_jump_after = leveling.jump_after;
    report.leveling_iterations = leveling.iterations;
    leveling::apply(
        &mut patch_list,
        &leveling,
        mesh,
        &labels,
        &adjacency,
        options,
    );
    report.times_s.leveling_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (textured, atlas_stats) = atlas::build(mesh, &labels, patch_list, options)?;
    report.patches = atlas_stats.patches;
    report.pages = textured.pages.len();
    report.atlas_fill = atlas_stats.fill;
    report.times_s.atlas_s = t.elapsed().as_secs_f64();
    report.times_s.total_s = t_start.elapsed().as_secs_f64();
    Ok((textured, report))
}

#[cfg(test)]
mod tests;
