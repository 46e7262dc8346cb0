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
//! - `vision/oblique_poles/<camera>`: obstacle poles in one colour frame
//!   ([`vision::oblique::ObliqueScanner`]).
//! - `vision/stereo_pair`: rectification, disparity, point cloud and pole clustering, over
//!   the rows the pipeline matches (`stereo.crop_rows`: at the fixtures' 2 m, all of them).
//! - `vision/stereo_pair_cruise`, `…_cruise_whole`: the same at the cruise height (2.9 m,
//!   `stereo_{left,right}_cruise.png`), cropped to the rows that can see a pole, and whole.
//! - `vision/stereo_pair_avx2`, `…_portable`: `stereo_pair` on the narrower matching kernels
//!   the CPU has (the same disparities), for the ratio to the widest one in the same run.

use camera::CameraPose;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use render::scenes;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use vision::Frame;
use vision::cluster::{ClusterConfig, poles};
use vision::oblique::{ObliqueConfig, ObliqueScanner};
use vision::plates::{PlateConfig, PlateDetector, PoseCovariance};
use vision::stereo::{Kernel, StereoConfig, StereoMatcher};

/// The fixtures' body pose: mid-game (seed 1, 10 s), 2 m up south of the centre, facing north.
pub const POSE: [f64; 4] = [10.0, 7.5, 2.0, std::f64::consts::FRAC_PI_2];
/// The cruise pair's body pose: the same place at the mission's cruise height
/// (`mission.toml` `cruise_height`, 2.9 m), over the poles.
pub const CRUISE: [f64; 4] = [10.0, 7.5, 2.9, std::f64::consts::FRAC_PI_2];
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

/// `(camera index, pixels)` of every fixture, rendering the missing ones: `cameras` at body
/// pose `at` (x, y, z, yaw), files `<camera><suffix>.png`.
fn fixtures(
    cams: &[render::RenderCamera],
    cameras: &[usize],
    at: [f64; 4],
    suffix: &str,
) -> Vec<(usize, Vec<u8>)> {
    let d = dir();
    let path = |i: usize| d.join(format!("{}{suffix}.png", cams[i].model.name));
    if cameras.iter().any(|&i| !path(i).exists()) {
        std::fs::create_dir_all(&d).unwrap();
        let (mut r, _) = scenes::asset_renderer(1).expect("a wgpu adapter to render the fixtures");
        let scene = scenes::arena_scene(1, 10.0);
        let reqs: Vec<_> = scenes::rig_requests(cams, [at[0], at[1], at[2]], at[3])
            .into_iter()
            .filter(|q| cameras.contains(&q.camera))
            .collect();
        r.render(&scene, &reqs, false, |f| {
            let k = &cams[f.camera].model.intrinsics;
            let rgb = cams[f.camera].pixel_format == msgs::pixel_format::RGB8;
            write_png(&path(f.camera), k.width, k.height, rgb, f.pixels);
        })
        .unwrap();
    }
    cameras
        .iter()
        .map(|&i| (i, read_png(&path(i)).expect("fixture").2))
        .collect()
}

fn pose(cams: &[render::RenderCamera], i: usize) -> CameraPose {
    pose_at(cams, i, POSE)
}

fn pose_at(cams: &[render::RenderCamera], i: usize, at: [f64; 4]) -> CameraPose {
    scenes::pose_of(&cams[i], [at[0], at[1], at[2]], 0.0, 0.0, at[3])
}

fn bench(c: &mut Criterion) {
    let cams = scenes::asset_rig().expect("assets rig");
    let fx = fixtures(&cams, &CAMERAS, POSE, "");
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
        let scanner = ObliqueScanner::new(&cams[*i].model, ObliqueConfig::default()).unwrap();
        eprintln!(
            "{name}: {} oblique poles",
            scanner.detect(&frame, &p).unwrap().len()
        );
        g.bench_function(format!("oblique_poles/{name}"), |b| {
            b.iter(|| black_box(scanner.detect(black_box(&frame), &p).unwrap()))
        });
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
    // The stereo pair: matching, the point cloud and the poles, the rows as the pipeline
    // crops them (`stereo.crop_rows`; at 2 m a near pole may reach any row: all are matched),
    // then over the poles at the mission's cruise height, cropped and whole.
    let (l, r) = (5usize, 6usize);
    let cruise = fixtures(&cams, &[l, r], CRUISE, "_cruise");
    let (kl, kr) = (&cams[l].model.intrinsics, &cams[r].model.intrinsics);
    let mut matcher =
        StereoMatcher::new(&cams[l].model, &cams[r].model, StereoConfig::default()).unwrap();
    let ccfg = ClusterConfig::default();
    let margin = matcher.config().crop_margin;
    // The widest kernel the CPU has, and (`…_avx2`, `…_portable`) the narrower ones on the
    // same pair in the same run, for the ratio.
    let best = matcher.kernel();
    eprintln!("stereo kernel: {}", best.name());
    let mut runs = vec![
        ("stereo_pair".to_string(), &fx, POSE, true, best),
        (
            "stereo_pair_cruise".to_string(),
            &cruise,
            CRUISE,
            true,
            best,
        ),
        (
            "stereo_pair_cruise_whole".to_string(),
            &cruise,
            CRUISE,
            false,
            best,
        ),
    ];
    for k in [Kernel::Avx2, Kernel::Portable] {
        if k != best && k.supported() {
            runs.push((format!("stereo_pair_{}", k.name()), &fx, POSE, true, k));
        }
    }
    for (name, set, at, crop, kernel) in runs {
        matcher.set_kernel(kernel).unwrap();
        let pix = |i: usize| &set.iter().find(|(c, _)| *c == i).unwrap().1;
        let lf = Frame::packed(kl.width as usize, kl.height as usize, 1, pix(l)).unwrap();
        let rf = Frame::packed(kr.width as usize, kr.height as usize, 1, pix(r)).unwrap();
        let lpose = pose_at(&cams, l, at);
        let rows = if crop {
            matcher.rows_seeing(&lpose, ccfg.volume(), margin)
        } else {
            0..kl.height as usize
        };
        let found = {
            let pts = matcher.points_in_rows(&lf, &rf, rows.clone()).unwrap();
            eprintln!("{name}: rows {rows:?}, {} points", pts.len());
            poles(pts, &lpose, &ccfg)
        };
        eprintln!(
            "{name}: {} poles {:?}",
            found.len(),
            found.iter().map(|p| p.position).collect::<Vec<_>>()
        );
        g.bench_function(&name, |b| {
            b.iter(|| {
                let rows = if crop {
                    matcher.rows_seeing(&lpose, ccfg.volume(), margin)
                } else {
                    0..kl.height as usize
                };
                let pts = matcher
                    .points_in_rows(black_box(&lf), black_box(&rf), rows)
                    .unwrap();
                black_box(poles(pts, &lpose, &ccfg))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
