//! MCAP recorder throughput for camera-sized messages: zstd (the default), lz4 and uncompressed.
//! `cargo bench --bench recorder`; criterion reports MB/s.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use log::{McapRecorder, Profile, RecorderConfig};
use std::io::Cursor;

const W: u32 = 640;
const H: u32 = 480;

/// A synthetic grey-level frame: gradient plus pseudo-random sensor noise (compresses like a
/// real image more than zeros or pure noise would).
fn frame(seed: u32) -> Vec<u8> {
    let mut x = seed.wrapping_mul(2_654_435_761) | 1;
    (0..W * H * 3)
        .map(|i| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            let px = i / 3;
            ((px % W) / 3 + (px / W) / 4) as u8 ^ ((x >> 29) as u8)
        })
        .collect()
}

fn throughput(c: &mut Criterion) {
    let pixels = frame(1);
    let topic = msgs::topics::CAMERA_FRONT.info;
    let mut g = c.benchmark_group("recorder");
    g.throughput(Throughput::Bytes(pixels.len() as u64));
    g.sample_size(20);
    for compression in [
        log::Compression::None,
        log::Compression::Lz4,
        log::Compression::Zstd,
    ] {
        let name = format!("640x480x3 frame, {}", compression.name());
        g.bench_function(&name, |b| {
            let mut cfg = RecorderConfig::new("bench.mcap", Profile::Replay);
            cfg.compression = compression;
            cfg.thumbnail_period_ns = u64::MAX; // raw channel only
            let mut rec =
                McapRecorder::new(Cursor::new(Vec::with_capacity(256 << 20)), cfg).unwrap();
            let mut h = msgs::FrameHeader {
                width: W,
                height: H,
                stride: W * 3,
                pixel_format: msgs::pixel_format::RGB8,
                ..Default::default()
            };
            let mut n = 0u64;
            b.iter(|| {
                n += 1;
                h.header.stamp_ns = n * 33_333_333;
                h.header.seq = n as u32;
                rec.record_frame(topic, &h, &pixels).unwrap();
                if n.is_multiple_of(200) {
                    // Keep memory bounded: start a fresh in-memory file.
                    let mut cfg = RecorderConfig::new("bench.mcap", Profile::Replay);
                    cfg.compression = compression;
                    cfg.thumbnail_period_ns = u64::MAX;
                    let old = std::mem::replace(
                        &mut rec,
                        McapRecorder::new(Cursor::new(Vec::with_capacity(256 << 20)), cfg).unwrap(),
                    );
                    old.finish().unwrap();
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, throughput);
criterion_main!(benches);
