//! Bus latency and the lockstep barrier's cost.
//!
//! - publish → receive on another thread, 1 KiB payload and a 640×480×3 camera slice, with a
//!   polling receiver and with the event-driven wake-up (WaitSet) the stages use; median and
//!   p99 printed beside one `memcpy` of the image (criterion times the memcpy too);
//! - the lockstep barrier per tick for a chain of 6 stages.
//!
//! `cargo bench --bench bus`. Latency is measured one message at a time (the sender waits for
//! the receiver's acknowledgement before the next), from just before `send` to just after
//! `receive` returned the sample, on the monotonic clock shared by both threads.

use bus::{Bus, Graph, Inbox, Mode, Outbox, SimClock, Stage, StageError};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use iceoryx2::prelude::*;
use msgs::{Header, Message, Topic, TopicInfo, TopicKind};
use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

msgs::pod_struct! {
    /// A 1 KiB payload for the latency bench.
    pub struct Kib: "m7_bench/Kib" {
        /// Header; `stamp_ns` carries the send time.
        pub header: Header,
        /// Filler to 1024 bytes.
        pub data: [u8; 1008],
    }
}

impl Message for Kib {
    const TYPE_NAME: &'static str = "m7_bench/Kib";
    const VERSION: u32 = 1;
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

static KIB_TOPIC: TopicInfo = TopicInfo {
    name: "bench/kib",
    type_name: "m7_bench/Kib",
    kind: TopicKind::Message,
    rate: "-",
    producer: "bench",
    consumers: "bench",
    in_default_log: false,
    replay_input: false,
};

const W: usize = 640;
const H: usize = 480;
const IMAGE_BYTES: usize = W * H * 3;

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Poll,
    Event,
}

fn now_ns(base: Instant) -> u64 {
    base.elapsed().as_nanos() as u64
}

fn stats(mut v: Vec<u64>) -> (f64, f64) {
    v.sort_unstable();
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] as f64 / 1000.0;
    (at(0.5), at(0.99))
}

/// One-way latencies `[ns]` of `n` messages; `image` selects the camera slice.
fn latencies(instance: &str, image: bool, wake: Wake, n: usize) -> Vec<u64> {
    let base = Instant::now();
    let ready = Arc::new(AtomicBool::new(false));
    let acked = Arc::new(AtomicU64::new(0));
    let inst = instance.to_string();
    let (r2, a2) = (ready.clone(), acked.clone());
    let receiver = std::thread::spawn(move || {
        let bus = Bus::new(&inst, "rx").unwrap();
        let mut out = Vec::with_capacity(n);
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap();
        if image {
            let sub = bus.image_subscriber(msgs::topics::CAMERA_FRONT).unwrap();
            let _g = waitset.attach_notification(sub.listener()).unwrap();
            r2.store(true, Ordering::SeqCst);
            while out.len() < n {
                if wake == Wake::Event {
                    waitset
                        .wait_and_process_once(|_| CallbackProgression::Continue)
                        .unwrap();
                    let _ = sub.listener().try_wait(|_| {});
                }
                while let Some(s) = sub.receive().unwrap() {
                    let t = now_ns(base);
                    black_box(s.payload()[IMAGE_BYTES - 1]);
                    out.push(t - s.user_header().header.stamp_ns);
                    a2.fetch_add(1, Ordering::SeqCst);
                }
            }
        } else {
            let sub = bus.subscriber(Topic::<Kib>::internal(&KIB_TOPIC)).unwrap();
            let _g = waitset.attach_notification(sub.listener()).unwrap();
            r2.store(true, Ordering::SeqCst);
            while out.len() < n {
                if wake == Wake::Event {
                    waitset
                        .wait_and_process_once(|_| CallbackProgression::Continue)
                        .unwrap();
                    let _ = sub.listener().try_wait(|_| {});
                }
                while let Some(s) = sub.receive().unwrap() {
                    let t = now_ns(base);
                    out.push(t - s.payload().header.stamp_ns);
                    a2.fetch_add(1, Ordering::SeqCst);
                }
            }
        }
        out
    });
    while !ready.load(Ordering::SeqCst) {
        std::thread::yield_now();
    }
    let bus = Bus::new(instance, "tx").unwrap();
    let wait_ack = |i: u64| {
        while acked.load(Ordering::SeqCst) < i {
            std::hint::spin_loop();
        }
    };
    if image {
        let p = bus
            .image_publisher(msgs::topics::CAMERA_FRONT, IMAGE_BYTES)
            .unwrap();
        let h = msgs::FrameHeader {
            width: W as u32,
            height: H as u32,
            stride: (W * 3) as u32,
            pixel_format: msgs::pixel_format::RGB8,
            ..Default::default()
        };
        for i in 0..n as u64 {
            let mut loan = p.loan(&h).unwrap();
            loan.pixels_mut()[(i as usize * 4099) % IMAGE_BYTES] = i as u8;
            loan.header_mut().header.stamp_ns = now_ns(base);
            if wake == Wake::Event {
                loan.send().unwrap()
            } else {
                loan.send_without_notify().unwrap()
            };
            wait_ack(i + 1);
        }
    } else {
        let p = bus.publisher(Topic::<Kib>::internal(&KIB_TOPIC)).unwrap();
        for i in 0..n as u64 {
            let mut loan = p.loan().unwrap();
            loan.payload_mut().data[(i % 1008) as usize] = i as u8;
            loan.payload_mut().header.stamp_ns = now_ns(base);
            if wake == Wake::Event {
                loan.send().unwrap()
            } else {
                loan.send_without_notify().unwrap()
            };
            wait_ack(i + 1);
        }
    }
    receiver.join().unwrap()
}

fn memcpy_image_ns() -> Vec<u64> {
    let src: Vec<u8> = (0..IMAGE_BYTES).map(|i| i as u8).collect();
    let mut dst = vec![0u8; IMAGE_BYTES];
    (0..2000)
        .map(|_| {
            let t = Instant::now();
            dst.copy_from_slice(black_box(&src));
            black_box(&dst);
            t.elapsed().as_nanos() as u64
        })
        .collect()
}

fn latency_report(c: &mut Criterion) {
    let pid = std::process::id();
    let (mc_med, mc_p99) = stats(memcpy_image_ns());
    println!("\nbus latency, publish → receive on another thread (µs)");
    println!("  {:<28} {:>9} {:>9}", "case", "median", "p99");
    let mut rows = Vec::new();
    for (image, label, n) in [(false, "1 KiB", 20_000), (true, "640x480x3 image", 5_000)] {
        for (wake, wl) in [(Wake::Poll, "polling"), (Wake::Event, "event-driven")] {
            let l = latencies(
                &format!("bench-lat-{pid}-{}-{}", image as u8, wl),
                image,
                wake,
                n,
            );
            let (med, p99) = stats(l);
            println!(
                "  {:<28} {:>9.2} {:>9.2}",
                format!("{label}, {wl}"),
                med,
                p99
            );
            rows.push((image, wake, med));
        }
    }
    println!(
        "  {:<28} {:>9.2} {:>9.2}",
        "memcpy of the image", mc_med, mc_p99
    );
    let poll_img = rows
        .iter()
        .find(|r| r.0 && r.1 == Wake::Poll)
        .map(|r| r.2)
        .unwrap_or(f64::NAN);
    let poll_kib = rows
        .iter()
        .find(|r| !r.0 && r.1 == Wake::Poll)
        .map(|r| r.2)
        .unwrap_or(f64::NAN);
    println!(
        "  image/1 KiB polling latency ratio {:.2}; memcpy/image polling latency ratio {:.1}\n",
        poll_img / poll_kib,
        mc_med / poll_img
    );

    let mut g = c.benchmark_group("memcpy");
    g.throughput(Throughput::Bytes(IMAGE_BYTES as u64));
    let src: Vec<u8> = (0..IMAGE_BYTES).map(|i| i as u8).collect();
    let mut dst = vec![0u8; IMAGE_BYTES];
    g.bench_function("640x480x3", |b| {
        b.iter(|| dst.copy_from_slice(black_box(&src)))
    });
    g.finish();
}

/// Republishes the header of each input on its output: the cheapest possible stage.
struct Relay<I: Message, O: Message> {
    name: &'static str,
    input: Topic<I>,
    output: Topic<O>,
}

impl<I: Message, O: Message> Stage for Relay<I, O> {
    fn name(&self) -> String {
        self.name.into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![self.input.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![self.output.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for m in inbox.messages(self.input) {
            let mut o = O::default();
            *o.header_mut() = *m.header();
            out.publish(self.output, &o)?;
        }
        Ok(())
    }
}

fn lockstep(c: &mut Criterion) {
    use msgs::topics::*;
    let clock = Arc::new(SimClock::new());
    let mut g = Graph::new(
        &format!("bench-ls-{}", std::process::id()),
        Mode::Lockstep,
        clock.clone(),
    )
    .unwrap();
    g.spawn(Box::new(Relay {
        name: "s1",
        input: IMU,
        output: ODOMETRY,
    }))
    .unwrap();
    g.spawn(Box::new(Relay {
        name: "s2",
        input: ODOMETRY,
        output: GRID_FIX,
    }))
    .unwrap();
    g.spawn(Box::new(Relay {
        name: "s3",
        input: GRID_FIX,
        output: TARGETS,
    }))
    .unwrap();
    g.spawn(Box::new(Relay {
        name: "s4",
        input: TARGETS,
        output: TRACKS,
    }))
    .unwrap();
    g.spawn(Box::new(Relay {
        name: "s5",
        input: TRACKS,
        output: DECISION,
    }))
    .unwrap();
    g.spawn(Box::new(Relay {
        name: "s6",
        input: DECISION,
        output: SETPOINT,
    }))
    .unwrap();
    let mut src = g.source("bench", &[IMU.info], &[SETPOINT.info]).unwrap();
    let mut inbox = Inbox::default();
    let mut t = 0u64;
    let mut group = c.benchmark_group("lockstep");
    group.measurement_time(Duration::from_secs(8));
    group.bench_function("tick, chain of 6 stages", |b| {
        b.iter(|| {
            t += 5_000_000;
            clock.set_ns(t);
            src.outbox()
                .publish(
                    IMU,
                    &msgs::Imu {
                        header: Header {
                            stamp_ns: t,
                            ..Default::default()
                        },
                        ..Default::default()
                    },
                )
                .unwrap();
            let rounds = g.settle().unwrap();
            src.receive(&mut inbox).unwrap();
            assert_eq!((rounds, inbox.len()), (6, 1));
            inbox.clear();
        })
    });
    // The floor: one round trip through an empty barrier (no messages anywhere).
    group.bench_function("settle with nothing in flight", |b| {
        b.iter(|| g.settle().unwrap())
    });
    group.finish();
    g.shutdown().unwrap();
    drop(src);
}

criterion_group!(benches, latency_report, lockstep);
criterion_main!(benches);
