//! The `m7` binary end to end: a simulated run, its log, replay, errors a person can act on,
//! SIGTERM, and a second process attaching to a running stack.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn m7() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_m7"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("M7_LOG", "warn");
    c
}

fn run_ok(c: &mut Command) -> Output {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{:?} failed:\nstdout: {}\nstderr: {}",
        c,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn sim(dir: &Path, name: &str, extra: &[&str]) -> (PathBuf, serde_json::Value) {
    let log = dir.join(format!("{name}.mcap"));
    let summary = dir.join(format!("{name}.json"));
    let mut c = m7();
    c.args(["sim", "--no-render", "--set", "mission.duration=2", "--log"])
        .arg(&log)
        .arg("--summary-json")
        .arg(&summary)
        .args(extra);
    let out = run_ok(&mut c);
    assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("log: {}", log.display())));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    (log, v)
}

fn raw_messages(log: &Path) -> Vec<(String, u64, Vec<u8>)> {
    let r = log::LogReader::open(log).unwrap();
    r.messages()
        .map(|m| m.unwrap())
        .filter(|m| m.is_m7())
        .map(|m| (m.topic, m.log_time, m.data.into_owned()))
        .collect()
}

#[test]
fn sim_writes_a_log_that_info_describes() {
    // Kept under target/tmp so a person can run `m7 info` on it afterwards (see README).
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let (log, summary) = sim(dir, "sim-seed1", &[]);
    for key in [
        "log_path",
        "seed",
        "sim_seconds",
        "wall_seconds",
        "realtime_factor",
        "targets_over_green",
        "targets_lost",
        "targets_remaining",
        "top_touches",
        "blocks",
        "drone_crashed",
    ] {
        assert!(summary.get(key).is_some(), "summary lacks {key}: {summary}");
    }
    assert_eq!(summary["sim_seconds"], 2.0);
    assert_eq!(summary["seed"], 1);
    let out = run_ok(m7().arg("info").arg(&log).arg("--json"));
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["complete"], true);
    assert_eq!(info["profile"], "default");
    let clock = info["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == "truth")
        .unwrap();
    // 2 s of truth at 50 Hz, both ends included.
    assert_eq!(clock["messages"], 101);
    assert_eq!(info["duration_s"], 2.0);
    let text = String::from_utf8(run_ok(m7().arg("info").arg(&log)).stdout).unwrap();
    assert!(
        text.contains("profile:   default") && text.contains("vehicle_status"),
        "{text}"
    );
}

/// `(topic, log time, bytes)` of the raw messages on `topics`.
fn on(v: &[(String, u64, Vec<u8>)], topics: &[&str]) -> Vec<(String, u64, Vec<u8>)> {
    v.iter()
        .filter(|m| topics.contains(&m.0.as_str()))
        .cloned()
        .collect()
}

fn replay(log: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let summary = out.with_extension("json");
    run_ok(
        m7().arg("replay")
            .arg(log)
            .arg("--log")
            .arg(out)
            .arg("--summary-json")
            .arg(&summary)
            .args(extra),
    );
    serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap()
}

/// What the companion computes.
const OUTPUTS: [&str; 7] = [
    "tracks",
    "decision",
    "trajectory",
    "setpoint",
    "mavlink/to_autopilot",
    "vehicle_status",
    "vehicle_local_position",
];
/// What the simulator fed it.
const INPUTS: [&str; 6] = [
    "clock",
    "imu",
    "range",
    "targets",
    "obstacles",
    "mavlink/from_autopilot",
];

#[test]
fn same_seed_same_bytes_and_replay_reruns_the_companion_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    // From the centre, where the targets start, so that the cameras see them within 6 s.
    let args = [
        "--set",
        "arena.seed=5",
        "--set",
        "mission.duration=6",
        "--set",
        "arena.launch_corner=\"centre\"",
    ];
    let (a, _) = sim(dir.path(), "a", &args);
    let (b, _) = sim(dir.path(), "b", &args);
    let ma = raw_messages(&a);
    assert!(ma.len() > 400);
    assert_eq!(ma, raw_messages(&b));
    // Replay re-runs every companion stage on the recorded boundary (the simulator is not part
    // of it): the outputs come out again, byte for byte.
    let replayed = dir.path().join("replayed.mcap");
    let s = replay(&a, &replayed, &[]);
    let mr = raw_messages(&replayed);
    for t in OUTPUTS {
        let (x, y) = (on(&ma, &[t]), on(&mr, &[t]));
        assert!(!x.is_empty(), "the run published no `{t}`");
        assert_eq!(
            x.len(),
            y.len(),
            "`{t}`: {} recorded, {} replayed",
            x.len(),
            y.len()
        );
        assert!(x == y, "`{t}` differs after replay");
    }
    assert_eq!(
        on(&ma, &INPUTS),
        on(&mr, &INPUTS),
        "the boundary re-published as recorded"
    );
    assert!(
        on(&mr, &["truth", "events"]).is_empty(),
        "truth is not an input"
    );
    assert_eq!(s["seed"], 5);
    assert_eq!(
        s["replayed_messages"].as_u64().unwrap(),
        on(&ma, &INPUTS).len() as u64
    );
    assert!(s["recorded_summary"]["stages"].is_array(), "{s}");
    // The replay of a replay is the same again.
    let twice = dir.path().join("twice.mcap");
    replay(&replayed, &twice, &[]);
    assert!(on(&raw_messages(&twice), &OUTPUTS) == on(&mr, &OUTPUTS));
    // With another tracker gate the tracks change, and the mission, which reads them, decides
    // on the new ones; the inputs stay the recorded ones.
    let gated = dir.path().join("gated.mcap");
    replay(&a, &gated, &["--set", "mission.tracking.gate=0.6"]);
    let mg = raw_messages(&gated);
    assert!(
        on(&mg, &["tracks"]) != on(&ma, &["tracks"]),
        "--set changed nothing"
    );
    assert!(on(&mg, &["targets"]) == on(&ma, &["targets"]));
}

#[test]
fn replay_of_a_log_without_the_boundary_says_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = run_ok(m7().args(["config", "--print"])).stdout;
    let path = dir.path().join("thin.mcap");
    let mut rc = log::RecorderConfig::new(&path, log::Profile::Default);
    rc.metadata.insert("command".into(), "sim".into());
    rc.metadata
        .insert("config".into(), String::from_utf8(cfg).unwrap());
    let mut rec = log::McapRecorder::create(rc).unwrap();
    rec.record_message(
        msgs::topics::CLOCK,
        &msgs::Clock {
            header: msgs::Header::default(),
            tick: 0,
            real_time_factor: 1.0,
            reserved: 0,
        },
    )
    .unwrap();
    rec.finish().unwrap();
    let out = m7()
        .arg("replay")
        .arg(&path)
        .arg("--log")
        .arg(dir.path().join("x.mcap"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for t in [
        "`targets`",
        "`obstacles`",
        "`mavlink/from_autopilot`",
        "cannot be replayed",
    ] {
        assert!(err.contains(t), "{t} not in: {err}");
    }
    // A log of `m7 sitl` has no companion to re-run.
    let (sitl_cfg, _) = (dir.path().join("sitl.mcap"), ());
    let mut rc = log::RecorderConfig::new(&sitl_cfg, log::Profile::Default);
    rc.metadata.insert("command".into(), "sitl".into());
    log::McapRecorder::create(rc).unwrap().finish().unwrap();
    let out = m7().arg("replay").arg(&sitl_cfg).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("recorded by `m7 sitl`"));
}

#[test]
fn bad_config_names_file_key_and_range() {
    let out = m7()
        .args(["sim", "--no-render", "--set", "arena.sed=3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("arena.toml") && err.contains("`sed`") && err.contains("seed"),
        "{err}"
    );
    let out = m7()
        .args(["config", "--set", "vehicle.airframe.mass=-1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("vehicle.toml") && err.contains("mass") && err.contains("0.1 ..= 50"),
        "{err}"
    );
    let out = run_ok(m7().args(["config", "--print", "--set", "arena.seed=9"]));
    assert!(String::from_utf8_lossy(&out.stdout).contains("seed = 9"));
}

#[test]
fn bad_logs_give_clear_errors_and_truncated_logs_open() {
    let dir = tempfile::tempdir().unwrap();
    let txt = dir.path().join("x.mcap");
    std::fs::write(&txt, "not a log").unwrap();
    let out = m7().arg("info").arg(&txt).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("is not an MCAP file"));
    let (log, _) = sim(dir.path(), "t", &["--set", "mission.duration=20"]);
    let bytes = std::fs::read(&log).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = run_ok(m7().arg("info").arg(&cut));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("INCOMPLETE") && text.contains("recovered"),
        "{text}"
    );
}

#[test]
fn sigterm_finishes_the_log_and_exits_zero() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("long.mcap");
    let mut child = m7()
        .args([
            "sim",
            "--no-render",
            "--realtime",
            "--set",
            "mission.duration=600",
            "--log",
        ])
        .arg(&log)
        // Its "simulating" line is at info.
        .env("M7_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Signal it once it runs (its "simulating" line), not after a fixed sleep: on a loaded
    // machine the start alone took longer than 1.5 s and the log had no messages yet.
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        let mut tx = Some(tx);
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.contains("simulating")
                && let Some(tx) = tx.take()
            {
                let _ = tx.send(());
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(120))
        .expect("the run never started simulating");
    std::thread::sleep(Duration::from_millis(1500));
    let ok = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(0), "SIGTERM must end the run cleanly");
    let r = log::LogReader::open(&log).unwrap();
    assert!(r.info().complete, "the log must be finished properly");
    assert!(r.info().messages > 10);
}

#[test]
fn a_second_process_attaches_to_a_running_stack() {
    let dir = tempfile::tempdir().unwrap();
    let instance = format!("cli-attach-{}", std::process::id());
    let mut stack = m7()
        .args([
            "sim",
            "--no-render",
            "--realtime",
            "--set",
            "mission.duration=30",
            "--instance",
            &instance,
            "--log",
        ])
        .arg(dir.path().join("x.mcap"))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the topics exist.
    let start = Instant::now();
    loop {
        let out = m7()
            .args(["topics", "list", "--instance", &instance])
            .output()
            .unwrap();
        if out.status.success() && String::from_utf8_lossy(&out.stdout).contains("clock") {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "stack never came up"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = run_ok(m7().args([
        "topics",
        "echo",
        "clock",
        "--instance",
        &instance,
        "--count",
        "3",
        "--timeout",
        "10",
    ]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        text.lines().filter(|l| l.contains("Clock {")).count(),
        3,
        "{text}"
    );
    let out = run_ok(m7().args([
        "topics",
        "hz",
        "vehicle_status",
        "--instance",
        &instance,
        "--duration",
        "2.5",
    ]));
    let text = String::from_utf8_lossy(&out.stdout);
    let rate: f64 = text
        .lines()
        .next()
        .and_then(|l| l.split(": ").nth(1))
        .and_then(|r| r.split(' ').next())
        .and_then(|r| r.parse().ok())
        .unwrap_or(0.0);
    assert!(
        (5.0..15.0).contains(&rate),
        "vehicle_status at 10 Hz, measured {rate}: {text}"
    );
    let _ = Command::new("kill")
        .args(["-INT", &stack.id().to_string()])
        .status();
    assert!(stack.wait().unwrap().success());
    let out = m7()
        .args([
            "topics",
            "echo",
            "clock",
            "--instance",
            "no-such-instance",
            "--count",
            "1",
            "--timeout",
            "0.3",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
}

#[test]
fn python_mcap_reads_the_log_and_lists_foxglove_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let (log, _) = sim(dir.path(), "py", &[]);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_log.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&log)
        .output()
        .expect("python3 is needed for this test");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("No module named 'mcap'"),
        "install the reference reader: pip install mcap"
    );
    assert!(
        out.status.success(),
        "python mcap reader failed: {stderr} {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let schemas: Vec<&str> = v["schemas"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s.as_str())
        .collect();
    for s in [
        "foxglove.FrameTransform",
        "foxglove.PoseInFrame",
        "foxglove.SceneUpdate",
        "foxglove.CompressedImage",
        "foxglove.Log",
        "m7_msgs/Truth",
    ] {
        assert!(schemas.contains(&s), "{s} missing from {schemas:?}");
    }
    assert_eq!(v["counts"]["truth"], 101);
}

#[test]
fn a_killed_run_leaves_a_readable_log_and_its_stale_resources_are_cleaned() {
    let dir = tempfile::tempdir().unwrap();
    let instance = format!("cli-kill-{}", std::process::id());
    let log = dir.path().join("killed.mcap");
    let mut victim = m7()
        .args([
            "sim",
            "--no-render",
            "--realtime",
            "--set",
            "mission.duration=60",
            "--instance",
            &instance,
            "--log",
        ])
        .arg(&log)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(3000));
    victim.kill().unwrap(); // SIGKILL: no cleanup, no summary
    victim.wait().unwrap();
    let r = log::LogReader::open(&log).unwrap();
    assert!(!r.info().complete);
    assert!(
        r.info().messages > 0,
        "completed chunks must survive SIGKILL"
    );
    let text = String::from_utf8(run_ok(m7().arg("info").arg(&log)).stdout).unwrap();
    assert!(text.contains("INCOMPLETE"), "{text}");
    // The same instance starts again; the dead nodes' resources are removed, with a log line.
    let out = run_ok(
        m7().env("M7_LOG", "info")
            .args([
                "sim",
                "--no-render",
                "--set",
                "mission.duration=1",
                "--instance",
                &instance,
                "--log",
            ])
            .arg(dir.path().join("after.mcap")),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("removed stale iceoryx2 resources"), "{err}");
}

/// The demonstration flight end to end (take-off, the square, land, disarm through
/// mavlink_link and the simulated PX4), twice with the same seed: identical logs.
#[test]
fn sim_flies_the_pattern_reproducibly() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str| {
        let (log, v) = sim(
            dir.path(),
            name,
            &[
                "--set",
                "mission.duration=36",
                "--set",
                "arena.seed=4",
                "--set",
                "mission.flight.mode=\"square\"",
                // The square's 5 m legs at the mission's 14 N band ask for more than the
                // simulated PX4's 5 m/s² horizontally (MPC_ACC_HOR_MAX), and it lags the
                // reference by 0.38 m RMS: traj has no horizontal acceleration limit yet.
                // The following checked here is at the band the square was tuned for.
                "--set",
                "mission.traj.force_limits=[2.0, 12.0]",
            ],
        );
        (raw_messages(&log), v)
    };
    let (ma, a) = run("a");
    assert_eq!(a["took_off"], true, "{a}");
    assert_eq!(a["landed"], true, "{a}");
    assert_eq!(a["failsafes"], serde_json::json!([]), "{a}");
    assert_eq!(a["demo_flight"]["completed"], true, "{a}");
    let alt = a["max_altitude_m"].as_f64().unwrap();
    assert!((alt - 2.5).abs() < 0.1, "max altitude {alt}");
    let secs = a["flight_seconds"].as_f64().unwrap();
    assert!((15.0..35.0).contains(&secs), "{secs} s in the air");
    // It flew through `traj`: one minimum-time plan per goal (climb, six corners), followed
    // closely by the simulated autopilot.
    let t = &a["traj"];
    assert_eq!(t["plans"], 7, "{t}");
    assert_eq!(t["plan_failures"], 0, "{t}");
    let rms = t["tracking_rms_m"].as_f64().unwrap();
    let max = t["tracking_max_m"].as_f64().unwrap();
    assert!(
        rms > 0.0 && rms < 0.15 && max < 0.4,
        "tracking error RMS {rms} m, max {max} m"
    );
    let (mb, b) = run("b");
    for k in [
        "took_off",
        "landed",
        "max_altitude_m",
        "flight_seconds",
        "demo_flight",
        "modes",
        "traj",
    ] {
        assert_eq!(a[k], b[k], "{k}");
    }
    assert!(ma.iter().any(|m| m.0 == "setpoint") && ma.iter().any(|m| m.0 == "vehicle_command"));
    assert_eq!(ma.iter().filter(|m| m.0 == "trajectory").count(), 7);
    assert!(ma.iter().any(|m| m.0 == "decision"));
    // The autopilot's STATUSTEXT reaches the log.
    let texts: Vec<String> = ma
        .iter()
        .filter(|m| m.0 == "log_text")
        .map(|m| {
            bytemuck::pod_read_unaligned::<msgs::LogText>(&m.2)
                .as_str()
                .into_owned()
        })
        .collect();
    for t in [
        "Armed by command",
        "Mode: Offboard",
        "Mode: Land",
        "Landing detected",
    ] {
        assert!(texts.iter().any(|x| x == t), "{t:?} not in {texts:?}");
    }
    assert_eq!(ma, mb, "same seed, same log bytes");
}

/// The peers nobody here wrote: pymavlink decodes both ends and flies the simulated
/// autopilot as a ground station; MAVSDK flies it with offboard position setpoints.
#[test]
fn pymavlink_and_mavsdk_fly_the_simulated_autopilot() {
    let dir = tempfile::tempdir().unwrap();
    for script in ["pymavlink_peer.py", "mavsdk_peer.py"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/python")
            .join(script);
        let out = Command::new("python3")
            .arg(&path)
            .arg(env!("CARGO_BIN_EXE_m7"))
            .arg(dir.path())
            .env("M7_LOG", "warn")
            .output()
            .expect("python3 is needed for this test (bash .ci/install-deps installs it)");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && text.contains("all checks passed"),
            "{script} failed:\n{text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn bad_mavlink_endpoints_say_what_to_do() {
    let fail = |args: &[&str]| {
        let out = m7().args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let e = fail(&["fly", "--mavlink", "tcp://:5760", "--log", "/dev/null"]);
    assert!(
        e.contains("unknown scheme `tcp`") && e.contains("udp://:14540"),
        "{e}"
    );
    let e = fail(&[
        "fly",
        "--mavlink",
        "serial:///dev/no-such-m7-port:921600",
        "--log",
        "/dev/null",
    ]);
    assert!(
        e.contains("cannot open MAVLink endpoint serial:///dev/no-such-m7-port:921600"),
        "{e}"
    );
    // A SITL port already taken.
    let taken = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let e = fail(&[
        "sitl",
        "--duration",
        "1",
        "--set",
        &format!("mavlink.sitl_onboard_bind=127.0.0.1:{port}"),
        "--log",
        "/dev/null",
    ]);
    assert!(
        e.contains(&format!("cannot bind the onboard link to 127.0.0.1:{port}"))
            && e.contains("--set mavlink.sitl_onboard_bind"),
        "{e}"
    );
    let e = fail(&[
        "sim",
        "--no-render",
        "--set",
        "mavlink.sitl_gcs_remote=somewhere",
    ]);
    assert!(
        e.contains("mavlink.toml") && e.contains("sitl_gcs_remote"),
        "{e}"
    );
}

#[test]
fn sim_renders_every_camera_into_the_bus_and_the_log() {
    // One simulated second with the cameras on (lavapipe in CI), the replay profile: the log
    // takes every raw frame, so every camera renders at its rate, each frame stamped with its
    // own time k / rate (not the tick's), with its intrinsics, plus thumbnails.
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("render.mcap");
    let summary = dir.path().join("render.json");
    run_ok(
        m7().args([
            "sim",
            "--duration",
            "1",
            "--set",
            "mission.log_profile=replay",
            "--log",
        ])
        .arg(&log)
        .arg("--summary-json")
        .arg(&summary),
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(v["rendered"], true, "{v}");
    let frames = &v["camera_frames"];
    // Frames k/rate for k = 0..=rate inside [0, 1] s.
    assert_eq!(frames["camera/down"], 151, "{v}");
    for cam in &camera::CAMERA_NAMES[1..] {
        assert_eq!(frames[format!("camera/{cam}")], 31, "{cam}: {v}");
    }
    let r = log::LogReader::open(&log).unwrap();
    let mut thumbs = std::collections::BTreeMap::<String, usize>::new();
    let mut stamps = std::collections::BTreeMap::<String, Vec<u64>>::new();
    for m in r.messages() {
        let m = m.unwrap();
        if m.topic.starts_with("/viz/camera/") {
            *thumbs.entry(m.topic.clone()).or_default() += 1;
            let j: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(j["format"], "jpeg", "{}", m.topic);
            assert!(j["data"].as_str().unwrap().len() > 500, "{}", m.topic);
        } else if m.topic.starts_with("camera/")
            && let Ok((h, _)) = m.image()
        {
            stamps
                .entry(m.topic.clone())
                .or_default()
                .push(h.header.stamp_ns);
        }
    }
    assert_eq!(thumbs.len(), 7, "{thumbs:?}");
    assert!(thumbs.values().all(|n| *n >= 2), "{thumbs:?}");
    assert_eq!(stamps.len(), 7, "{:?}", stamps.keys());
    for (topic, s) in &stamps {
        let rate = if topic == "camera/down" { 150.0 } else { 30.0 };
        let want: Vec<u64> = (0..s.len())
            .map(|k| (k as f64 * 1e9 / rate).round() as u64)
            .collect();
        assert_eq!(s, &want, "{topic}");
    }
}

#[test]
fn sim_renders_only_what_is_taken() {
    // The default profile keeps 2 Hz thumbnails; vision takes the four obliques and the stereo
    // pair at `vision.rate` (10 Hz), grid_loc takes `down` at `grid_loc.rate` (10 Hz): with
    // vio off each camera renders 11 frames in a second (0, 0.1, ..., 1 s); vio takes every
    // `down` frame (151). With the stand-in detector, grid_loc and vio off every camera renders
    // only the thumbnails' 3 (0, 0.5 and 1 s), and `rates = "configured"` renders every frame
    // anyway.
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| -> serde_json::Value {
        let summary = dir.path().join(format!("{name}.json"));
        run_ok(
            m7().args(["sim", "--log"])
                .arg(dir.path().join(format!("{name}.mcap")))
                .arg("--summary-json")
                .arg(&summary)
                .args(extra),
        );
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap()
    };
    let v = run("vio", &["--duration", "1"]);
    assert_eq!(v["camera_frames"]["camera/down"], 151, "{v}");
    assert_eq!(v["camera_frames"]["camera/front"], 11, "{v}");
    let vio = v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == "vio")
        .expect("a vio stage");
    // Initialised on the pad after 0.5 s still: the frames before are counted, the ones after
    // each give an odometry.
    let p = &vio["detail"]["pipeline"];
    assert_eq!(p["inits"], 1, "{vio}");
    assert_eq!(
        p["frames"].as_u64().unwrap() + p["frames_rejected"].as_u64().unwrap(),
        151,
        "{vio}"
    );
    assert_eq!(vio["published"], p["frames"], "{vio}");
    let v = run("vision", &["--duration", "1", "--set", "vio.enabled=false"]);
    assert_eq!(v["rendered"], true, "{v}");
    for cam in camera::CAMERA_NAMES {
        assert_eq!(
            v["camera_frames"][format!("camera/{cam}")],
            11,
            "{cam}: {v}"
        );
    }
    // grid_loc got every down frame, on the ground (below its working height) for all but
    // the first (before any pose): each one a `grid_fix` with its reason.
    let grid = v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == "grid_loc")
        .expect("a grid_loc stage");
    assert_eq!(grid["published"], 11, "{grid}");
    assert_eq!(grid["detail"]["no_fix"]["height"], 10, "{grid}");
    let vision = v["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == "vision")
        .expect("a vision stage");
    // The frames at 0 s come before the first pose estimate: skipped, counted.
    assert_eq!(vision["detail"]["colour_frames"], 40, "{vision}");
    assert_eq!(vision["detail"]["stereo_pairs"], 10, "{vision}");
    assert_eq!(vision["detail"]["skipped"]["no_pose"], 5, "{vision}");
    let v = run(
        "thumbs",
        &[
            "--duration",
            "1",
            "--set",
            "vision.detections=model",
            "--set",
            "grid_loc.enabled=false",
            "--set",
            "vio.enabled=false",
        ],
    );
    for cam in camera::CAMERA_NAMES {
        assert_eq!(v["camera_frames"][format!("camera/{cam}")], 3, "{cam}: {v}");
    }
    let v = run(
        "configured",
        &[
            "--duration",
            "0.2",
            "--set",
            "cameras.render.rates=configured",
        ],
    );
    assert_eq!(v["camera_frames"]["camera/down"], 31, "{v}");
    assert_eq!(v["camera_frames"]["camera/front"], 7, "{v}");
}

#[test]
fn no_render_keeps_the_truth_only_path() {
    let dir = tempfile::tempdir().unwrap();
    let (_, v) = sim(dir.path(), "norender", &[]);
    assert_eq!(v["rendered"], false, "{v}");
    assert!(v["camera_frames"].is_null(), "{v}");
}

#[test]
fn replay_profile_keeps_every_frame_with_its_intrinsics_and_replay_writes_them_all() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("frames.mcap");
    run_ok(
        m7().args([
            "sim",
            "--duration",
            "0.05",
            "--set",
            "mission.log_profile=replay",
            "--log",
        ])
        .arg(&log),
    );
    let frames = |path: &Path| {
        let r = log::LogReader::open(path).unwrap();
        let mut out = Vec::new();
        for m in r.messages() {
            let m = m.unwrap();
            if m.topic.starts_with("camera/") {
                let (h, px) = m.image().unwrap();
                out.push((m.topic.clone(), h, px.to_vec()));
            }
        }
        out
    };
    let a = frames(&log);
    let down: Vec<_> = a.iter().filter(|f| f.0 == "camera/down").collect();
    // 0, 6.67, …, 46.7 ms: 8 frames of the 150 Hz camera in 50 ms.
    assert_eq!(down.len(), 8);
    let h = &down[0].1;
    assert_eq!((h.width, h.height, h.stride), (640, 480, 640));
    assert_eq!(h.pixel_format, msgs::pixel_format::MONO8);
    assert_eq!((h.fx, h.cx, h.exposure_ns), (357.0, 319.5, 2_000_000));
    assert_eq!(h.distortion[0], -0.28);
    let stereo = a.iter().find(|f| f.0 == "camera/stereo_right").unwrap();
    assert_eq!((stereo.1.width, stereo.1.fx), (752, 458.654));
    let front = a.iter().find(|f| f.0 == "camera/front").unwrap();
    assert_eq!(
        (front.1.stride, front.1.pixel_format),
        (1920, msgs::pixel_format::RGB8)
    );
    // Real pictures: not flat (the front camera sees the field; the down one, the pad).
    let px = &front.2;
    let mean = px.iter().map(|&v| v as f64).sum::<f64>() / px.len() as f64;
    let var = px.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / px.len() as f64;
    assert!(
        var.sqrt() > 10.0 && mean > 40.0 && mean < 220.0,
        "mean {mean}, sd {}",
        var.sqrt()
    );
    let out = dir.path().join("replayed.mcap");
    run_ok(m7().arg("replay").arg(&log).arg("--log").arg(&out));
    let b = frames(&out);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(x.0 == y.0 && x.2 == y.2, "{} differs after replay", x.0);
    }
}

#[test]
fn no_gpu_adapter_is_an_error_that_says_what_to_install() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("none.mcap");
    let out = m7()
        .args(["sim", "--duration", "0.1", "--log"])
        .arg(&log)
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("mesa-vulkan-drivers") && err.contains("--no-render"),
        "{err}"
    );
    assert!(!log.exists(), "a log was left behind");
}

#[test]
fn two_rendered_runs_with_one_seed_give_identical_frames() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, seed: &str| {
        let log = dir.path().join(format!("{name}.mcap"));
        run_ok(
            m7().args(["sim", "--duration", "0.1", "--seed", seed])
                .args(["--set", "mission.log_profile=replay", "--log"])
                .arg(&log),
        );
        let r = log::LogReader::open(&log).unwrap();
        let mut frames = Vec::new();
        for m in r.messages() {
            let m = m.unwrap();
            if m.topic.starts_with("camera/") {
                frames.push((m.topic.clone(), m.log_time, m.data.into_owned()));
            }
        }
        frames
    };
    let (a, b, c) = (run("a", "5"), run("b", "5"), run("c", "6"));
    assert!(a.len() >= 7 * 3, "{} frames", a.len());
    assert!(a == b, "same seed, different frames");
    // Another seed: other sensor noise (and, later, another game).
    assert!(a.len() == c.len() && a.iter().zip(&c).any(|(x, y)| x.2 != y.2));
}

#[test]
fn eval_tracking_scores_a_game_writes_json_and_csv_and_is_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str| {
        let json = dir.path().join(format!("{name}.json"));
        let csv = dir.path().join(format!("{name}.csv"));
        let mut c = m7();
        c.args(["eval", "tracking", "--seed", "2", "--duration", "45"])
            .arg("--summary-json")
            .arg(&json)
            .arg("--csv")
            .arg(&csv);
        let out = run_ok(&mut c);
        assert!(String::from_utf8_lossy(&out.stdout).contains("seed 2: position RMSE"));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        (v, std::fs::read_to_string(&csv).unwrap())
    };
    let (a, csv_a) = run("a");
    for k in [
        "position_rmse_m",
        "heading_rmse_deg",
        "reversal_spike_ratio",
        "timer_phase_error_s",
        "coverage_95",
        "id_swaps",
        "robot_id_changes",
    ] {
        assert!(a[k].as_f64().is_some_and(f64::is_finite), "{k}: {a}");
    }
    assert!(a["position_rmse_m"].as_f64().unwrap() < 0.12, "{a}");
    // Ten targets and four obstacles, 30 frames a second for 45 s.
    assert_eq!(csv_a.lines().count(), 1 + 14 * 45 * 30);
    let (mut b, csv_b) = run("b");
    assert_eq!(csv_a, csv_b);
    // The analysis script reads it.
    let csv_path = dir.path().join("a.csv");
    let out = Command::new("python3")
        .arg("python/tracking_report.py")
        .arg(&csv_path)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("seed 2:") && text.contains(">= 5 s after coming into view"),
        "{text}"
    );
    b["wall_seconds"] = a["wall_seconds"].clone();
    assert_eq!(a, b);
    // A bad argument is an error that names it.
    let out = m7()
        .args(["eval", "tracking", "--duration=-3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--duration"));
}

#[test]
fn sim_tracks_every_robot_it_sees_beside_the_truth() {
    // The stand-in detector and the ukf stage run in `m7 sim`; `tracks` (and `/viz/tracks`
    // for Foxglove) are logged at the camera tick and follow the truth.
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("track.mcap");
    let mut c = m7();
    c.args(["sim", "--no-render", "--duration", "30", "--log"])
        .arg(&log);
    run_ok(&mut c);
    let r = log::LogReader::open(&log).unwrap();
    let truth = r.read_topic(msgs::topics::TRUTH).unwrap();
    let tracks = r.read_topic(msgs::topics::TRACKS).unwrap();
    // At vision's rate (10 Hz), as the stand-in is calibrated to it.
    assert!(tracks.len() >= 10 * 29, "{} tracks messages", tracks.len());
    let viz = r
        .messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "/viz/tracks")
        .count();
    // The Foxglove view at 10 Hz: one for the first tracks message at or after each 100 ms.
    let mut last: Option<u64> = None;
    let due = tracks
        .iter()
        .filter(|t| {
            let ns = t.header.stamp_ns;
            let d = last.is_none_or(|l| ns >= l + 100_000_000);
            if d {
                last = Some(ns);
            }
            d
        })
        .count();
    assert_eq!(viz, due);
    assert!((290..=310).contains(&viz), "{viz} views in 30 s");
    let (mut errors, mut last_count) = (Vec::new(), 0);
    for t in &tracks {
        let Some(gt) = truth
            .iter()
            .find(|g| g.header.stamp_ns == t.header.stamp_ns)
        else {
            continue;
        };
        last_count = t.count;
        for tr in t.tracks.iter().take(t.count as usize) {
            let d = gt
                .robots
                .iter()
                .take(gt.robot_count as usize)
                .filter(|g| {
                    g.kind == tr.kind
                        && (tr.kind == msgs::robot_kind::OBSTACLE || g.color == tr.color)
                })
                .map(|g| (g.position[0] - tr.position[0]).hypot(g.position[1] - tr.position[1]))
                .fold(f32::INFINITY, f32::min);
            if t.header.stamp_ns - tr.last_seen_ns < 100_000_000 {
                errors.push(d);
            }
        }
    }
    errors.sort_by(f32::total_cmp);
    assert!(errors.len() > 500, "{} samples", errors.len());
    let median = errors[errors.len() / 2];
    let p95 = errors[errors.len() * 95 / 100];
    eprintln!(
        "tracks within 0.1 s of a detection: median {median:.3} m, 95th percentile {p95:.3} m, {last_count} tracks at the end"
    );
    assert!(median < 0.1 && p95 < 0.3, "median {median}, p95 {p95}");
    assert!(last_count >= 8, "{last_count}");
    // `m7 eval tracking --log` scores the same tracks under the flight that made them: every
    // tracks message a frame, errors like the ones above.
    let summary = dir.path().join("eval.json");
    run_ok(
        m7().args(["eval", "tracking", "--log"])
            .arg(&log)
            .arg("--summary-json")
            .arg(&summary),
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert_eq!(v["frames"].as_u64(), Some(tracks.len() as u64), "{v}");
    let rmse = v["position_rmse_m"].as_f64().unwrap();
    assert!(rmse > 0.0 && rmse < 0.1, "{v}");
    assert!(v["in_view_matched"].as_f64().unwrap() > 0.8, "{v}");
    for k in [
        "id_swaps",
        "robot_id_changes",
        "coverage_95_gaussian",
        "obstacle_rmse_m",
    ] {
        assert!(v[k].is_number(), "{k}: {v}");
    }
    // A log that is not there: a non-zero exit that names it.
    let missing = dir.path().join("missing.mcap");
    let out = m7()
        .args(["eval", "tracking", "--log"])
        .arg(&missing)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("missing.mcap"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `m7 traj` plans from the shell: duration, solve time and motor forces, JSON and CSV; bad
/// waypoints are an error that names them.
#[test]
fn traj_plans_waypoints_from_the_shell() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("t.csv");
    let out = run_ok(
        m7().args([
            "traj",
            "--waypoints",
            "2,2,2; 6,3,2.5; 8,8,2; 12,9,3; 15,14,2,90",
            "--json",
            "--csv",
        ])
        .arg(&csv),
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = j["duration_s"].as_f64().unwrap();
    assert_eq!(j["segments"], 4);
    assert!((3.0..10.0).contains(&d), "{j}");
    let peak = j["peak_motor_force_n"].as_f64().unwrap();
    let min = j["min_motor_force_n"].as_f64().unwrap();
    assert!(peak <= 25.0 && peak > 20.0 && min >= 0.5, "{j}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "t");
    assert!(header.contains(&"f4") && header.contains(&"qw"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let last = rows.last().unwrap();
    assert!((last[0] - d).abs() < 1e-5 && (last[1] - 15.0).abs() < 1e-5);
    let yaw = header.iter().position(|h| *h == "yaw").unwrap();
    assert!((rows[0][yaw]).abs() < 1e-9 && (last[yaw] - 90f64.to_radians()).abs() < 1e-5);
    let f1 = header.iter().position(|h| *h == "f1").unwrap();
    for r in &rows {
        for f in &r[f1..f1 + 4] {
            assert!((0.5 - 1e-3..=25.0 + 1e-3).contains(f), "{f}");
        }
    }
    // With a horizontal limit: slower, and the reported peak within it.
    let out = run_ok(m7().args([
        "traj",
        "--waypoints",
        "2,2,2; 6,3,2.5; 8,8,2; 12,9,3; 15,14,2,90",
        "--max-accel-xy",
        "3",
        "--json",
    ]));
    let k: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let hp = k["peak_horizontal_accel_mps2"].as_f64().unwrap();
    assert!(hp <= 3.0 + 1e-9 && hp > 2.8, "{k}");
    assert!(
        j["peak_horizontal_accel_mps2"].as_f64().unwrap() > 3.5,
        "{j}"
    );
    assert!(k["duration_s"].as_f64().unwrap() > d, "{k} against {j}");
    for (args, want) in [
        (
            vec!["--waypoints", "1,1,1; 5,1,1", "--max-accel-xy", "0"],
            "--max-accel-xy must be a positive",
        ),
        (vec!["--waypoints", "2,2,2; 2,2,2"], "same position"),
        (
            vec!["--waypoints", "2,2,2; 4,x,2"],
            "waypoint 2: `x` is not a number",
        ),
        (vec!["--waypoints", "2,2,2"], "at least two waypoints"),
        (
            vec!["--waypoints", "1,1,1; 5,1,1", "--keep-out", "3,1.1,0.2"],
            "passes through keep-out column 0",
        ),
        (
            vec!["--waypoints", "1,1,1; 5,1,9", "--altitude", "0.5,4"],
            "outside the altitude limits",
        ),
    ] {
        let out = m7().arg("traj").args(&args).output().unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

#[test]
fn a_ground_station_watches_sim_realtime_on_udp() {
    // QGroundControl's end: a UDP socket the simulated autopilot's ground-station link sends to.
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let port = gcs.local_addr().unwrap().port();
    let dir = tempfile::tempdir().unwrap();
    let mut child = m7()
        .args(["sim", "--realtime", "--no-render", "--duration", "4"])
        .args(["--set", "mavlink.sitl_gcs_bind=\"127.0.0.1:0\""])
        .arg("--set")
        .arg(format!("mavlink.sitl_gcs_remote=\"127.0.0.1:{port}\""))
        .arg("--log")
        .arg(dir.path().join("rt.mcap"))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let (mut heartbeats, mut positions) = (0, 0);
    let mut buf = [0u8; 512];
    while t0.elapsed() < Duration::from_secs(8) && (heartbeats < 2 || positions < 10) {
        let Ok(n) = gcs.recv(&mut buf) else { continue };
        // MAVLink 2 frames from system 1, component 1; message id in bytes 7..10.
        let mut i = 0;
        while i + 12 <= n && buf[i] == 0xFD {
            let len = buf[i + 1] as usize;
            let id = u32::from_le_bytes([buf[i + 7], buf[i + 8], buf[i + 9], 0]);
            assert_eq!((buf[i + 5], buf[i + 6]), (1, 1), "from the autopilot");
            match id {
                0 => heartbeats += 1,
                32 => positions += 1,
                _ => {}
            }
            i += 12 + len + if buf[i + 2] & 1 == 1 { 13 } else { 0 };
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success());
    assert!(
        heartbeats >= 2 && positions >= 10,
        "the ground station heard {heartbeats} HEARTBEAT and {positions} LOCAL_POSITION_NED"
    );
}
