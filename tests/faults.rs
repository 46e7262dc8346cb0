//! The runtime's faults and timers: a stage that panics or fails stops the graph with its
//! name and the log is still finished with the run's summary in it; a stage's timer steps it
//! at its deadlines, in lockstep and in realtime.

use bus::{Graph, Inbox, Mode, MonotonicClock, Outbox, SimClock, Stage, StageError};
use log::{LogReader, Profile, RecorderConfig, RecorderStage};
use msgs::topics::{IMU, ODOMETRY};
use msgs::{Header, Imu, TopicInfo};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Panics (or fails, with `fail`) on its `at`-th input.
struct Faulty {
    at: u32,
    seen: u32,
    fail: bool,
}
impl Stage for Faulty {
    fn name(&self) -> String {
        "faulty".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![IMU.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![ODOMETRY.info]
    }
    fn step(&mut self, inbox: &Inbox, _: &mut Outbox) -> Result<(), StageError> {
        self.seen += inbox.len() as u32;
        if self.seen >= self.at {
            if self.fail {
                return Err(StageError::Failed("the estimator diverged".into()));
            }
            panic!("index out of bounds (on purpose)");
        }
        Ok(())
    }
}

fn imu(t: u64) -> Imu {
    Imu {
        header: Header {
            stamp_ns: t,
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn a_panicking_stage_stops_lockstep_with_its_name_and_the_log_keeps_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fault.mcap");
    let clock = Arc::new(SimClock::new());
    let mut g = Graph::new(
        &format!("fault-ls-{}", std::process::id()),
        Mode::Lockstep,
        clock.clone(),
    )
    .unwrap();
    let (rec, _) = RecorderStage::create(RecorderConfig::new(&path, Profile::Replay)).unwrap();
    g.spawn(Box::new(rec)).unwrap();
    g.spawn(Box::new(Faulty {
        at: 10,
        seen: 0,
        fail: false,
    }))
    .unwrap();
    let mut src = g.source("sim", &[IMU.info], &[]).unwrap();
    let mut error = None;
    for k in 0..100u64 {
        let t = k * 5_000_000;
        clock.set_ns(t);
        src.outbox().publish(IMU, &imu(t)).unwrap();
        if let Err(e) = g.settle() {
            error = Some((k, e));
            break;
        }
    }
    let (k, e) = error.expect("the panic stops the graph");
    assert_eq!(k, 9, "on the tenth sample");
    assert!(
        matches!(&e, StageError::Panicked(s) if s == "faulty"),
        "{e}"
    );
    assert_eq!(e.to_string(), "stage `faulty` panicked");
    let reports = g
        .shutdown_with(|r| serde_json::json!({"failed_stage": "faulty", "stages": r.len()}))
        .unwrap();
    drop(src);
    assert_eq!(reports.len(), 2);
    let r = LogReader::open(&path).unwrap();
    assert!(r.info().complete, "the log is finished");
    let imu = r
        .messages()
        .filter(|m| m.as_ref().unwrap().topic == "imu")
        .count();
    assert_eq!(imu, 10, "every sample up to the fault is in the log");
    let s: serde_json::Value = serde_json::from_str(r.info().summary.as_ref().unwrap()).unwrap();
    assert_eq!(s["failed_stage"], "faulty");
    assert_eq!(
        s["stages"], 1,
        "the summary sees every stage but the recorder"
    );
}

#[test]
fn a_failing_realtime_stage_is_reported_with_its_name_and_error() {
    let clock = Arc::new(MonotonicClock::new());
    let mut g = Graph::new(
        &format!("fault-rt-{}", std::process::id()),
        Mode::Realtime,
        clock,
    )
    .unwrap();
    g.spawn(Box::new(Faulty {
        at: 3,
        seen: 0,
        fail: true,
    }))
    .unwrap();
    let mut src = g.source("sim", &[IMU.info], &[]).unwrap();
    let t0 = Instant::now();
    let mut failed = None;
    let mut k = 0;
    while failed.is_none() && t0.elapsed() < Duration::from_secs(10) {
        src.outbox().publish(IMU, &imu(k)).unwrap();
        k += 1;
        std::thread::sleep(Duration::from_millis(5));
        failed = g.failed_stage();
    }
    let e = failed.expect("the failure is reported");
    assert_eq!(
        e.to_string(),
        "stage `faulty` failed: the estimator diverged"
    );
    g.shutdown().unwrap();
    drop(src);
}

/// Steps on its own timer, recording when, with how many inputs, and whether the timer was due.
struct Ticker {
    period: u64,
    last: Option<u64>,
    steps: Arc<Mutex<Vec<(u64, usize, bool)>>>,
}
impl Stage for Ticker {
    fn name(&self) -> String {
        "ticker".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![IMU.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        let now = out.now_ns();
        let due = self.deadline_ns().is_some_and(|d| now >= d);
        self.steps.lock().unwrap().push((now, inbox.len(), due));
        if due {
            self.last = Some(now);
        }
        Ok(())
    }
    fn deadline_ns(&self) -> Option<u64> {
        Some(self.last.map_or(0, |t| t + self.period))
    }
}

#[test]
fn a_lockstep_timer_steps_the_stage_at_its_deadlines_and_never_in_between() {
    let clock = Arc::new(SimClock::new());
    let mut g = Graph::new(
        &format!("timer-ls-{}", std::process::id()),
        Mode::Lockstep,
        clock.clone(),
    )
    .unwrap();
    let steps = Arc::new(Mutex::new(Vec::new()));
    g.spawn(Box::new(Ticker {
        period: 20_000_000,
        last: None,
        steps: steps.clone(),
    }))
    .unwrap();
    let mut src = g.source("sim", &[IMU.info], &[]).unwrap();
    for k in 0..100u64 {
        let t = k * 5_000_000;
        clock.set_ns(t);
        // An input at 7 of the ticks: those step it on the input as well.
        if k % 15 == 7 {
            src.outbox().publish(IMU, &imu(t)).unwrap();
        }
        g.settle().unwrap();
    }
    let steps = steps.lock().unwrap().clone();
    let timer: Vec<u64> = steps.iter().filter(|s| s.2).map(|s| s.0).collect();
    assert_eq!(timer, (0..25).map(|i| i * 20_000_000).collect::<Vec<_>>());
    let inputs: Vec<u64> = steps.iter().filter(|s| s.1 > 0).map(|s| s.0).collect();
    assert_eq!(
        inputs,
        (0..100u64)
            .filter(|k| k % 15 == 7)
            .map(|k| k * 5_000_000)
            .collect::<Vec<_>>()
    );
    // 25 timer steps and 7 input steps, one of them (k = 52, t = 0.26 s) both at once: one
    // step, not two, and no step at any other tick.
    assert_eq!(steps.len(), 25 + 7 - 1);
    g.shutdown().unwrap();
    drop(src);
}

#[test]
fn a_realtime_timer_wakes_the_stage_without_inputs() {
    let clock = Arc::new(MonotonicClock::new());
    let mut g = Graph::new(
        &format!("timer-rt-{}", std::process::id()),
        Mode::Realtime,
        clock,
    )
    .unwrap();
    let steps = Arc::new(Mutex::new(Vec::new()));
    g.spawn(Box::new(Ticker {
        period: 10_000_000,
        last: None,
        steps: steps.clone(),
    }))
    .unwrap();
    std::thread::sleep(Duration::from_millis(400));
    g.shutdown().unwrap();
    let n = steps.lock().unwrap().len();
    // 40 at 100 Hz; a loaded 2-core machine may stretch some sleeps.
    assert!((15..=45).contains(&n), "{n} timer steps in 0.4 s");
}

/// A realtime sink that sleeps in its first step, so its input queue overflows behind it.
struct Slow {
    slept: bool,
}
impl Stage for Slow {
    fn name(&self) -> String {
        "slow".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![IMU.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        Vec::new()
    }
    fn step(&mut self, _: &Inbox, _: &mut Outbox) -> Result<(), StageError> {
        if !self.slept {
            self.slept = true;
            std::thread::sleep(Duration::from_millis(300));
        }
        Ok(())
    }
    fn is_sink(&self) -> bool {
        true
    }
}

#[test]
fn a_realtime_stage_that_falls_behind_counts_what_its_full_queue_overwrote() {
    let clock = Arc::new(MonotonicClock::new());
    let mut g = Graph::new(
        &format!("missed-rt-{}", std::process::id()),
        Mode::Realtime,
        clock,
    )
    .unwrap();
    g.spawn(Box::new(Slow { slept: false })).unwrap();
    let mut src = g.source("sim", &[IMU.info], &[]).unwrap();
    // One to wake it into its sleep, then 1000 while it sleeps: more than its queue holds.
    src.outbox().publish(IMU, &imu(0)).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    for k in 1..=1000u64 {
        src.outbox().publish(IMU, &imu(k)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    let reports = g.shutdown().unwrap();
    drop(src);
    let slow = reports.iter().find(|r| r.name == "slow").unwrap();
    let missed = slow.missed.get("imu").copied().unwrap_or(0);
    assert!(missed > 0, "{slow:?}");
    assert_eq!(slow.received + missed, 1001, "{slow:?}");
    assert_eq!(slow.to_json()["missed"]["imu"], missed);
}
