//! Lockstep determinism: a seeded multi-stage pipeline with fan-out and fan-in, whose stages
//! are sensitive to the order of their inputs, logs identical bytes on two runs, one of them
//! with CPU-burning threads competing for the two cores.

use bus::{Graph, Inbox, Mode, Outbox, SimClock, Stage, StageError};
use log::{LogReader, Profile, RecorderConfig, RecorderStage};
use msgs::topics::{DECISION, GRID_FIX, IMU, ODOMETRY, RANGE, TRACKS};
use msgs::{Decision, GridFix, Header, Imu, Odometry, Range, TopicInfo, Tracks};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// FNV-1a over the order in which a stage saw its inputs.
fn mix(h: u64, x: u64) -> u64 {
    (h ^ x).wrapping_mul(0x100_0000_01b3)
}

struct Integrator {
    v: [f32; 3],
    h: u64,
}
impl Stage for Integrator {
    fn name(&self) -> String {
        "integrator".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![IMU.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![ODOMETRY.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for imu in inbox.messages(IMU) {
            for i in 0..3 {
                self.v[i] = self.v[i] * 0.99 + imu.accel[i] * 0.005;
            }
            self.h = mix(self.h, imu.header.stamp_ns);
            let o = Odometry {
                header: imu.header,
                velocity: self.v,
                reset_counter: self.h as u32,
                ..Default::default()
            };
            out.publish(ODOMETRY, &o)?;
        }
        Ok(())
    }
}

/// Fan-in of two source topics; its output depends on the order it sees them in.
struct Fuser {
    h: u64,
}
impl Stage for Fuser {
    fn name(&self) -> String {
        "fuser".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![IMU.info, RANGE.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![GRID_FIX.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        let mut last = 0;
        for r in inbox {
            self.h = mix(self.h, r.topic_index as u64 * 1_000_003 + r.seq as u64);
            last = r.stamp_ns;
        }
        let g = GridFix {
            header: Header {
                stamp_ns: last,
                ..Default::default()
            },
            nodes_matched: self.h as u32,
            valid: 1,
            ..Default::default()
        };
        out.publish(GRID_FIX, &g)
    }
}

/// Fan-in of the two parallel stages above.
struct Tracker {
    h: u64,
}
impl Stage for Tracker {
    fn name(&self) -> String {
        "tracker".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![ODOMETRY.info, GRID_FIX.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![TRACKS.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for r in inbox {
            self.h = mix(self.h, r.topic_index as u64);
            if let Some(o) = r.get(ODOMETRY) {
                self.h = mix(self.h, o.reset_counter as u64);
            }
            if let Some(g) = r.get(GRID_FIX) {
                self.h = mix(self.h, g.nodes_matched as u64);
            }
        }
        let mut t = Tracks {
            count: 1,
            timer_phase: (self.h % 20_000) as f32 * 1e-3,
            ..Default::default()
        };
        t.header.stamp_ns = inbox.iter().map(|r| r.stamp_ns).max().unwrap_or(0);
        t.tracks[0].position = [
            (self.h % 2000) as f32 * 0.01,
            ((self.h >> 11) % 2000) as f32 * 0.01,
        ];
        out.publish(TRACKS, &t)
    }
}

struct Planner;
impl Stage for Planner {
    fn name(&self) -> String {
        "planner".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![TRACKS.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![DECISION.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        for t in inbox.messages(TRACKS) {
            let d = Decision {
                header: t.header,
                action: msgs::action::TOUCH,
                goal_position: [t.tracks[0].position[0], t.tracks[0].position[1], 1.0],
                ..Default::default()
            };
            out.publish(DECISION, &d)?;
        }
        Ok(())
    }
}

/// Runs the pipeline for `ticks` ticks with `seed`; returns every logged m7 message as
/// (topic, log time, bytes).
fn run(seed: u64, ticks: u64, burn: bool, tag: &str) -> Vec<(String, u64, Vec<u8>)> {
    let stop = Arc::new(AtomicBool::new(false));
    let burners: Vec<_> = (0..if burn { 3 } else { 0 })
        .map(|_| {
            let s = stop.clone();
            std::thread::spawn(move || {
                let mut x = 1u64;
                while !s.load(Ordering::Relaxed) {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    std::hint::black_box(x);
                }
            })
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let clock = Arc::new(SimClock::new());
    let inst = format!("ls-{tag}-{}", std::process::id());
    let mut g = Graph::new(&inst, Mode::Lockstep, clock.clone()).unwrap();
    let (rec, _summary) =
        RecorderStage::create(RecorderConfig::new(&path, Profile::Replay)).unwrap();
    g.spawn(Box::new(rec)).unwrap();
    g.spawn(Box::new(Integrator { v: [0.0; 3], h: 0 })).unwrap();
    g.spawn(Box::new(Fuser { h: 0 })).unwrap();
    g.spawn(Box::new(Tracker { h: 0 })).unwrap();
    g.spawn(Box::new(Planner)).unwrap();
    let mut src = g.source("sim", &[IMU.info, RANGE.info], &[]).unwrap();
    let mut rng = seed.wrapping_mul(0x9E3779B97F4A7C15) | 1;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    for k in 0..ticks {
        let t = k * 5_000_000;
        clock.set_ns(t);
        let header = Header {
            stamp_ns: t,
            ..Default::default()
        };
        // Two IMU samples per tick and a range every fourth: several messages per round.
        for _ in 0..2 {
            src.outbox()
                .publish(
                    IMU,
                    &Imu {
                        header,
                        accel: [next(), next(), 9.81 + next()],
                        gyro: [next(), next(), next()],
                        ..Default::default()
                    },
                )
                .unwrap();
        }
        if k % 4 == 0 {
            src.outbox()
                .publish(
                    RANGE,
                    &Range {
                        header,
                        distance: 1.0 + next(),
                        ..Default::default()
                    },
                )
                .unwrap();
        }
        let rounds = g.settle().unwrap();
        assert!(
            rounds >= 4,
            "the chain is four stages deep, got {rounds} rounds"
        );
    }
    drop(src);
    let reports = g.shutdown().unwrap();
    stop.store(true, Ordering::Relaxed);
    for b in burners {
        b.join().unwrap();
    }
    let tracker = reports.iter().find(|r| r.name == "tracker").unwrap();
    assert!(
        tracker.steps >= ticks,
        "tracker stepped {} times",
        tracker.steps
    );
    let reader = LogReader::open(&path).unwrap();
    assert!(reader.info().complete);
    reader
        .messages()
        .map(|m| m.unwrap())
        .filter(|m| m.is_m7())
        .map(|m| (m.topic, m.log_time, m.data.into_owned()))
        .collect()
}

#[test]
fn seeded_pipeline_is_bitwise_reproducible_under_load() {
    let ticks = 300;
    let a = run(7, ticks, false, "a");
    let b = run(7, ticks, true, "b");
    let count = |topic: &str| a.iter().filter(|m| m.0 == topic).count();
    assert_eq!(count("imu"), 2 * ticks as usize);
    assert_eq!(count("range"), ticks as usize / 4);
    assert_eq!(count("odometry"), 2 * ticks as usize);
    assert!(count("tracks") >= ticks as usize && count("decision") == count("tracks"));
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x, y, "message {i} differs between the two runs");
    }
    // A different seed gives different data: the comparison above is not vacuous.
    let c = run(8, 20, false, "c");
    assert_ne!(a[..c.len()], c[..]);
}
