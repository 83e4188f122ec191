//! `cairn report`: the HTML report of a folder Cairn wrote (`cairn_pipeline::report`), and the line every
//! stage prints to point at it.

use std::path::{Path, PathBuf};

use anyhow::Result;
use cairn_pipeline::{ReportOptions, write_report};
use clap::Args;

#[derive(Args)]
pub struct ReportArgs {
    /// A folder Cairn wrote: a workspace (`reconstruct`, `sfm`, `dense`, `mesh`, `demo`) or a `nerf train`
    /// output folder. The page goes to FOLDER/report/index.html.
    folder: PathBuf,
    /// Open the page in the desktop's browser as well (where there is one).
    #[arg(long)]
    open: bool,
    /// Points the 3-D viewer draws over all clouds; larger clouds are sampled evenly, and linked in full.
    #[arg(long, default_value_t = ReportOptions::default().max_points)]
    max_points: usize,
    /// Triangles per mesh in the 3-D viewer; larger meshes are simplified for the page.
    #[arg(long, default_value_t = ReportOptions::default().max_mesh_faces)]
    max_mesh_faces: usize,
    /// Photos embedded in the page as thumbnails (the others are linked from `images/`).
    #[arg(long, default_value_t = ReportOptions::default().max_thumbnails)]
    max_thumbnails: usize,
}

pub fn run(args: ReportArgs) -> Result<()> {
    let options = ReportOptions {
        max_points: args.max_points,
        max_mesh_faces: args.max_mesh_faces,
        max_thumbnails: args.max_thumbnails,
        ..ReportOptions::default()
    };
    let s = write_report(&args.folder, &options)?;
    let view = if s.points + s.cameras > 0 {
        format!(
            "{} points and {} cameras in the 3-D view",
            s.points, s.cameras
        )
    } else {
        "no 3-D view".into()
    };
    println!(
        "report: {} ({:.1} MB; {view}; {}; {:.1} s)",
        s.path.display(),
        s.bytes as f64 / 1e6,
        if s.sections.is_empty() {
            "no sections".to_string()
        } else {
            s.sections.join(", ")
        },
        s.seconds
    );
    if args.open {
        open_in_browser(&s.path);
    }
    Ok(())
}

/// Prints where the stage's report is, when it was written.
pub fn print_path(root: &Path) {
    let page = root.join("report").join("index.html");
    if page.is_file() {
        println!("report: {}", page.display());
    }
}

fn open_in_browser(page: &Path) {
    let page = page.canonicalize().unwrap_or_else(|_| page.to_path_buf());
    let tries: &[(&str, &[&str])] = if cfg!(target_os = "macos") {
        &[("open", &[])]
    } else if cfg!(windows) {
        &[("cmd", &["/C", "start", ""])]
    } else {
        &[
            ("xdg-open", &[]),
            ("sensible-browser", &[]),
            ("chromium", &[]),
            ("firefox", &[]),
        ]
    };
    for (program, pre) in tries {
        let spawned = std::process::Command::new(program)
            .args(*pre)
            .arg(&page)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn();
        if spawned.is_ok() {
            return;
        }
    }
    eprintln!("no browser found here; open the file above in one");
}
