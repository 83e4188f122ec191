//! The surface stages: the dense cloud in, meshes and a textured mesh out, in the dense workspace.
//!
//! ```text
//! dense/K/meshed-poisson.ply      screened Poisson (vertex colours and normals), as COLMAP's poisson_mesher
//! dense/K/meshed-delaunay.ply     Delaunay + visibility graph cut, as COLMAP's delaunay_mesher
//! dense/K/textured.obj, .mtl, textured_pageN.png   the textured mesh (MeshLab, Blender)
//! dense/K/textured.glb            the same as one binary glTF (the web, Blender, three.js)
//! report/mesh-{poisson,delaunay}.json, report/texture.json
//! report/mesh-{poisson,delaunay,textured}-{front,back}.png   each mesh rendered from two sides
//! report/texture-held-out/NAME.png   with a held-out score: the photo, the textured mesh, the vertex colours
//! ```
//!
//! [`mesh`] reads `fused.ply` (and, for Delaunay, `fused.ply.vis`, `stereo/fusion.cfg` and the dense
//! model for the cameras); [`texture`] reads a mesh, the dense model and the undistorted photos.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use cairn_core::{Camera, CameraModel, Progress, Rigid3, Stage};
use cairn_io::colmap::{read_fusion_config, read_fusion_visibility, read_model};
use cairn_io::mesh::{TexturedMesh, TriangleMesh};
use cairn_io::ply::{PlyOptions, read_mesh_ply, read_ply, write_mesh_ply};
use cairn_mesh::delaunay::{DelaunayOptions, DelaunayReport, delaunay_mesh};
use cairn_mesh::poisson::{PoissonOptions, PoissonReport, poisson};
use cairn_mesh::render::{NO_FACE, rasterize, render_textured, render_vertex_colors};
use cairn_mesh::texture::{TextureOptions, TextureReport, TextureView, texture_mesh};
use cairn_mesh::topology::{Topology, topology};
use cairn_scene::Reconstruction;
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use crate::dense::DenseWorkspace;
use crate::{PipelineError, Workspace, with_threads, write_json};

/// How the surface is built from the dense cloud.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MeshMethod {
    /// Screened Poisson reconstruction: smooth and watertight, for objects and closed scenes.
    Poisson,
    /// Delaunay tetrahedralisation with a visibility graph cut: no bulges where the cloud ends, for large
    /// outdoor scenes.
    Delaunay,
}

impl MeshMethod {
    pub fn name(self) -> &'static str {
        match self {
            MeshMethod::Poisson => "poisson",
            MeshMethod::Delaunay => "delaunay",
        }
    }
}

impl FromStr for MeshMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "poisson" => Ok(MeshMethod::Poisson),
            "delaunay" => Ok(MeshMethod::Delaunay),
            other => Err(format!(
                "unknown meshing method {other:?} (poisson or delaunay)"
            )),
        }
    }
}

impl DenseWorkspace {
    /// The mesh a method writes (COLMAP's names).
    pub fn mesh(&self, method: MeshMethod) -> PathBuf {
        self.root.join(format!("meshed-{}.ply", method.name()))
    }
    pub fn textured_obj(&self) -> PathBuf {
        self.root.join("textured.obj")
    }
    pub fn textured_glb(&self) -> PathBuf {
        self.root.join("textured.glb")
    }
}

/// Options of [`mesh`].
#[derive(Clone, Debug, Serialize)]
pub struct MeshOptions {
    /// Which dense workspace (`dense/K`). Default 0.
    pub model: usize,
    /// Default [`MeshMethod::Poisson`].
    pub method: MeshMethod,
    pub poisson: PoissonOptions,
    pub delaunay: DelaunayOptions,
    /// Render the mesh from two sides into `report/`. Default true.
    pub figures: bool,
    /// Worker threads; `None`: the caller's rayon pool.
    pub threads: Option<usize>,
}

impl Default for MeshOptions {
    fn default() -> Self {
        Self {
            model: 0,
            method: MeshMethod::Poisson,
            poisson: PoissonOptions::default(),
            delaunay: DelaunayOptions::default(),
            figures: true,
            threads: None,
        }
    }
}

fn invalid(e: cairn_mesh::MeshError) -> PipelineError {
    match e {
        cairn_mesh::MeshError::InvalidOption { field, message } => PipelineError::InvalidOption {
            name: field,
            reason: message,
        },
        other => PipelineError::InvalidOption {
            name: "mesh",
            reason: other.to_string(),
        },
    }
}

impl MeshOptions {
    pub fn validate(&self) -> Result<(), PipelineError> {
        match self.method {
            MeshMethod::Poisson => self.poisson.validate().map_err(invalid),
            MeshMethod::Delaunay => self.delaunay.validate().map_err(invalid),
        }
    }
}

/// What the mesher did: `report/mesh-METHOD.json`.
#[derive(Clone, Debug, Serialize)]
pub struct MeshReport {
    pub method: MeshMethod,
    pub path: String,
    pub input_points: usize,
    pub vertices: usize,
    pub faces: usize,
    /// Boundary and non-manifold edges, connected components.
    pub topology: Topology,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub poisson: Option<PoissonReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delaunay: Option<DelaunayReport>,
    pub seconds: f64,
    pub options: MeshOptions,
}

impl std::fmt::Display for MeshReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "mesh ({}): {} points -> {} vertices, {} faces in {:.1} s",
            self.method.name(),
            self.input_points,
            self.vertices,
            self.faces,
            self.seconds
        )?;
        writeln!(
            f,
            "  {} components, {} boundary edges, {} non-manifold edges",
            self.topology.components,
            self.topology.boundary_edges,
            self.topology.non_manifold_edges
        )?;
        if let Some(p) = &self.poisson
            && p.trim_applied < self.options.poisson.trim
        {
            writeln!(
                f,
                "  trimmed at density {:.2} instead of {}: the cloud is sparser than that (median {:.2})",
                p.trim_applied, self.options.poisson.trim, p.density_median
            )?;
        }
        write!(f, "  written to {}", self.path)
    }
}

/// The mesh of [`mesh`] and its report.
#[derive(Clone, Debug)]
pub struct MeshOutput {
    pub mesh: TriangleMesh,
    pub report: MeshReport,
}

/// Meshes `dense/K/fused.ply` of `workspace` with `options.method` into `dense/K/meshed-METHOD.ply`.
/// Reports [`Stage::Meshing`] (one unit: the solver reports no finer progress).
pub fn mesh(
    workspace: &Workspace,
    options: &MeshOptions,
    progress: &dyn Progress,
) -> Result<MeshOutput, PipelineError> {
    options.validate()?;
    with_threads(options.threads, || {
        mesh_in_pool(workspace, options, progress)
    })?
}

fn mesh_in_pool(
    workspace: &Workspace,
    options: &MeshOptions,
    progress: &dyn Progress,
) -> Result<MeshOutput, PipelineError> {
    let start = Instant::now();
    let dense = DenseWorkspace {
        root: workspace.dense(options.model),
    };
    let fused = dense.fused();
    if !fused.is_file() {
        return Err(PipelineError::NoDenseCloud { path: fused });
    }
    let cloud = read_ply(&fused)?;
    let mesh_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| PipelineError::Mesh { path, source }
    };
    progress.begin(Stage::Meshing, 1);
    let (mesh, poisson_report, delaunay_report) = match options.method {
        MeshMethod::Poisson => {
            let Some(normals) = &cloud.normals else {
                return Err(PipelineError::Mesh {
                    path: fused,
                    source: cairn_mesh::MeshError::InvalidInput(
                        "the cloud has no normals, which Poisson needs".into(),
                    ),
                });
            };
            let (mesh, report) = poisson(
                &cloud.positions,
                normals,
                cloud.colors.as_deref(),
                &options.poisson,
            )
            .map_err(mesh_err(&fused))?;
            (mesh, Some(report), None)
        }
        MeshMethod::Delaunay => {
            let vis_path = dense.fused_visibility();
            let visibility = read_fusion_visibility(&vis_path)?;
            if visibility.len() != cloud.len() {
                return Err(PipelineError::Mesh {
                    path: vis_path,
                    source: cairn_mesh::MeshError::InvalidInput(format!(
                        "{} visibility lists for the {} points of fused.ply",
                        visibility.len(),
                        cloud.len()
                    )),
                });
            }
            let centers = fusion_camera_centers(&dense)?;
            let (mesh, report) = delaunay_mesh(
                &cloud.positions,
                cloud.colors.as_deref(),
                &visibility,
                &centers,
                &options.delaunay,
            )
            .map_err(mesh_err(&vis_path))?;
            (mesh, None, Some(report))
        }
    };
    progress.advance_to(1);
    progress.end();
    let path = dense.mesh(options.method);
    write_mesh_ply(&path, &mesh, PlyOptions::default())?;
    if options.figures {
        let model = read_model(&dense.sparse())?;
        let name = format!("mesh-{}", options.method.name());
        write_mesh_figures(&workspace.report(), &name, &mesh, &model)?;
    }
    let report = MeshReport {
        method: options.method,
        path: path.display().to_string(),
        input_points: cloud.len(),
        vertices: mesh.num_vertices(),
        faces: mesh.num_faces(),
        topology: topology(&mesh.faces, mesh.num_vertices()),
        poisson: poisson_report,
        delaunay: delaunay_report,
        seconds: start.elapsed().as_secs_f64(),
        options: options.clone(),
    };
    write_json(
        &workspace
            .report()
            .join(format!("mesh-{}.json", options.method.name())),
        &report,
    )?;
    crate::refresh_report(workspace.root());
    Ok(MeshOutput { mesh, report })
}

/// The camera centres in the order `fused.ply.vis` indexes them: the images of `stereo/fusion.cfg`.
fn fusion_camera_centers(dense: &DenseWorkspace) -> Result<Vec<[f64; 3]>, PipelineError> {
    let cfg = dense.stereo().join("fusion.cfg");
    let names = read_fusion_config(&cfg)?;
    let model = read_model(&dense.sparse())?;
    names
        .iter()
        .map(|name| {
            let image =
                model
                    .images()
                    .find(|i| &i.name == name)
                    .ok_or_else(|| PipelineError::Mesh {
                        path: cfg.clone(),
                        source: cairn_mesh::MeshError::InvalidInput(format!(
                            "{name} is not an image of the dense model"
                        )),
                    })?;
            let c = image.cam_from_world.inverse().translation;
            Ok([c.x, c.y, c.z])
        })
        .collect()
}

/// Options of [`texture`].
#[derive(Clone, Debug, Serialize)]
pub struct TextureStageOptions {
    /// Which dense workspace (`dense/K`). Default 0.
    pub model: usize,
    /// Which mesh to texture; `None`: the Delaunay mesh when there is one (it follows the photos'
    /// surface where Poisson smooths), else the Poisson mesh.
    pub mesh: Option<MeshMethod>,
    pub texture: TextureOptions,
    /// Hold every N-th photo (the 2nd, the (N+1)-th, ...) out of texturing and score the textured mesh
    /// rendered into them against the photos ([`HeldOutScore`]). `None` (the default) uses every photo.
    pub hold_out_every: Option<usize>,
    /// Render the textured mesh from two sides into `report/`. Default true.
    pub figures: bool,
    pub threads: Option<usize>,
}

impl Default for TextureStageOptions {
    fn default() -> Self {
        Self {
            model: 0,
            mesh: None,
            texture: TextureOptions::default(),
            hold_out_every: None,
            figures: true,
            threads: None,
        }
    }
}

/// The textured mesh rendered into photos that texturing did not use, against those photos, over the
/// pixels the mesh covers; and the same mesh, and the Poisson mesh, with their vertex colours rendered
/// the same way (when they have colours): how much the texture adds.
#[derive(Clone, Debug, Serialize)]
pub struct HeldOutScore {
    pub names: Vec<String>,
    pub psnr_textured_db: f64,
    /// The textured mesh with vertex colours from the same photos (the mean of those that see a vertex).
    pub psnr_vertex_colors_db: Option<f64>,
    /// The workspace's Poisson mesh with vertex colours from the same photos (when there is one): the
    /// usual untextured result, over the pixels both meshes cover.
    pub psnr_poisson_vertex_colors_db: Option<f64>,
    pub pixels: usize,
}

/// What texturing did: `report/texture.json`.
#[derive(Clone, Debug, Serialize)]
pub struct TextureStageReport {
    pub mesh: String,
    pub obj: String,
    pub glb: String,
    pub texture: TextureReport,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub held_out: Option<HeldOutScore>,
    pub seconds: f64,
    pub options: TextureStageOptions,
}

impl std::fmt::Display for TextureStageReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = &self.texture;
        writeln!(
            f,
            "texture: {} faces textured, {} without a view, {} charts on {} pages in {:.1} s",
            t.faces_textured, t.faces_without_view, t.charts, t.pages, self.seconds
        )?;
        let s = &t.times_s;
        writeln!(
            f,
            "  visibility {:.1} s, labelling {:.1} s, patches {:.1} s, levelling {:.1} s, atlas {:.1} s",
            s.visibility_s, s.labeling_s, s.patches_s, s.leveling_s, s.atlas_s
        )?;
        if let Some(h) = self.held_out.as_ref().filter(|h| h.pixels == 0) {
            writeln!(
                f,
                "  held-out photos ({}): the mesh covers none of their pixels, no score",
                h.names.join(", ")
            )?;
        } else if let Some(h) = &self.held_out {
            write!(
                f,
                "  held-out photos ({}): textured {:.2} dB",
                h.names.join(", "),
                h.psnr_textured_db
            )?;
            if let Some(v) = h.psnr_vertex_colors_db {
                write!(f, ", its vertex colours {v:.2} dB")?;
            }
            if let Some(v) = h.psnr_poisson_vertex_colors_db {
                write!(f, ", the Poisson mesh's vertex colours {v:.2} dB")?;
            }
            writeln!(f)?;
        }
        write!(f, "  written to {} and {}", self.obj, self.glb)
    }
}

/// The textured mesh of [`texture`] and its report.
#[derive(Clone, Debug)]
pub struct TextureOutput {
    pub mesh: TexturedMesh,
    pub report: TextureStageReport,
}

/// The undistorted views of a dense workspace: the dense model's images with their photos.
pub struct DenseViews {
    pub model: Reconstruction,
    pub names: Vec<String>,
    pub cameras: Vec<Camera>,
    pub cam_from_world: Vec<Rigid3>,
    pub rgb: Vec<Vec<u8>>,
}

impl DenseViews {
    /// Reads `dense/K/sparse` and the photos of its registered images in `dense/K/images`.
    pub fn read(dense: &DenseWorkspace) -> Result<Self, PipelineError> {
        let sparse = dense.sparse();
        if !sparse.is_dir() {
            return Err(PipelineError::NoModel { path: sparse });
        }
        let model = read_model(&sparse)?;
        let mut views = DenseViews {
            names: Vec::new(),
            cameras: Vec::new(),
            cam_from_world: Vec::new(),
            rgb: Vec::new(),
            model: Reconstruction::default(),
        };
        let mut images: Vec<_> = model.images().filter(|i| i.is_registered()).collect();
        images.sort_by(|a, b| a.name.cmp(&b.name));
        for image in images {
            let camera = model
                .camera(image.camera_id())
                .ok_or_else(|| PipelineError::Mesh {
                    path: sparse.clone(),
                    source: cairn_mesh::MeshError::InvalidInput(format!(
                        "image {} has no camera",
                        image.name
                    )),
                })?
                .clone();
            let path = dense.images().join(&image.name);
            let rgb = cairn_features::image::load_image(&path)?.to_rgb8();
            if (rgb.width() as u64, rgb.height() as u64) != (camera.width, camera.height) {
                return Err(PipelineError::Mesh {
                    path,
                    source: cairn_mesh::MeshError::InvalidInput(format!(
                        "the photo is {}x{} but its camera {}x{}",
                        rgb.width(),
                        rgb.height(),
                        camera.width,
                        camera.height
                    )),
                });
            }
            views.names.push(image.name.clone());
            views.cam_from_world.push(image.cam_from_world);
            views.cameras.push(camera);
            views.rgb.push(rgb.into_raw());
        }
        views.model = model;
        Ok(views)
    }

    pub fn texture_views(&self) -> Vec<TextureView<'_>> {
        (0..self.names.len())
            .map(|i| TextureView {
                camera: &self.cameras[i],
                cam_from_world: self.cam_from_world[i],
                rgb: &self.rgb[i],
            })
            .collect()
    }
}

/// Textures a mesh of `dense/K` from the undistorted photos into `textured.obj` (+ `.mtl` and PNG pages)
/// and `textured.glb`. Reports [`Stage::Texturing`] (one unit).
pub fn texture(
    workspace: &Workspace,
    options: &TextureStageOptions,
    progress: &dyn Progress,
) -> Result<TextureOutput, PipelineError> {
    options.texture.validate().map_err(invalid)?;
    if options.hold_out_every.is_some_and(|n| n < 2) {
        return Err(PipelineError::InvalidOption {
            name: "hold_out_every",
            reason: "must be at least 2 (every photo held out leaves none to texture from)".into(),
        });
    }
    with_threads(options.threads, || {
        texture_in_pool(workspace, options, progress)
    })?
}

fn texture_in_pool(
    workspace: &Workspace,
    options: &TextureStageOptions,
    progress: &dyn Progress,
) -> Result<TextureOutput, PipelineError> {
    let start = Instant::now();
    let dense = DenseWorkspace {
        root: workspace.dense(options.model),
    };
    let mesh_path = match options.mesh {
        Some(method) => dense.mesh(method),
        None => [MeshMethod::Delaunay, MeshMethod::Poisson]
            .into_iter()
            .map(|m| dense.mesh(m))
            .find(|p| p.is_file())
            .unwrap_or_else(|| dense.mesh(MeshMethod::Poisson)),
    };
    if !mesh_path.is_file() {
        return Err(PipelineError::NoMesh { path: mesh_path });
    }
    let mesh = read_mesh_ply(&mesh_path)?;
    let views = DenseViews::read(&dense)?;
    let all = views.texture_views();
    let held_out = |i: usize| options.hold_out_every.is_some_and(|n| i % n == 1);
    let used: Vec<TextureView> = (0..all.len())
        .filter(|&i| !held_out(i))
        .map(|i| all[i])
        .collect();
    progress.begin(Stage::Texturing, 1);
    let (textured, report) =
        texture_mesh(&mesh, &used, &options.texture).map_err(|source| PipelineError::Mesh {
            path: mesh_path.clone(),
            source,
        })?;
    progress.advance_to(1);
    progress.end();
    let held_out_score = options.hold_out_every.map(|_| {
        let indices: Vec<usize> = (0..all.len()).filter(|&i| held_out(i)).collect();
        let figures = options
            .figures
            .then(|| workspace.report().join("texture-held-out"));
        let poisson_path = dense.mesh(MeshMethod::Poisson);
        let poisson = (mesh_path != poisson_path && poisson_path.is_file())
            .then(|| read_mesh_ply(&poisson_path))
            .transpose()?;
        score_held_out(
            &mesh,
            &textured,
            poisson.as_ref().or(Some(&mesh)),
            &all,
            &indices,
            &views.names,
            figures.as_deref(),
        )
    });
    let held_out_score = held_out_score.transpose()?;
    let obj = dense.textured_obj();
    let glb = dense.textured_glb();
    cairn_io::obj::write_obj(&obj, &textured)?;
    cairn_io::glb::write_glb(&glb, &textured)?;
    if options.figures {
        write_textured_figures(
            &workspace.report(),
            "mesh-textured",
            &textured,
            &views.model,
        )?;
    }
    let report = TextureStageReport {
        mesh: mesh_path.display().to_string(),
        obj: obj.display().to_string(),
        glb: glb.display().to_string(),
        texture: report,
        held_out: held_out_score,
        seconds: start.elapsed().as_secs_f64(),
        options: options.clone(),
    };
    write_json(&workspace.report().join("texture.json"), &report)?;
    crate::refresh_report(workspace.root());
    Ok(TextureOutput {
        mesh: textured,
        report,
    })
}

/// `mesh` with each vertex coloured by the mean of the photos in `views` that see it (its projection's
/// depth within 1 % of the mesh's depth there): the vertex-coloured baseline from the same photos the
/// texture had (the fused cloud's colours also average the held-out photos, which would favour them).
fn recolored(
    mesh: &TriangleMesh,
    views: &[TextureView],
) -> Result<TriangleMesh, cairn_mesh::MeshError> {
    let mut sum = vec![[0.0f64; 4]; mesh.positions.len()];
    for view in views {
        let (w, h) = (view.camera.width as u32, view.camera.height as u32);
        let pose = &view.cam_from_world;
        let buffer = rasterize(&mesh.positions, &mesh.faces, view.camera, pose, w, h)?;
        for (v, acc) in mesh.positions.iter().zip(sum.iter_mut()) {
            let cam = pose.apply(&Vector3::from(*v));
            if cam.z <= 0.0 {
                continue;
            }
            let Some(px) = view.camera.img_from_cam(&cam) else {
                continue;
            };
            let (x, y) = (px.x.floor(), px.y.floor());
            if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
                continue;
            }
            let k = y as usize * w as usize + x as usize;
            if (buffer.depth[k] as f64 - cam.z).abs() > 0.01 * cam.z {
                continue;
            }
            for (a, &c) in acc.iter_mut().zip(&view.rgb[3 * k..3 * k + 3]) {
                *a += c as f64;
            }
            acc[3] += 1.0;
        }
    }
    let old = mesh.colors.as_deref();
    let colors = sum
        .iter()
        .enumerate()
        .map(|(i, s)| {
            if s[3] > 0.0 {
                [0, 1, 2].map(|c| (s[c] / s[3]).round() as u8)
            } else {
                old.map_or([128; 3], |o| o[i])
            }
        })
        .collect();
    Ok(TriangleMesh {
        colors: Some(colors),
        ..mesh.clone()
    })
}

/// See [`HeldOutScore`]. `poisson`: the workspace's Poisson mesh, whose vertex colours are scored too,
/// over the pixels both meshes cover. Vertex colours are taken anew from the photos texturing used.
fn score_held_out(
    mesh: &TriangleMesh,
    textured: &TexturedMesh,
    poisson: Option<&TriangleMesh>,
    views: &[TextureView],
    indices: &[usize],
    names: &[String],
    figures: Option<&Path>,
) -> Result<HeldOutScore, PipelineError> {
    // An empty Poisson mesh covers no pixel and would leave none to compare.
    let poisson = poisson.filter(|p| !p.faces.is_empty());
    let used: Vec<TextureView> = (0..views.len())
        .filter(|i| !indices.contains(i))
        .map(|i| views[i])
        .collect();
    let recolor_err = |source| PipelineError::Mesh {
        path: PathBuf::from("held-out scoring"),
        source,
    };
    let mesh = &recolored(mesh, &used).map_err(recolor_err)?;
    let poisson = poisson
        .map(|p| recolored(p, &used))
        .transpose()
        .map_err(recolor_err)?;
    let poisson = poisson.as_ref();
    // Squared errors of: the texture, the mesh's vertex colours, the Poisson mesh's vertex colours.
    let mut se = [0.0f64; 3];
    let mut pixels = 0usize;
    for &i in indices {
        let view = &views[i];
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let (wu, hu) = (w as u32, h as u32);
        let mesh_err = |source| PipelineError::Mesh {
            path: PathBuf::from(&names[i]),
            source,
        };
        let pose = &view.cam_from_world;
        let covered = |m: &TriangleMesh| {
            rasterize(&m.positions, &m.faces, view.camera, pose, wu, hu)
                .map(|b| b.face.iter().map(|&f| f != NO_FACE).collect::<Vec<bool>>())
                .map_err(mesh_err)
        };
        let vertex_colors = |m: &TriangleMesh| {
            m.colors
                .is_some()
                .then(|| render_vertex_colors(m, view.camera, pose, wu, hu, [0; 3]))
                .transpose()
                .map_err(mesh_err)
        };
        let mut coverage = covered(mesh)?;
        if let Some(p) = poisson {
            for (c, q) in coverage.iter_mut().zip(covered(p)?) {
                *c &= q;
            }
        }
        let renders = [
            Some(render_textured(textured, view.camera, pose, wu, hu, [0; 3]).map_err(mesh_err)?),
            vertex_colors(mesh)?,
            match poisson {
                Some(p) => vertex_colors(p)?,
                None => None,
            },
        ];
        for (k, &c) in coverage.iter().enumerate() {
            if !c {
                continue;
            }
            pixels += 1;
            for (s, render) in se.iter_mut().zip(&renders) {
                if let Some(r) = render {
                    for ch in 0..3 {
                        *s += (r[3 * k + ch] as f64 - view.rgb[3 * k + ch] as f64).powi(2);
                    }
                }
            }
        }
        if let Some(dir) = figures {
            // The photo, the textured mesh and the vertex colours side by side.
            let mut img = image::RgbImage::new(3 * wu, hu);
            for (k, rgb) in [Some(view.rgb), renders[0].as_deref(), renders[1].as_deref()]
                .iter()
                .enumerate()
            {
                let Some(rgb) = rgb else { continue };
                for y in 0..h {
                    for x in 0..w {
                        let p = 3 * (y * w + x);
                        img.put_pixel(
                            (k * w + x) as u32,
                            y as u32,
                            image::Rgb([rgb[p], rgb[p + 1], rgb[p + 2]]),
                        );
                    }
                }
            }
            let stem = Path::new(&names[i])
                .file_stem()
                .map_or_else(|| names[i].clone(), |s| s.to_string_lossy().into_owned());
            std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
            cairn_plot::save_png(&img, &dir.join(format!("{stem}.png")))?;
        }
    }
    // No pixel compared is no score (NaN, `null` in the JSON), not a perfect one.
    let psnr = |se: f64| {
        if pixels == 0 {
            return f64::NAN;
        }
        let mse = se / (3 * pixels) as f64;
        10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
    };
    Ok(HeldOutScore {
        names: indices.iter().map(|&i| names[i].clone()).collect(),
        psnr_textured_db: psnr(se[0]),
        psnr_vertex_colors_db: Some(psnr(se[1])),
        psnr_poisson_vertex_colors_db: poisson.map(|_| psnr(se[2])),
        pixels,
    })
}

/// Two virtual cameras that frame `positions`: one looking as the first photo does, one from the
/// opposite side (the same "down"), 800 × 600 pixels, aimed at the centre of the points' 5–95 %
/// range on each axis (far ground and stray points do not shrink the view) from far enough to hold it.
pub fn figure_cameras(positions: &[[f64; 3]], model: &Reconstruction) -> [(Camera, Rigid3); 2] {
    let (mut lo, mut hi) = ([0.0f64; 3], [0.0f64; 3]);
    if !positions.is_empty() {
        for k in 0..3 {
            let mut v: Vec<f64> = positions.iter().map(|p| p[k]).collect();
            v.sort_unstable_by(f64::total_cmp);
            lo[k] = v[v.len() / 20];
            hi[k] = v[v.len() - 1 - v.len() / 20];
        }
    }
    let center = Vector3::from_fn(|k, _| 0.5 * (lo[k] + hi[k]));
    let radius = (0..3)
        .map(|k| (hi[k] - lo[k]).powi(2))
        .sum::<f64>()
        .sqrt()
        .max(1e-9)
        * 0.5;
    let first = model
        .images()
        .filter(|i| i.is_registered())
        .min_by(|a, b| a.name.cmp(&b.name));
    let (forward, down) = first.map_or((Vector3::z(), Vector3::y()), |image| {
        let r = image.cam_from_world.rotation.inverse();
        (r * Vector3::z(), r * Vector3::y())
    });
    let (width, height, focal) = (800u64, 600u64, 700.0);
    let camera = Camera::new(
        cairn_core::CameraId(1),
        CameraModel::Pinhole,
        width,
        height,
        vec![focal, focal, width as f64 / 2.0, height as f64 / 2.0],
    )
    .expect("valid pinhole parameters");
    // Far enough that a sphere of `radius` fits the shorter half-side (300 px at f = 700).
    let distance = radius * (1.0 + (focal / 300.0f64).powi(2)).sqrt() * 1.1;
    let pose = |fwd: Vector3<f64>| {
        let z = fwd;
        let x = down.cross(&z).try_normalize(1e-9).unwrap_or_else(|| {
            z.cross(&Vector3::x())
                .try_normalize(1e-9)
                .unwrap_or(Vector3::y())
        });
        let y = z.cross(&x);
        let world_from_cam = nalgebra::Matrix3::from_columns(&[x, y, z]);
        let rotation = UnitQuaternion::from_matrix(&world_from_cam.transpose());
        Rigid3::from_center(rotation, &(center - z * distance))
    };
    [(camera.clone(), pose(forward)), (camera, pose(-forward))]
}

/// A shaded render: colour × (0.35 + 0.65 |n·v|), the face normal lit from the camera, black background.
fn shade(
    positions: &[[f64; 3]],
    faces: &[[u32; 3]],
    camera: &Camera,
    cam_from_world: &Rigid3,
    color_at: impl Fn(usize, [f32; 3]) -> [f32; 3],
) -> Result<image::RgbImage, cairn_mesh::MeshError> {
    let (w, h) = (camera.width as u32, camera.height as u32);
    let buffer = rasterize(positions, faces, camera, cam_from_world, w, h)?;
    let center = cam_from_world.inverse().translation;
    let mut img = image::RgbImage::new(w, h);
    for y in 0..h as usize {
        for x in 0..w as usize {
            let k = y * w as usize + x;
            let face = buffer.face[k] as usize;
            if buffer.face[k] == NO_FACE {
                continue;
            }
            let [b1, b2] = buffer.barycentric[k];
            let bary = [1.0 - b1 - b2, b1, b2];
            let f = faces[face];
            let p = f.map(|v| Vector3::from(positions[v as usize]));
            let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
            let at = p[0] * bary[0] as f64 + p[1] * bary[1] as f64 + p[2] * bary[2] as f64;
            let view = (center - at).normalize();
            let lit = n
                .try_normalize(1e-30)
                .map_or(1.0, |n| 0.35 + 0.65 * n.dot(&view).abs()) as f32;
            let c = color_at(face, bary);
            img.put_pixel(
                x as u32,
                y as u32,
                image::Rgb(c.map(|v| (v * lit).round().clamp(0.0, 255.0) as u8)),
            );
        }
    }
    Ok(img)
}

fn write_mesh_figures(
    report_dir: &Path,
    name: &str,
    mesh: &TriangleMesh,
    model: &Reconstruction,
) -> Result<(), PipelineError> {
    for ((camera, pose), side) in figure_cameras(&mesh.positions, model)
        .iter()
        .zip(["front", "back"])
    {
        let img = shade(&mesh.positions, &mesh.faces, camera, pose, |face, b| {
            let f = mesh.faces[face];
            match &mesh.colors {
                Some(c) => {
                    let mut out = [0.0f32; 3];
                    for (k, &v) in f.iter().enumerate() {
                        for (o, &ch) in out.iter_mut().zip(&c[v as usize]) {
                            *o += b[k] * ch as f32;
                        }
                    }
                    out
                }
                None => [200.0; 3],
            }
        })
        .map_err(|source| PipelineError::Mesh {
            path: report_dir.to_path_buf(),
            source,
        })?;
        cairn_plot::save_png(&img, &report_dir.join(format!("{name}-{side}.png")))?;
    }
    Ok(())
}

fn write_textured_figures(
    report_dir: &Path,
    name: &str,
    mesh: &TexturedMesh,
    model: &Reconstruction,
) -> Result<(), PipelineError> {
    for ((camera, pose), side) in figure_cameras(&mesh.positions, model)
        .iter()
        .zip(["front", "back"])
    {
        let img = render_textured(
            mesh,
            camera,
            pose,
            camera.width as u32,
            camera.height as u32,
            [0; 3],
        )
        .map_err(|source| PipelineError::Mesh {
            path: report_dir.to_path_buf(),
            source,
        })?;
        let img = image::RgbImage::from_raw(camera.width as u32, camera.height as u32, img)
            .expect("the renderer writes width × height × 3 bytes");
        cairn_plot::save_png(&img, &report_dir.join(format!("{name}-{side}.png")))?;
    }
    Ok(())
}
