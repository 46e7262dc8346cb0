//! Vision per frame on one core, on frames from the renderer saved as fixtures
//! (`benches/fixtures/vision/`: the four obliques and the stereo pair of one mid-game pose; the
//! bench renders and writes them when they are missing). `cargo bench --bench vision`.
//!
//! - `vision/plates_segment/<camera>`: colour classification and connected components
//!   ([`vision::plates::PlateDetector::blobs`]), the work OpenCV's `cvtColor` + three
//!   `inRange` + `connectedComponentsWithStats` do; `python/bench_vision_opencv.py` times
//!   those on the same files and runs this bench beside them for the ratio.
//! - `vision/plates_detect/<camera>`: the whole plate detector (components, filters, world
//!   positions, covariances).
//! - `vision/stereo_pair`: rectification, disparity, point cloud and pole clustering.

use camera::CameraPose;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use render::scenes;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use vision::Frame;
use vision::cluster::{ClusterConfig, poles};
use vision::plates::{PlateConfig, PlateDetector, PoseCovariance};
use vision::stereo::{StereoConfig, StereoMatcher};

/// The fixtures' body pose: mid-game (seed 1, 10 s), 2 m up south of the centre, facing north.
pub const POSE: [f64; 4] = [10.0, 7.5, 2.0, std::f64::consts::FRAC_PI_2];
/// Cameras in the fixtures (indices of the asset rig).
const CAMERAS: [usize; 6] = [1, 2, 3, 4, 5, 6];

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/fixtures/vision")
}

fn write_png(path: &Path, w: u32, h: u32, rgb: bool, px: &[u8]) {
    let file = std::fs::File::create(path).expect("fixture file");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(if rgb {
        png::ColorType::Rgb
    } else {
        png::ColorType::Grayscale
    });
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::High);
    enc.write_header().unwrap().write_image_data(px).unwrap();
}

fn read_png(path: &Path) -> Option<(u32, u32, Vec<u8>)> {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).ok()?));
    let mut r = dec.read_info().ok()?;
    let mut buf = vec![0; r.output_buffer_size()?];
    let info = r.next_frame(&mut buf).ok()?;
    buf.truncate(info.buffer_size());
    Some((info.width, info.height, buf))
}

/// `(camera index, pixels)` of every fixture, rendering the missing ones.
fn fixtures(cams: &[render::RenderCamera]) -> Vec<(usize, Vec<u8>)> {
    let d = dir();
    let path = |i: usize| d.join(format!("{}.png", cams[i].model.name));
    if CAMERAS.iter().any(|&i| !path(i).exists()) {
        std::fs::create_dir_all(&d).unwrap();
        let (mut r, _) = scenes::asset_renderer(1).expect("a wgpu adapter to render the fixtures");
        let scene = scenes::arena_scene(1, 10.0);
        let reqs: Vec<_> = scenes::rig_requests(cams, [POSE[0], POSE[1], POSE[2]], POSE[3])
            .into_iter()
            .filter(|q| CAMERAS.contains(&q.camera))
            .collect();
        r.render(&scene, &reqs, false, |f| {
            let k = &cams[f.camera].model.intrinsics;
            let rgb = cams[f.camera].pixel_format == msgs::pixel_format::RGB8;
            write_png(&path(f.camera), k.width, k.height, rgb, f.pixels);
        })
        .unwrap();
    }
    CAMERAS
        .iter()
        .map(|&i| (i, read_png(&path(i)).expect("fixture").2))
        .collect()
}

fn pose(cams: &[render::RenderCamera], i: usize) -> CameraPose {
    scenes::pose_of(&cams[i], [POSE[0], POSE[1], POSE[2]], 0.0, 0.0, POSE[3])
}

fn bench(c: &mut Criterion) {
    let cams = scenes::asset_rig().expect("assets rig");
    let fx = fixtures(&cams);
    let mut g = c.benchmark_group("vision");
    g.sample_size(60);
    g.throughput(Throughput::Elements(1));
    let mut det = PlateDetector::new(PlateConfig::default()).unwrap();
    for (i, px) in fx.iter().filter(|(i, _)| (1..=4).contains(i)) {
        let k = &cams[*i].model.intrinsics;
        let frame = Frame::packed(k.width as usize, k.height as usize, 3, px).unwrap();
        let name = &cams[*i].model.name;
        let n = det.blobs(&frame).unwrap().len();
        let plates = det
            .detect(
                &frame,
                &cams[*i].model,
                &pose(&cams, *i),
                &PoseCovariance::EXACT,
            )
            .unwrap();
        eprintln!("{name}: {n} colour components, {} plates", plates.len());
        g.bench_function(format!("plates_segment/{name}"), |b| {
            b.iter(|| black_box(det.blobs(black_box(&frame)).unwrap().len()))
        });
        let p = pose(&cams, *i);
        g.bench_function(format!("plates_detect/{name}"), |b| {
            b.iter(|| {
                black_box(
                    det.detect(
                        black_box(&frame),
                        &cams[*i].model,
                        &p,
                        &PoseCovariance::EXACT,
                    )
                    .unwrap(),
                )
            })
        });
    }
    // The stereo pair: matching, the point cloud and the poles.
    let (l, r) = (5usize, 6usize);
    let pix = |i: usize| &fx.iter().find(|(c, _)| *c == i).unwrap().1;
    let (kl, kr) = (&cams[l].model.intrinsics, &cams[r].model.intrinsics);
    let lf = Frame::packed(kl.width as usize, kl.height as usize, 1, pix(l)).unwrap();
    let rf = Frame::packed(kr.width as usize, kr.height as usize, 1, pix(r)).unwrap();
    let mut matcher =
        StereoMatcher::new(&cams[l].model, &cams[r].model, StereoConfig::default()).unwrap();
    let lpose = pose(&cams, l);
    let ccfg = ClusterConfig::default();
    let found = {
        let pts = matcher.points(&lf, &rf).unwrap();
        eprintln!("stereo: {} points", pts.len());
        poles(pts, &lpose, &ccfg)
    };
    eprintln!(
        "stereo: {} poles {:?}",
        found.len(),
        found.iter().map(|p| p.position).collect::<Vec<_>>()
    );
    g.bench_function("stereo_pair", |b| {
        b.iter(|| {
            let pts = matcher.points(black_box(&lf), black_box(&rf)).unwrap();
            black_box(poles(pts, &lpose, &ccfg))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
