//! The Aravis back end against a real peer: Aravis's own simulated GigE Vision camera
//! (`arv-fake-gv-camera-0.8`, Debian's `aravis-tools`) serving on a loopback address.
//!
//! The fake camera's frames are its documented test pattern (`arvfakecamera.c`,
//! `arv_fake_camera_diagonal_ramp`): Mono8 pixel `(x, y)` of frame `id` is
//! `clamp(((x + id + y) mod 255) · s, 0, 255)` truncated, `s = 1 + gain + log10(exposure / 10 ms)`;
//! its timestamps are the host's `CLOCK_REALTIME` when it fills the frame; its GVSP block ids
//! start at 65000 and wrap after 65535 to 1.

#![cfg(feature = "aravis")]

use camera::config::DeviceFile;
use camera_io::{CameraIoError, Driver, Frame, Got, IdWrap, Polled, Settings, Source};
use msgs::camera_state;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The fake camera binds GigE Vision's port 3956 on an address of an interface, so on a
/// machine whose loopback has only 127.0.0.1 one test at a time serves one.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());
const ADDR: &str = "127.0.0.1";

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

struct Fake {
    child: Child,
}

impl Fake {
    fn start(addr: &str, serial: &str) -> Fake {
        let child = Command::new("arv-fake-gv-camera-0.8")
            .args(["-i", addr, "-s", serial])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("arv-fake-gv-camera-0.8 (Debian's aravis-tools; .ci/install-deps installs it)");
        Fake { child }
    }
    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {sig}");
    }
}

impl Drop for Fake {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn rig_camera(name: &str) -> camera::RigCamera {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
    camera::Rig::load(&dir).unwrap().get(name).unwrap().clone()
}

fn device(addr: &str) -> DeviceFile {
    DeviceFile {
        backend: "aravis".into(),
        id: addr.into(),
        pixel_format: "Mono8".into(),
        auto_exposure: false,
        gain: Some(0.0),
        trigger: String::new(),
        timestamps: "device".into(),
        latency: 0.0,
        required: true,
        buffers: 8,
        stall_timeout: 300.0,
    }
}

/// What the driver handed over, recorded beside the real driver.
#[derive(Debug, Clone, Copy)]
struct Seen {
    id: Option<u64>,
    device_ns: Option<u64>,
}

struct Recording {
    inner: Box<dyn Driver>,
    seen: Arc<Mutex<Vec<Seen>>>,
}

impl Driver for Recording {
    fn id_wrap(&self) -> IdWrap {
        self.inner.id_wrap()
    }
    fn next(&mut self, timeout: Duration, on_frame: &mut dyn FnMut(&Frame<'_>)) -> Got {
        let seen = self.seen.clone();
        self.inner.next(timeout, &mut |f| {
            seen.lock().unwrap().push(Seen {
                id: f.id,
                device_ns: f.device_ns,
            });
            on_frame(f)
        })
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

/// Opens `s`'s camera, retrying while the fake camera starts up.
fn open_when_up(s: &Settings, clock: &Clock, seen: Arc<Mutex<Vec<Seen>>>) -> Source {
    let t0 = Instant::now();
    loop {
        let seen = seen.clone();
        let r = Source::with_opener(
            s.clone(),
            clock.now(),
            Box::new(move |s| {
                Ok(Box::new(Recording {
                    inner: camera_io::open_driver(s)?,
                    seen: seen.clone(),
                }) as Box<dyn Driver>)
            }),
        );
        match r {
            Ok(src) => return src,
            Err(e @ CameraIoError::Absent { .. }) if t0.elapsed() < Duration::from_secs(10) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(e) => panic!("{e}"),
        }
    }
}

struct Clock(Instant);
impl Clock {
    fn now(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

/// A frame published into a stand-in for the loaned slice.
struct Published {
    stamp_ns: u64,
    arrival_ns: u64,
    /// `CLOCK_REALTIME` − the companion clock when it was published `[ns]` (the realtime clock
    /// may be slewed: this maps the fake camera's realtime stamps at the frame's own time).
    offset_ns: i64,
    id: u64,
    pixels: Vec<u8>,
}

fn pump(src: &mut Source, clock: &Clock, seconds: f64, out: &mut Vec<Published>) -> Vec<Polled> {
    let mut events = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        let mut frame = None;
        let now = || clock.now();
        let p = src.poll(&now, Duration::from_millis(20), &mut |h, fill| {
            let mut px = vec![0u8; (h.stride * h.height) as usize];
            fill(&mut px);
            frame = Some((h.header.stamp_ns, px));
        });
        if let (Polled::Published { .. }, Some((stamp_ns, pixels))) = (&p, frame) {
            let (t, r) = camera_io::clock_pair(&now);
            out.push(Published {
                stamp_ns,
                arrival_ns: t,
                offset_ns: r as i64 - t as i64,
                id: src.last_id().unwrap(),
                pixels,
            });
        }
        if p != Polled::Idle && !matches!(p, Polled::Published { lost: 0 }) {
            events.push(p);
        }
    }
    events
}

fn pattern(x: u32, y: u32, id: u64, exposure_us: u32, gain: u32) -> u8 {
    let scale = 1.0 + gain as f64 + (exposure_us as f64 / 10000.0).log10();
    let v = ((x as u64 + id + y as u64) % 255) as f64 * scale;
    v.clamp(0.0, 255.0) as u8
}

#[test]
fn the_fake_gige_camera_streams_its_pattern_at_150_hz_with_stamps_on_the_companion_clock() {
    let _one = serial();
    let addr = ADDR;
    let _fake = Fake::start(addr, "M7DOWN01");
    let cam = rig_camera("down");
    let s = Settings::new(&cam, &device(addr)).unwrap();
    assert_eq!((s.header.width, s.header.height, s.rate), (640, 480, 150.0));
    let clock = Clock(Instant::now());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let mut src = open_when_up(&s, &clock, seen.clone());
    assert!(src.describe().contains("Aravis Fake"), "{}", src.describe());
    let mut frames = Vec::new();
    // 4 s at 150 Hz cross the ids' wrap; a loaded host's fake camera makes fewer frames (56/s
    // was seen in CI), so it streams on, 1 s at a time, until the wrap is in (15 s at most).
    let wrapped = |f: &[Published]| f.windows(2).any(|w| w[0].id == 65535 && w[1].id == 1);
    let mut events = pump(&mut src, &clock, 4.0, &mut frames);
    for _ in 0..11 {
        if wrapped(&frames) {
            break;
        }
        events.extend(pump(&mut src, &clock, 1.0, &mut frames));
    }
    let (n, lost, incomplete, stalls, reconnects) = src.counts();
    assert!(events.is_empty(), "{events:?}");
    assert_eq!((stalls, reconnects), (0, 0));
    assert!(n as usize == frames.len(), "{n} frames");
    // Every frame is the pattern of its id; ids run on by one across the 16-bit wrap.
    let exposure_us = s.header.exposure_ns / 1000;
    assert_eq!(exposure_us, 2000);
    for f in &frames {
        for (i, &p) in f.pixels.iter().enumerate().step_by(97) {
            let (x, y) = ((i % 640) as u32, (i / 640) as u32);
            assert_eq!(
                p,
                pattern(x, y, f.id, exposure_us, 0),
                "frame {} pixel ({x}, {y})",
                f.id
            );
        }
    }
    assert!(wrapped(&frames), "from 65000 the ids cross the wrap");
    let gaps = frames
        .windows(2)
        .filter(|w| w[1].id != if w[0].id == 65535 { 1 } else { w[0].id + 1 })
        .count() as u64;
    assert_eq!(
        gaps > 0,
        lost + incomplete > 0,
        "lost {lost} incomplete {incomplete}"
    );
    // Stamps: the fake's own timestamp on the companion clock plus half the exposure, late by
    // at most the least transfer delay; never after the arrival; 150 Hz apart.
    let seen = seen.lock().unwrap().clone();
    let mut late = Vec::new();
    for f in &frames {
        let d = seen
            .iter()
            .find(|v| v.id == Some(f.id))
            .and_then(|v| v.device_ns)
            .expect("the fake stamps every frame");
        let want = d as i64 - f.offset_ns + 1_000_000;
        late.push(f.stamp_ns as i64 - want);
        assert!(f.stamp_ns <= f.arrival_ns);
    }
    late.sort();
    let (lo, hi, mid) = (late[0], late[late.len() - 1], late[late.len() / 2]);
    // Late by the least transfer delay (about 1 ms for 300 kB over loopback), more for the
    // first frames before the quickest one arrived (by as much as a loaded host delays one);
    // early by at most 0.23 ms seen (a debug build in CI beside another build), which the 1 ms
    // bound covers.
    assert!(
        lo >= -1_000_000 && mid < 2_500_000 && hi < 100_000_000,
        "stamp − truth in [{lo}, {hi}] ns, median {mid}"
    );
    // The fake wakes on multiples of its 6.666 ms period (late by what the host's scheduler
    // makes it), and a loaded one skips some: the intervals between consecutive ids are whole
    // periods, their median offset from the nearest whole one nil.
    let period = 6_666_000i64;
    let mut whole = [0usize; 8];
    let mut off: Vec<i64> = frames
        .windows(2)
        .filter(|w| w[1].id == w[0].id + 1)
        .map(|w| {
            let dt = w[1].stamp_ns as i64 - w[0].stamp_ns as i64;
            let k = (dt + period / 2) / period;
            whole[(k as usize).min(7)] += 1;
            dt - k * period
        })
        .collect();
    off.sort();
    let median_off = off[off.len() / 2];
    assert!(
        median_off.abs() < 200_000,
        "intervals in whole periods (0..=7+): {whole:?}; median offset {median_off} ns"
    );
    eprintln!(
        "fake camera: {n} frames, {lost} lost, {incomplete} incomplete; stamp − truth {lo} ..= {hi} ns (median {mid} ns); intervals in whole periods {whole:?}, median offset {median_off} ns"
    );
    let status = src.status(clock.now()).unwrap();
    assert_eq!(status.state, camera_state::STREAMING);
    assert_eq!(status.frames, n);
}

#[test]
fn a_stall_and_a_restarted_camera_are_counted_and_survived() {
    let _one = serial();
    let addr = ADDR;
    let fake = Fake::start(addr, "M7DOWN02");
    let cam = rig_camera("front");
    let mut dev = device(addr);
    dev.pixel_format = "Mono8".into();
    let s = Settings::new(&cam, &dev).unwrap();
    let clock = Clock(Instant::now());
    let mut src = open_when_up(&s, &clock, Arc::new(Mutex::new(Vec::new())));
    let mut frames = Vec::new();
    pump(&mut src, &clock, 1.0, &mut frames);
    let before = frames.len();
    assert!(before >= 20, "{before} frames in 1 s at 30 Hz");
    // Mono8 on an rgb8 topic: every pixel's grey in all three channels.
    assert!(
        frames[0]
            .pixels
            .chunks(3)
            .all(|p| p[0] == p[1] && p[1] == p[2])
    );
    // A stall: the camera stops sending for 1.2 s (under its 3 s heartbeat timeout).
    fake.signal("-STOP");
    let events = pump(&mut src, &clock, 1.2, &mut frames);
    assert_eq!(events, vec![Polled::Stalled]);
    assert_eq!(src.state(), camera_state::STALLED);
    fake.signal("-CONT");
    pump(&mut src, &clock, 1.5, &mut frames);
    assert_eq!(src.state(), camera_state::STREAMING);
    assert!(frames.len() > before + 20);
    assert_eq!(src.counts().3, 1, "one stall");
    // Unplugged: the camera dies; a new one comes up at the same address.
    drop(fake);
    let events = pump(&mut src, &clock, 4.5, &mut frames);
    assert!(
        events.iter().any(|e| matches!(e, Polled::Lost(_))),
        "{events:?}"
    );
    assert_eq!(src.state(), camera_state::DISCONNECTED);
    let n_lost = frames.len();
    let _again = Fake::start(addr, "M7DOWN02");
    let events = pump(&mut src, &clock, 4.0, &mut frames);
    assert!(events.contains(&Polled::Reopened), "{events:?}");
    assert_eq!(src.state(), camera_state::STREAMING);
    assert!(
        frames.len() > n_lost + 30,
        "{} frames after the restart",
        frames.len() - n_lost
    );
    let (_, _, _, stalls, reconnects) = src.counts();
    assert_eq!(reconnects, 1);
    assert!(stalls >= 1);
    let st = src.status(clock.now()).unwrap();
    assert_eq!((st.reconnects, st.state), (1, camera_state::STREAMING));
}

#[test]
fn a_camera_that_is_absent_or_refuses_a_setting_is_a_clear_error() {
    let _one = serial();
    let cam = rig_camera("down");
    // Nothing answers at this address.
    let e = Source::open(Settings::new(&cam, &device("127.0.0.9")).unwrap(), 0)
        .err()
        .unwrap();
    let text = e.to_string();
    assert!(matches!(e, CameraIoError::Absent { .. }), "{text}");
    assert!(
        text.contains("`down`") && text.contains("127.0.0.9") && text.contains("m7 cameras list"),
        "{text}"
    );
    // Not required: the source starts disconnected and keeps trying.
    let mut dev = device("127.0.0.9");
    dev.required = false;
    let src = Source::open(Settings::new(&cam, &dev).unwrap(), 0).unwrap();
    assert_eq!(src.state(), camera_state::DISCONNECTED);
    // A format the fake camera lacks.
    let addr = ADDR;
    let _fake = Fake::start(addr, "M7DOWN03");
    let mut dev = device(addr);
    dev.pixel_format = "YUV422_8".into();
    let s = Settings::new(&cam, &dev).unwrap();
    let t0 = Instant::now();
    let e = loop {
        match Source::open(s.clone(), 0) {
            Err(CameraIoError::Absent { .. }) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(200))
            }
            Err(e) => break e,
            Ok(_) => panic!("the fake camera has no YUV422_8"),
        }
    };
    let text = e.to_string();
    assert!(matches!(e, CameraIoError::Mismatch { .. }), "{text}");
    assert!(
        text.contains("YUV422_8") && text.contains("Mono8"),
        "{text}"
    );
    // A trigger source it does not have.
    let mut dev = device(addr);
    dev.trigger = "Line9".into();
    let e = Source::open(Settings::new(&cam, &dev).unwrap(), 0)
        .err()
        .expect("no Line9");
    let text = e.to_string();
    assert!(matches!(e, CameraIoError::Device { .. }), "{text}");
    assert!(text.contains("`down`") && text.contains("Line9"), "{text}");
}
