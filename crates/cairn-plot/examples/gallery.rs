//! Renders one figure of each kind into a folder, to look at: `cargo run -p cairn-plot --example gallery -- OUT`.

use cairn_plot::{Chart, PALETTE, hstack, save_png};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "gallery".into()));
    std::fs::create_dir_all(&out)?;
    // A ring of points seen from above, with two camera frusta.
    let pts: Vec<(f64, f64)> = (0..400)
        .map(|i| {
            let t = i as f64 * 0.05;
            (
                t.cos() * (3.0 + (7.0 * t).sin() * 0.3),
                t.sin() * (3.0 + (5.0 * t).cos() * 0.3) + 6.0,
            )
        })
        .collect();
    let frustum = |cx: f64, cz: f64| {
        let (a, b) = ((cx - 0.4, cz + 0.8), (cx + 0.4, cz + 0.8));
        vec![((cx, cz), a), ((cx, cz), b), (a, b)]
    };
    let mut segs = frustum(0.0, 0.0);
    segs.extend(frustum(1.5, 0.2));
    let left = Chart::new(560, 480)
        .title("Linear triangulation")
        .x_label("x (world units)")
        .y_label("z (world units)")
        .equal_aspect()
        .scatter("points", pts.clone(), PALETTE[0])
        .segments("cameras", segs.clone(), PALETTE[5])
        .render();
    let right = Chart::new(560, 480)
        .title("Non-linear triangulation")
        .x_label("x (world units)")
        .y_label("z (world units)")
        .equal_aspect()
        .scatter("points", pts, PALETTE[2])
        .segments("cameras", segs, PALETTE[5])
        .render();
    save_png(&hstack(&[&left, &right]), &out.join("triangulation.png"))?;
    let before: Vec<f64> = (0..2000)
        .map(|i| ((i * 7919) % 1000) as f64 / 1000.0 * 4.0)
        .collect();
    let after: Vec<f64> = before.iter().map(|e| e * e / 8.0).collect();
    let hist = Chart::new(640, 420)
        .title("Reprojection error")
        .x_label("error (px)")
        .y_label("observations")
        .x_range(0.0, 4.0)
        .bins(20)
        .histogram("before bundle adjustment", before, PALETTE[1])
        .histogram("after bundle adjustment", after, PALETTE[0])
        .render();
    save_png(&hist, &out.join("histogram.png"))?;
    println!("wrote {}", out.display());
    Ok(())
}
