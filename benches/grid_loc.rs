//! Grid localization per `down` frame on one core, on frames from the renderer saved as
//! fixtures (`benches/fixtures/grid_loc/down_<height>.png`, rendered when missing). `cargo
//! bench --bench grid_loc`.
//!
//! - `grid_loc/lines/<height>`: the line evidence (ridge and valley scans), the work OpenCV's
//!   `Canny` + `HoughLinesP` do in `python/bench_grid_opencv.py`, which times those on the
//!   same files and runs this bench between two of its passes for the ratio.
//! - `grid_loc/locate/<height>`: the whole locator (scan, lens, ICP, covariance) from a prior
//!   0.15 m and 2° off.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grid_loc::lines::{LinePoint, ScanConfig, scan};
use grid_loc::{GridConfig, GridLocator, Prior};
use nalgebra::{UnitQuaternion, Vector3};
use render::scenes;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use vision::Frame;

/// The fixtures' body poses: (name, x, y, height, roll, pitch, yaw) mid-game (seed 1, 10 s).
const POSES: [(&str, f64, f64, f64, f64, f64, f64); 3] = [
    ("1.0m", 6.3, 4.6, 1.0, 0.03, -0.02, 0.4),
    ("2.5m", 12.4, 7.3, 2.5, -0.05, 0.04, 1.1),
    ("4.0m", 14.2, 15.8, 4.0, 0.02, 0.06, -0.6),
];

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/fixtures/grid_loc")
}

fn fixture(cams: &[render::RenderCamera], down: usize, i: usize) -> Vec<u8> {
    let p = POSES[i];
    let path = dir().join(format!("down_{}.png", p.0));
    if let Ok(f) = std::fs::File::open(&path) {
        let mut r = png::Decoder::new(std::io::BufReader::new(f))
            .read_info()
            .unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        return buf;
    }
    std::fs::create_dir_all(dir()).unwrap();
    let (mut r, _) = scenes::asset_renderer(1).expect("a wgpu adapter to render the fixtures");
    let scene = scenes::arena_scene(1, 10.0);
    let pose = scenes::pose_of(&cams[down], [p.1, p.2, p.3], p.4, p.5, p.6);
    let req = render::Request {
        camera: down,
        start: pose,
        end: pose,
        frame: i as u64,
    };
    let mut px = Vec::new();
    r.render(&scene, &[req], false, |f| px = f.pixels.to_vec())
        .unwrap();
    let k = &cams[down].model.intrinsics;
    let file = std::fs::File::create(&path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), k.width, k.height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::High);
    enc.write_header().unwrap().write_image_data(&px).unwrap();
    px
}

fn bench(c: &mut Criterion) {
    let cams = scenes::asset_rig().expect("assets rig");
    let down = cams.iter().position(|c| c.model.name == "down").unwrap();
    let model = cams[down].model.clone();
    let k = model.intrinsics;
    let mut g = c.benchmark_group("grid_loc");
    g.sample_size(60);
    g.throughput(Throughput::Elements(1));
    let cfg = GridConfig::default();
    let mut loc = GridLocator::new(model, cfg).unwrap();
    for (i, p) in POSES.iter().enumerate() {
        let px = fixture(&cams, down, i);
        let header = msgs::FrameHeader {
            camera_id: msgs::camera_id::DOWN,
            width: k.width,
            height: k.height,
            stride: k.width,
            pixel_format: msgs::pixel_format::MONO8,
            ..Default::default()
        };
        let frame = Frame::packed(k.width as usize, k.height as usize, 1, &px).unwrap();
        // The scan's half-window at this height, as the locator sets it.
        let half = ((k.fx.min(k.fy) * cfg.line_width / p.3).ceil() as usize + 2).max(3);
        let att = UnitQuaternion::from_euler_angles(p.4, p.5, p.6);
        let prior = Prior {
            position: Vector3::new(p.1 + 0.15, p.2 - 0.1, p.3),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, 2f64.to_radians()) * att,
        };
        let fix = loc.locate(&header, &px, &prior);
        eprintln!(
            "{}: {} line points; {:?}",
            p.0,
            loc.line_points().len(),
            fix.as_ref().map(|f| (f.position, f.points))
        );
        let scfg: ScanConfig = cfg.scan;
        let mut pts: Vec<LinePoint> = Vec::new();
        g.bench_function(format!("lines/{}", p.0), |b| {
            b.iter(|| {
                pts.clear();
                scan(black_box(&frame), half, &scfg, &mut pts);
                black_box(pts.len())
            })
        });
        g.bench_function(format!("locate/{}", p.0), |b| {
            b.iter(|| {
                black_box(
                    loc.locate(black_box(&header), black_box(&px), &prior)
                        .is_ok(),
                )
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
