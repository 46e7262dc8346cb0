//! The V4L2 back end where no video device exists: its error paths on real device nodes, the
//! format negotiation, and the frame path (a YUYV buffer laid out as a UVC webcam delivers it,
//! with padded rows and gaps in the sequence) through the same [`Source`] and conversion code.

use camera::config::DeviceFile;
use camera_io::{
    CameraIoError, Driver, Frame, Got, IdWrap, Polled, RawImage, Settings, Source, SourceFormat,
};
use msgs::camera_state;
use std::time::Duration;

fn rig_camera(name: &str) -> camera::RigCamera {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
    camera::Rig::load(&dir).unwrap().get(name).unwrap().clone()
}

fn device(path: &str, fourcc: &str) -> DeviceFile {
    DeviceFile {
        backend: "v4l2".into(),
        id: path.into(),
        pixel_format: fourcc.into(),
        auto_exposure: false,
        gain: None,
        trigger: String::new(),
        timestamps: "device".into(),
        latency: 0.0,
        required: true,
        buffers: 4,
        stall_timeout: 500.0,
    }
}

#[cfg(feature = "v4l2")]
#[test]
fn a_missing_node_and_a_node_that_is_no_camera_are_clear_errors() {
    let cam = rig_camera("front");
    let e = Source::open(
        Settings::new(&cam, &device("/dev/video-m7-none", "YUYV")).unwrap(),
        0,
    )
    .err()
    .unwrap();
    let t = e.to_string();
    assert!(matches!(e, CameraIoError::Absent { .. }), "{t}");
    assert!(
        t.contains("`front`")
            && t.contains("/dev/video-m7-none")
            && t.contains("no such device node"),
        "{t}"
    );
    let e = Source::open(
        Settings::new(&cam, &device("/dev/null", "YUYV")).unwrap(),
        0,
    )
    .err()
    .unwrap();
    let t = e.to_string();
    assert!(matches!(e, CameraIoError::Device { .. }), "{t}");
    assert!(
        t.contains("not a V4L2 device") && t.contains("/dev/null"),
        "{t}"
    );
    // Not required: flies on without it.
    let mut d = device("/dev/video-m7-none", "YUYV");
    d.required = false;
    let src = Source::open(Settings::new(&cam, &d).unwrap(), 0).unwrap();
    assert_eq!(src.state(), camera_state::DISCONNECTED);
    assert!(!src.attached());
}

#[cfg(feature = "v4l2")]
#[test]
fn what_the_driver_settles_on_is_checked() {
    use camera_io::v4l2_backend::{Negotiated, negotiate};
    let s = Settings::new(&rig_camera("front"), &device("/dev/video0", "YUYV")).unwrap();
    let ok = Negotiated {
        width: 640,
        height: 480,
        fourcc: *b"YUYV",
        stride: 1280,
    };
    assert_eq!(negotiate(&s, ok).unwrap(), 1280);
    assert_eq!(
        negotiate(&s, Negotiated { stride: 1344, ..ok }).unwrap(),
        1344
    );
    let e = negotiate(
        &s,
        Negotiated {
            fourcc: *b"MJPG",
            ..ok
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("\"MJPG\"") && e.contains("\"YUYV\"") && e.contains("`front`"),
        "{e}"
    );
    let e = negotiate(
        &s,
        Negotiated {
            width: 320,
            height: 240,
            ..ok
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("320x240") && e.contains("640x480"), "{e}");
}

#[test]
fn bad_device_tables_name_the_camera_and_the_key() {
    let cam = rig_camera("down");
    let check = |d: DeviceFile, key: &str| {
        let e = Settings::new(&cam, &d).unwrap_err().to_string();
        assert!(e.contains("[down.device]") && e.contains(key), "{e}");
    };
    check(
        DeviceFile {
            backend: "usb".into(),
            ..device("/dev/video0", "GREY")
        },
        "backend",
    );
    check(device("/dev/video0", "MJPG"), "pixel_format");
    check(device("", "GREY"), "id");
    check(
        DeviceFile {
            trigger: "Line0".into(),
            ..device("/dev/video0", "GREY")
        },
        "trigger",
    );
    check(
        DeviceFile {
            stall_timeout: 5.0,
            ..device("/dev/video0", "GREY")
        },
        "stall_timeout",
    );
    check(
        DeviceFile {
            timestamps: "exposure".into(),
            ..device("/dev/video0", "GREY")
        },
        "timestamps",
    );
    check(
        DeviceFile {
            buffers: 1,
            ..device("/dev/video0", "GREY")
        },
        "buffers",
    );
    check(
        DeviceFile {
            latency: f64::NAN,
            ..device("/dev/video0", "GREY")
        },
        "latency",
    );
    let mut aravis = device("Vendor-Model-1", "YUYV");
    aravis.backend = "aravis".into();
    check(aravis, "pixel_format");
}

/// BT.601 limited-range encoding in f64 (the reference the decoder is checked against).
fn encode(rgb: [f64; 3]) -> (f64, f64, f64) {
    let [r, g, b] = rgb.map(|c| c / 255.0);
    let y = 0.299 * r + 0.587 * g + 0.114 * b;
    let u = (b - y) / 1.772;
    let v = (r - y) / 1.402;
    (16.0 + 219.0 * y, 128.0 + 224.0 * u, 128.0 + 224.0 * v)
}

/// A UVC webcam's stream as it reaches the driver: YUYV 640 × 480 with rows padded to 1344
/// bytes, `CLOCK_MONOTONIC` timestamps 33.3 ms apart, sequence numbers with two frames lost.
struct Webcam {
    buffer: Vec<u8>,
    sequence: Vec<u32>,
    k: usize,
}

const STRIDE: usize = 1344;

fn scene(x: usize, y: usize) -> [f64; 3] {
    // Constant over each horizontal pair, so 4:2:2 loses nothing.
    let x = x / 2 * 2;
    [
        (x * 255 / 639) as f64,
        (y * 255 / 479) as f64,
        ((x + y) % 200 + 30) as f64,
    ]
}

impl Webcam {
    fn new() -> Webcam {
        let mut buffer = vec![0u8; STRIDE * 480];
        for y in 0..480 {
            for x in (0..640).step_by(2) {
                let (yy, u, v) = encode(scene(x, y));
                let q = |f: f64| f.round().clamp(0.0, 255.0) as u8;
                let o = y * STRIDE + x * 2;
                buffer[o..o + 4].copy_from_slice(&[q(yy), q(u), q(yy), q(v)]);
            }
        }
        Webcam {
            buffer,
            sequence: vec![7, 8, 9, 12, 13],
            k: 0,
        }
    }
}

impl Driver for Webcam {
    fn id_wrap(&self) -> IdWrap {
        IdWrap::U32
    }
    fn next(&mut self, _: Duration, on_frame: &mut dyn FnMut(&Frame<'_>)) -> Got {
        let Some(&seq) = self.sequence.get(self.k) else {
            return Got::Timeout;
        };
        self.k += 1;
        on_frame(&Frame {
            image: RawImage {
                data: &self.buffer,
                width: 640,
                height: 480,
                stride: STRIDE,
                format: SourceFormat::Yuyv,
            },
            id: Some(seq as u64),
            device_ns: Some(4_000_000_000 + seq as u64 * 33_333_333),
            arrival_realtime_ns: None,
        });
        Got::Frame
    }
    fn describe(&self) -> String {
        "a webcam's recorded stream".into()
    }
}

#[test]
fn a_webcams_yuyv_frames_reach_an_rgb_topic_with_their_losses_counted() {
    let cam = rig_camera("front");
    // The least delay from the start of a 4 ms exposure to the frame's arrival: 3 ms.
    let s = Settings::new(
        &cam,
        &DeviceFile {
            latency: 3.0,
            ..device("/dev/video0", "YUYV")
        },
    )
    .unwrap();
    let mut src = Source::with_opener(
        s,
        0,
        Box::new(|_| Ok(Box::new(Webcam::new()) as Box<dyn Driver>)),
    )
    .unwrap();
    let mut frames = Vec::new();
    // Arrivals: the device's clock + 6 s, late by 3 ms plus a jitter.
    let seq = [7u64, 8, 9, 12, 13];
    let jitter = [2_000_000u64, 500_000, 3_000_000, 1_000_000, 200_000];
    for k in 0..5 {
        let t = 10_000_000_000 + seq[k] * 33_333_333 + 3_000_000 + jitter[k];
        let p = src.poll(&|| t, Duration::from_millis(1), &mut |h, fill| {
            let mut px = vec![0u8; (h.stride * h.height) as usize];
            fill(&mut px);
            frames.push((*h, px));
        });
        assert!(matches!(p, Polled::Published { .. }), "{p:?}");
    }
    let (n, lost, incomplete, ..) = src.counts();
    assert_eq!((n, lost, incomplete), (5, 2, 0));
    for (h, px) in &frames {
        assert_eq!(
            (h.width, h.height, h.stride, h.pixel_format),
            (640, 480, 1920, msgs::pixel_format::RGB8)
        );
        assert_eq!(h.camera_id, msgs::camera_id::FRONT);
        let mut worst = 0i32;
        for y in (0..480).step_by(7) {
            for x in (0..640).step_by(5) {
                let want = scene(x, y);
                let got = &px[(y * 640 + x) * 3..(y * 640 + x) * 3 + 3];
                for c in 0..3 {
                    worst = worst.max((got[c] as i32 - want[c] as i32).abs());
                }
            }
        }
        // Quantisation of Y, U and V to 8 bits: within 3 DN of the scene.
        assert!(worst <= 3, "worst channel error {worst} DN");
    }
    // Stamps: the device's clock moved by the least delay seen so far, the stated 3 ms taken
    // off, half the exposure added: the exposure's middle, late only by the least jitter.
    for k in 0..5 {
        let least = jitter[..=k].iter().min().unwrap();
        let want = 10_000_000_000 + seq[k] * 33_333_333 + least + 2_000_000;
        assert_eq!(frames[k].0.header.stamp_ns, want, "frame {k}");
    }
}

#[test]
fn a_device_that_takes_long_to_reopen_holds_up_nothing() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};
    let cam = rig_camera("front");
    let mut d = device("/dev/video0", "YUYV");
    d.required = false;
    let s = Settings::new(&cam, &d).unwrap();
    // Absent at start; then every attempt blocks 600 ms (a driver's discovery timeout) and the
    // third one finds it.
    let tries = Arc::new(AtomicU32::new(0));
    let t2 = tries.clone();
    let mut src = Source::with_opener(
        s.clone(),
        0,
        Box::new(move |s| {
            let n = t2.fetch_add(1, Ordering::SeqCst);
            if n > 0 {
                std::thread::sleep(Duration::from_millis(600));
            }
            if n < 3 {
                return Err(CameraIoError::Absent {
                    camera: s.name.clone(),
                    backend: "v4l2",
                    id: s.id.clone(),
                    detail: "unplugged".into(),
                });
            }
            Ok(Box::new(Webcam::new()) as Box<dyn Driver>)
        }),
    )
    .unwrap();
    assert_eq!(src.state(), camera_state::DISCONNECTED);
    let t0 = std::time::Instant::now();
    let now = move || t0.elapsed().as_nanos() as u64;
    let mut longest = Duration::ZERO;
    let mut reopened = None;
    while t0.elapsed() < Duration::from_secs(6) && reopened.is_none() {
        let t = std::time::Instant::now();
        let p = src.poll(&now, Duration::ZERO, &mut |_, _| {});
        longest = longest.max(t.elapsed());
        if p == Polled::Reopened {
            reopened = Some(t0.elapsed());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(reopened.is_some(), "{} tries", tries.load(Ordering::SeqCst));
    // The 600 ms attempts ran elsewhere: no poll waited on one.
    assert!(
        longest < Duration::from_millis(100),
        "a poll took {longest:?}"
    );
    assert_eq!(src.counts().4, 1);
    assert!(matches!(
        src.poll(&now, Duration::ZERO, &mut |_, _| {}),
        Polled::Published { .. }
    ));
}
