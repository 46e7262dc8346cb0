//! `m7 fly` with a real camera: Aravis's simulated GigE Vision camera (`arv-fake-gv-camera-0.8`)
//! serving on the loopback interface as the `down` camera. The frames in the log must be the
//! fake camera's test pattern (`arvfakecamera.c`: pixel `(x, y)` of frame `id` is
//! `((x + id + y) mod 255) · s`, `s = 1 + gain + log10(exposure / 10 ms)`), with the topic's
//! header and stamps on the companion clock 150 Hz apart; `camera_status` counts them; and
//! `m7 cameras list` sees the camera.

use std::path::Path;
use std::process::{Command, Stdio};

fn m7() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_m7"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("M7_LOG", "warn");
    c
}

struct Fake(std::process::Child);
impl Drop for Fake {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn pattern(x: usize, y: usize, id: u64, scale: f64) -> u8 {
    ((((x as u64 + id + y as u64) % 255) as f64) * scale).clamp(0.0, 255.0) as u8
}

#[test]
fn fly_streams_a_gige_camera_into_the_bus_and_the_log() {
    let fake = Fake(
        Command::new("arv-fake-gv-camera-0.8")
            .args(["-i", "127.0.0.1", "-s", "M7FLY01"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("arv-fake-gv-camera-0.8 (Debian's aravis-tools; .ci/install-deps installs it)"),
    );
    std::thread::sleep(std::time::Duration::from_millis(500));
    let list = m7().args(["cameras", "list", "--json"]).output().unwrap();
    let listed = String::from_utf8_lossy(&list.stdout);
    assert!(
        list.status.success() && listed.contains("Aravis-Fake-M7FLY01"),
        "{listed}"
    );

    // `m7 cameras test` streams it into its topic and measures it.
    let cam_set = [
        "--set",
        "cameras.down.device.backend=aravis",
        "--set",
        "cameras.down.device.id=127.0.0.1",
        "--set",
        "cameras.down.device.pixel_format=Mono8",
    ];
    let t = m7()
        .args(["cameras", "test", "--seconds", "1", "--json"])
        .args(cam_set)
        .output()
        .unwrap();
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    let t: serde_json::Value = serde_json::from_slice(&t.stdout).unwrap();
    let c = &t["cameras"][0];
    assert_eq!(c["camera"], "down");
    // How many frames a loaded host's fake camera makes is not what is tested (it fell to 56/s
    // in CI); the rate it was set to is read back when the camera opens, or the open fails.
    let (fps, configured) = (
        c["frames_per_s"].as_f64().unwrap(),
        c["configured_rate"].as_f64().unwrap(),
    );
    assert!(
        c["frames"].as_u64().unwrap() > 0 && fps <= configured * 1.05,
        "{t}"
    );
    assert!(
        c["exposure_middle_to_topic_median_ms"].as_f64().unwrap() > 0.0,
        "{t}"
    );
    assert!(t["cpu_per_frame_ms"].as_f64().unwrap().is_finite(), "{t}");
    // A required camera that is not there stops `m7 fly` before it starts, naming it.
    let e = m7()
        .args([
            "fly",
            "--mavlink",
            "udpout://127.0.0.1:9",
            "--duration",
            "1",
            "--log",
            "/dev/null",
        ])
        .args([
            "--set",
            "cameras.front.device.backend=v4l2",
            "--set",
            "cameras.front.device.id=/dev/video-m7-none",
        ])
        .args(["--set", "cameras.front.device.pixel_format=YUYV"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&e.stderr);
    assert!(
        !e.status.success()
            && text.contains("camera `front`")
            && text.contains("/dev/video-m7-none"),
        "{text}"
    );
    // A key the device table does not have, named with its file.
    let e = m7()
        .args(["cameras", "test", "--seconds", "1"])
        .args(cam_set)
        .args(["--set", "cameras.down.device.exposure_auto=true"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&e.stderr);
    assert!(
        !e.status.success() && text.contains("cameras.toml") && text.contains("exposure_auto"),
        "{text}"
    );

    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("fly.mcap");
    let summary = dir.path().join("fly.json");
    // The simulated PX4 (`m7 sitl`) on free ports as the autopilot: its MAVLink stream is the
    // link's input that the log keeps and the replay feeds back.
    let free = || {
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let (sitl_port, fly_port) = (free(), free());
    let mut sitl = m7()
        .args(["sitl", "--duration", "12", "--log"])
        .arg(dir.path().join("sitl.mcap"))
        .args([
            "--set",
            &format!("mavlink.sitl_onboard_bind=\"127.0.0.1:{sitl_port}\""),
        ])
        .args([
            "--set",
            &format!("mavlink.sitl_onboard_remote=\"127.0.0.1:{fly_port}\""),
        ])
        .args(["--set", "mavlink.sitl_gcs_bind=\"127.0.0.1:0\""])
        .args([
            "--set",
            &format!("mavlink.sitl_gcs_remote=\"127.0.0.1:{}\"", free()),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = m7()
        .args([
            "fly",
            "--mavlink",
            &format!("udp://127.0.0.1:{fly_port}"),
            "--duration",
            "3",
        ])
        .arg("--log")
        .arg(&log)
        .arg("--summary-json")
        .arg(&summary)
        .args(["--set", "mission.log_profile=replay"])
        // The drone stays on its pad: what is tested is the cameras, the log and its replay, not
        // a flight a slow debug-built `m7 sitl` could cut short (a heartbeat 1 s late ends it).
        .args(["--set", "mission.flight.mode=off"])
        .args(["--set", "cameras.down.device.backend=aravis"])
        // By address: opened by its Aravis id, the fake camera (found by the broadcast that
        // reaches it through the host's other interface) would be told to stream there, where
        // its loopback socket cannot send.
        .args(["--set", "cameras.down.device.id=127.0.0.1"])
        .args(["--set", "cameras.down.device.pixel_format=Mono8"])
        .args(["--set", "cameras.down.device.gain=0"])
        .output()
        .unwrap();
    let _ = sitl.kill();
    let _ = sitl.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    drop(fake);

    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let cams = s["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|st| st["name"] == "cameras")
        .expect("a cameras stage");
    let down = &cams["detail"]["down"];
    assert!(
        down["device"]
            .as_str()
            .unwrap()
            .contains("Aravis Fake serial M7FLY01"),
        "{down}"
    );
    let published = down["frames"].as_u64().unwrap();
    assert!(published >= 30, "{published} frames in 3 s at 150 Hz");

    let r = log::LogReader::open(&log).unwrap();
    let rig = camera::Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("assets")).unwrap();
    let k = &rig.get("down").unwrap().model.intrinsics;
    // 2 ms exposure, gain 0.
    let scale = 1.0 + (2000.0f64 / 10000.0).log10();
    let mut stamps = Vec::new();
    let mut phases = Vec::new();
    let mut seqs: Vec<u32> = Vec::new();
    let mut statuses = Vec::new();
    for m in r.messages() {
        let m = m.unwrap();
        if m.topic == "camera_status" {
            statuses.push(m.get(msgs::topics::CAMERA_STATUS).unwrap().unwrap());
        }
        if m.topic != "camera/down" {
            continue;
        }
        let (h, px) = m.image().unwrap();
        assert_eq!(
            (
                h.camera_id,
                h.width,
                h.height,
                h.stride,
                h.pixel_format,
                h.exposure_ns
            ),
            (0, 640, 480, 640, msgs::pixel_format::MONO8, 2_000_000)
        );
        assert_eq!(
            (h.fx, h.cx, h.distortion[0]),
            (k.fx as f32, k.cx as f32, k.distortion[0] as f32)
        );
        // The frame's id modulo 255, from its first row; then every sampled pixel.
        let p = (0..255u64)
            .find(|&p| (0..640).all(|x| px[x] == pattern(x, 0, p, scale)))
            .expect("a frame of the fake camera's pattern");
        for i in (0..px.len()).step_by(61) {
            assert_eq!(px[i], pattern(i % 640, i / 640, p, scale), "pixel {i}");
        }
        // On the companion clock (nanoseconds since the run started), not the camera's.
        assert!(
            h.header.stamp_ns > 0 && h.header.stamp_ns < 10_000_000_000,
            "{}",
            h.header.stamp_ns
        );
        stamps.push(h.header.stamp_ns);
        phases.push(p);
        seqs.push(h.header.seq);
    }
    // Frames the recorder's full queue overwrote on a loaded host are gaps in the logged
    // frames' `seq`, and its report counts them.
    let log_gaps: u64 = seqs.windows(2).map(|q| u64::from(q[1] - q[0] - 1)).sum();
    let log_stage = s["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|st| st["name"] == "log")
        .expect("the recorder's report");
    assert_eq!(
        log_stage["missed"]["camera/down"].as_u64().unwrap_or(0),
        log_gaps,
        "{log_stage}"
    );
    assert!(
        stamps.len() as u64 + log_gaps + 2 >= published,
        "{} logged of {published}",
        stamps.len()
    );
    // Consecutive frames are consecutive ids (mod 255), but where camera_status counts a loss
    // (or the log lacks a frame).
    let steps = phases
        .windows(2)
        .zip(seqs.windows(2))
        .filter(|(w, q)| q[1] == q[0] + 1 && (w[0] + 1) % 255 != w[1])
        .count() as u64;
    let last = statuses.last().expect("camera_status in the log");
    assert_eq!(last.camera_id, 0);
    assert!(last.frames >= stamps.len() as u64, "{last:?}");
    let camera_lost = last.dropped + last.incomplete;
    assert!(
        (steps > 0) <= (camera_lost > 0) && (camera_lost > 0) <= (steps + log_gaps > 0),
        "{steps} jumps, {log_gaps} frames not logged, {last:?}"
    );
    // Each status's rate is the frames it counted since the one before over the time between
    // them. (What rate a loaded host's fake camera reaches is not asserted: 136, 115 and 56
    // frames/s were seen in CI.)
    assert!(
        statuses
            .iter()
            .any(|s| s.state == msgs::camera_state::STREAMING && s.rate > 0.0),
        "{statuses:?}"
    );
    for w in statuses
        .windows(2)
        .filter(|w| w[1].header.stamp_ns > w[0].header.stamp_ns)
    {
        let counted = (w[1].frames - w[0].frames) as f64;
        let span = (w[1].header.stamp_ns - w[0].header.stamp_ns) as f64 * 1e-9;
        assert!(
            (w[1].rate as f64 - counted / span).abs() < 1e-3 * counted.max(1.0) / span,
            "{w:?}"
        );
    }
    // The stamps are the camera's clock's: the fake camera wakes on multiples of its 6.666 ms
    // period (late by what the host's scheduler makes it), and a loaded one skips some. So the
    // intervals are whole periods, their median offset from the nearest whole one nil (how
    // many periods is the host's: mostly 2 and 3 with three busy loops beside this test).
    let period = 6_666_000i64;
    let mut whole = [0usize; 8];
    let mut off: Vec<i64> = stamps
        .windows(2)
        .map(|w| {
            let dt = (w[1] - w[0]) as i64;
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
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "stamps increase");
    let from_autopilot = r
        .messages()
        .filter(|m| {
            m.as_ref()
                .is_ok_and(|m| m.topic == "mavlink/from_autopilot")
        })
        .count();
    assert!(
        from_autopilot > 100,
        "the link's input is logged: {from_autopilot} frames"
    );

    // The flight's log replays: the recorded frames and MAVLink bytes feed the companion again.
    let replay = |from: &Path, to: &Path| {
        let out = m7()
            .arg("replay")
            .arg(from)
            .arg("--log")
            .arg(to)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let replayed = dir.path().join("replay.mcap");
    replay(&log, &replayed);
    let frames_of = |r: &log::LogReader| {
        let mut v = Vec::new();
        let mut status = 0;
        for m in r.messages() {
            let m = m.unwrap();
            if m.topic == "camera/down" {
                let (h, px) = m.image().unwrap();
                v.push((h.header.stamp_ns, px.to_vec()));
            } else if m.topic == "vehicle_status" {
                status += 1;
            }
        }
        (v, status)
    };
    let (original, _) = frames_of(&r);
    let (again, status) = frames_of(&log::LogReader::open(&replayed).unwrap());
    assert_eq!(again.len(), original.len());
    assert!(
        again == original,
        "the replay re-publishes the flight's frames as they were"
    );
    assert!(
        status > 10,
        "the link re-ran on the recorded bytes: {status} vehicle_status"
    );
    // And its replay replays again (it remembers it came from a flight).
    let twice = dir.path().join("replay2.mcap");
    replay(&replayed, &twice);
    let (third, _) = frames_of(&log::LogReader::open(&twice).unwrap());
    assert!(third == original);
}
