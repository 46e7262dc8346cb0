//! `m7 cameras list` (what both back ends see attached) and `m7 cameras test` (stream the
//! configured cameras into their topics for a while and measure them).

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use m7::ConfigArgs;
use serde_json::json;
use stack::config;
use std::time::{Duration, Instant};

#[derive(Subcommand, Debug)]
pub enum CamerasCmd {
    /// List the cameras attached: GenICam devices Aravis finds (USB3 Vision; GigE Vision by
    /// broadcast discovery) and V4L2 capture devices.
    List {
        /// Print as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Stream every camera with a `[NAME.device]` table (cameras.toml) into its `camera/*`
    /// topic for a while and report frames/s, losses, stalls, the delay from the exposure to
    /// the topic and the CPU per frame.
    Test {
        /// How long [s].
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Print as JSON.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        config: ConfigArgs,
    },
}

pub fn run(cmd: CamerasCmd) -> Result<()> {
    match cmd {
        CamerasCmd::List { json } => {
            let (found, notes) = camera_io::list();
            if json {
                let v: Vec<_> = found
                    .iter()
                    .map(|a| json!({"backend": a.backend, "id": a.id, "detail": a.detail}))
                    .collect();
                println!(
                    "{}",
                    serde_json::to_string_pretty(&json!({"cameras": v, "notes": notes}))?
                );
            } else {
                if found.is_empty() {
                    println!("no camera attached");
                }
                for a in &found {
                    println!("{:7} {:40} {}", a.backend, a.id, a.detail);
                }
                for n in &notes {
                    println!("note: {n}");
                }
            }
            Ok(())
        }
        CamerasCmd::Test {
            seconds,
            json,
            config,
        } => test(seconds, json, &config),
    }
}

/// CPU time of this process (every thread, the drivers' included) `[s]`.
fn process_cpu_s() -> f64 {
    // utime and stime, fields 14 and 15 of /proc/self/stat, in clock ticks (100 Hz on Linux).
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = &s[s.rfind(')')? + 2..];
            let f: Vec<&str> = rest.split_whitespace().collect();
            Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

fn test(seconds: f64, as_json: bool, args: &ConfigArgs) -> Result<()> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
        bail!("--seconds {seconds}: give 0 < seconds ≤ 3600");
    }
    let dir = args.config_dir.clone().unwrap_or_else(config::default_dir);
    let cfg = config::Config::load(&dir, &args.overrides)?;
    let settings = stack::camera_stage::configured(&cfg)?;
    if settings.is_empty() {
        bail!(
            "no camera has a [NAME.device] table in {} (see the README's \"Cameras on the vehicle\")",
            dir.join("cameras.toml").display()
        );
    }
    let instance = format!("m7-camtest-{}", std::process::id());
    let bus = bus::Bus::new(&instance, "cameras_test").context("the bus")?;
    let t0 = Instant::now();
    let now = || t0.elapsed().as_nanos() as u64;
    let mut cams = Vec::new();
    for s in settings {
        let topic = msgs::topics::CAMERAS[s.camera_id as usize];
        let publisher = bus.image_publisher(topic, 752 * 480 * 3)?;
        let source = camera_io::Source::open(s, now())?;
        eprintln!("{}: {}", source.settings().name, source.describe());
        cams.push((source, publisher, Vec::<f64>::new(), Vec::<f64>::new()));
    }
    let cpu0 = process_cpu_s();
    let start = Instant::now();
    let timeout = if cams.len() == 1 {
        Duration::from_millis(20)
    } else {
        Duration::ZERO
    };
    while start.elapsed().as_secs_f64() < seconds {
        for (source, publisher, to_topic, device_to_topic) in &mut cams {
            let mut sent = None;
            let p = source.poll(&now, timeout, &mut |h, fill| {
                if publisher.publish_with(h, |dst| fill(dst)).is_ok() {
                    sent = Some((h.header.stamp_ns, now(), camera_io::realtime_ns()));
                }
            });
            if let (camera_io::Polled::Published { .. }, Some((stamp, at, real))) = (&p, sent) {
                to_topic.push(at.saturating_sub(stamp) as f64 * 1e-6);
                if let Some(d) = source.last_device_ns() {
                    device_to_topic.push((real as f64 - d as f64) * 1e-6);
                }
            }
        }
        if timeout.is_zero() {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu = process_cpu_s() - cpu0;
    let median = |v: &mut Vec<f64>| {
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let p99 = |v: &Vec<f64>| {
        if v.is_empty() {
            f64::NAN
        } else {
            v[(v.len() * 99 / 100).min(v.len() - 1)]
        }
    };
    let mut total = 0;
    let mut out = Vec::new();
    for (source, _, to_topic, device_to_topic) in &mut cams {
        let (frames, lost, incomplete, stalls, reconnects) = source.counts();
        total += frames;
        let s = source.settings();
        let m = median(to_topic);
        let md = median(device_to_topic);
        out.push(json!({
            "camera": s.name,
            "device": source.describe(),
            "frames": frames,
            "frames_per_s": frames as f64 / wall,
            "configured_rate": s.rate,
            "lost": lost,
            "incomplete": incomplete,
            "stalls": stalls,
            "reconnects": reconnects,
            "exposure_middle_to_topic_median_ms": m,
            "exposure_middle_to_topic_p99_ms": p99(to_topic),
            "device_timestamp_to_topic_median_ms": md,
            "device_timestamp_to_topic_p99_ms": p99(device_to_topic),
        }));
    }
    let cpu_per_frame_ms = if total > 0 {
        cpu * 1e3 / total as f64
    } else {
        f64::NAN
    };
    let summary = json!({
        "seconds": wall,
        "cameras": out,
        "cpu_s": cpu,
        "cpu_per_frame_ms": cpu_per_frame_ms,
        "cpu_share_of_a_core": cpu / wall,
    });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        for c in summary["cameras"].as_array().unwrap() {
            println!(
                "{}: {} frames in {:.1} s ({:.1}/s of {}), {} lost, {} incomplete, {} stalls, {} reconnects; exposure middle → topic median {:.2} ms (p99 {:.2}); device timestamp → topic median {:.2} ms (p99 {:.2}; meaningful when the camera's clock is the host's)",
                c["camera"].as_str().unwrap_or(""),
                c["frames"],
                wall,
                c["frames_per_s"].as_f64().unwrap_or(0.0),
                c["configured_rate"],
                c["lost"],
                c["incomplete"],
                c["stalls"],
                c["reconnects"],
                c["exposure_middle_to_topic_median_ms"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                c["exposure_middle_to_topic_p99_ms"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                c["device_timestamp_to_topic_median_ms"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                c["device_timestamp_to_topic_p99_ms"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
            );
        }
        println!(
            "CPU: {cpu:.2} s over {wall:.1} s ({:.1} % of a core), {cpu_per_frame_ms:.3} ms a frame (this process, the drivers' threads included)",
            100.0 * cpu / wall
        );
    }
    Ok(())
}
