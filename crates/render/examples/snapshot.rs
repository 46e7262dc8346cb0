//! Renders every camera of the rig once and writes the frames as PGM/PPM files.
//!
//! `cargo run -p m7-render --release --example snapshot -- OUT_DIR [x y z yaw_deg] [seconds]`
use render::scenes;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = std::path::PathBuf::from(args.first().map(String::as_str).unwrap_or("."));
    let num = |i: usize, d: f64| -> Result<f64, Box<dyn std::error::Error>> {
        Ok(match args.get(i) {
            Some(s) => s.parse()?,
            None => d,
        })
    };
    let pos = [num(1, 10.5)?, num(2, 8.5)?, num(3, 2.5)?];
    let yaw = num(4, 90.0)?.to_radians();
    let seconds = num(5, 3.0)?;
    std::fs::create_dir_all(&out)?;
    let (mut r, cams) = scenes::asset_renderer(1)?;
    eprintln!("adapter: {}", r.adapter());
    let scene = scenes::arena_scene(1, seconds);
    let reqs = scenes::rig_requests(&cams, pos, yaw);
    let mut err = None;
    r.render(&scene, &reqs, false, |f| {
        let c = &cams[f.camera];
        let k = &c.model.intrinsics;
        let rgb = c.pixel_format == msgs::pixel_format::RGB8;
        let ext = if rgb { "ppm" } else { "pgm" };
        let mut data = format!(
            "P{}\n{} {}\n255\n",
            if rgb { 6 } else { 5 },
            k.width,
            k.height
        )
        .into_bytes();
        data.extend_from_slice(f.pixels);
        if let Err(e) = std::fs::write(out.join(format!("{}.{ext}", c.model.name)), data) {
            err = Some(e);
        }
    })?;
    if let Some(e) = err {
        return Err(e.into());
    }
    Ok(())
}
