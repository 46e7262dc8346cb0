//! Frame conversion into the topics' formats at 640 × 480, against a plain copy of the same
//! bytes (the least any path from a driver's buffer into the loaned slice costs).

use camera_io::format::{Cfa, RawImage, SourceFormat, convert};
use criterion::{Criterion, criterion_group, criterion_main};
use msgs::pixel_format::{MONO8, RGB8};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let (w, h) = (640usize, 480usize);
    let src: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
    let mut dst = vec![0u8; w * h * 3];
    let mut g = c.benchmark_group("camera_io_640x480");
    let cases: [(&str, SourceFormat, u32); 6] = [
        ("mono8_to_mono8", SourceFormat::Mono8, MONO8),
        ("mono16_to_mono8", SourceFormat::Mono16, MONO8),
        ("rgb8_to_rgb8", SourceFormat::Rgb8, RGB8),
        ("yuyv_to_rgb8", SourceFormat::Yuyv, RGB8),
        ("bayer_rg8_to_rgb8", SourceFormat::Bayer(Cfa::Rggb), RGB8),
        ("bayer_rg8_to_mono8", SourceFormat::Bayer(Cfa::Rggb), MONO8),
    ];
    g.bench_function("memcpy_rgb8_baseline", |b| {
        b.iter(|| dst.copy_from_slice(black_box(&src)))
    });
    for (name, format, to) in cases {
        let img = RawImage {
            data: &src[..format.row_bytes(w) * h],
            width: w,
            height: h,
            stride: format.row_bytes(w),
            format,
        };
        let out = if to == MONO8 { w * h } else { w * h * 3 };
        g.bench_function(name, |b| {
            b.iter(|| convert(black_box(&img), to, &mut dst[..out]).unwrap())
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
