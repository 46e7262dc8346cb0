//! The ground robots' rules, checked statistically against the numbers of design.md on the
//! simulated robots' motion (firmware stepped at the simulator's 200 Hz tick, motion
//! integrated exactly between ticks).

use arena_sim::firmware::*;
use arena_sim::{Pose2, Switches, drive, layout, robot_rng};
use std::f64::consts::PI;

const DT_NS: u64 = 5_000_000;
const DT: f64 = 5e-3;

/// One target's run: (time, pose, mode) at every tick, with `switches(t)` read at each tick.
fn run_target(
    seed: u64,
    profile: Profile,
    seconds: f64,
    switches: impl Fn(u64) -> Switches,
) -> Vec<(u64, Pose2, TargetMode)> {
    let mut fw = TargetFirmware::new(profile);
    let mut rng = robot_rng(seed, 0);
    let mut pose = Pose2 {
        x: 10.0,
        y: 10.0,
        heading: 0.0,
    };
    let mut out = Vec::new();
    let ticks = (seconds * 200.0) as u64;
    for k in 0..=ticks {
        let t = k * DT_NS;
        let w = fw.step(t, switches(t), &mut rng);
        out.push((t, pose, fw.mode()));
        pose = drive(pose, w, DT);
    }
    out
}

/// Start times of segments of the given kind.
fn starts(run: &[(u64, Pose2, TargetMode)], pred: impl Fn(&TargetMode) -> bool) -> Vec<usize> {
    (0..run.len())
        .filter(|&i| pred(&run[i].2) && (i == 0 || !pred(&run[i - 1].2)))
        .collect()
}

fn spin_of(cause: SpinCause) -> impl Fn(&TargetMode) -> bool {
    move |m| matches!(m, TargetMode::Spin { cause: c, .. } if *c == cause)
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

#[test]
fn cruise_speed_is_330_mm_s() {
    let run = run_target(1, Profile::Firmware, 4.9, |_| Switches::default());
    let (a, b) = (run[0].1, run.last().unwrap().1);
    let speed = ((b.x - a.x).hypot(b.y - a.y)) / (run.last().unwrap().0 as f64 * 1e-9);
    assert!((speed - 0.330).abs() <= 0.005, "cruise {speed} m/s");
    assert!(wrap(b.heading - a.heading).abs() < 1e-9, "drives straight");
}

#[test]
fn reversal_every_20_s_spinning_180_degrees() {
    // A little past 600 s so the last reversal's spin completes.
    let run = run_target(2, Profile::Firmware, 603.0, |_| Switches::default());
    let spins = starts(&run, spin_of(SpinCause::Timer));
    assert_eq!(spins.len(), 30, "600 s / 20 s");
    for (n, &i) in spins.iter().enumerate() {
        let t = run[i].0 as f64 * 1e-9;
        assert!(
            (t - 20.0 * (n + 1) as f64).abs() < 0.006,
            "reversal {n} at {t} s"
        );
        // The spin's angle: heading change until the mode leaves the spin.
        let end = (i..run.len())
            .find(|&j| !spin_of(SpinCause::Timer)(&run[j].2))
            .unwrap();
        let turned = wrap(run[end].1.heading - run[i].1.heading)
            .abs()
            .to_degrees();
        assert!((turned - 180.0).abs() <= 2.0, "spin {n} turned {turned}°");
        // Clockwise: 0.5 s in, the heading has decreased by 0.5 s × 1.279 rad/s.
        let mid = wrap(run[i + 100].1.heading - run[i].1.heading);
        assert!(
            (mid + 0.5 * 2.0 * SPIN_WHEEL_SPEED / WHEEL_BASE).abs() < 1e-9,
            "clockwise, got {mid}"
        );
    }
}

#[test]
fn top_touch_spins_45_degrees_clockwise() {
    let run = run_target(3, Profile::Firmware, 8.0, |t| Switches {
        top_touch: t == 7_000_000_000,
        ..Default::default()
    });
    let s = starts(&run, spin_of(SpinCause::Touch));
    assert_eq!(s.len(), 1);
    let i = s[0];
    let end = (i..run.len())
        .find(|&j| !spin_of(SpinCause::Touch)(&run[j].2))
        .unwrap();
    let turned = wrap(run[end].1.heading - run[i].1.heading).to_degrees();
    assert!(
        (turned + 45.0).abs() <= 2.0,
        "turned {turned}° (clockwise is negative)"
    );
}

#[test]
fn noise_offsets_are_uniform_integers_and_last_850_ms() {
    // χ² over the 64 integer offsets, from many robots' noise events.
    let mut counts = [0u32; 64];
    let mut durations = Vec::new();
    for seed in 0..40 {
        let run = run_target(100 + seed, Profile::Firmware, 600.0, |_| {
            Switches::default()
        });
        for i in starts(&run, |m| matches!(m, TargetMode::Noise { .. })) {
            let TargetMode::Noise { offset_mm_s, .. } = run[i].2 else {
                unreachable!()
            };
            assert!((NOISE_MIN_MM_S..=NOISE_MAX_MM_S).contains(&offset_mm_s));
            counts[(offset_mm_s - NOISE_MIN_MM_S) as usize] += 1;
            let end = (i..run.len())
                .find(|&j| !matches!(run[j].2, TargetMode::Noise { .. }))
                .unwrap();
            durations.push(run[end].0 - run[i].0);
            // Noise events sit on the 5 s grid, never on the 20 s one.
            let t = run[i].0;
            assert!(
                t.is_multiple_of(NOISE_PERIOD_NS) && !t.is_multiple_of(REVERSAL_PERIOD_NS),
                "noise at {t}"
            );
        }
    }
    let n: u32 = counts.iter().sum();
    assert_eq!(
        n,
        40 * 90,
        "90 noise events per 600 s (120 five-second marks minus 30 reversals)"
    );
    let e = n as f64 / 64.0;
    let chi2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
    // 63 degrees of freedom: P(χ² > 103.4) = 0.001.
    assert!(chi2 < 103.4, "χ² = {chi2} over {counts:?}");
    assert!(
        counts[0] > 0 && counts[63] > 0,
        "both ends of −32..+31 occur"
    );
    for d in durations {
        assert_eq!(d, NOISE_DURATION_NS, "a noise segment lasts 850 ms");
    }
}

#[test]
fn noise_turns_by_the_offset() {
    // An offset o for 850 ms turns the robot by −2·o·0.85/0.258 rad (right v − o, left v + o).
    let run = run_target(5, Profile::Firmware, 6.0, |_| Switches::default());
    let i = starts(&run, |m| matches!(m, TargetMode::Noise { .. }))[0];
    let TargetMode::Noise { offset_mm_s, .. } = run[i].2 else {
        unreachable!()
    };
    let end = i + 170;
    let turned = wrap(run[end].1.heading - run[i].1.heading);
    let expect = -2.0 * offset_mm_s as f64 * 1e-3 * 0.85 / WHEEL_BASE;
    assert!((turned - expect).abs() < 1e-9, "{turned} vs {expect}");
}

#[test]
fn bump_spins_180_and_is_ignored_while_spinning_and_does_not_reset_the_timer() {
    // Bumped at 12 s and pressed again for the whole spin.
    let run = run_target(6, Profile::Firmware, 45.0, |t| Switches {
        front_bump: (12_000_000_000..14_000_000_000).contains(&t),
        ..Default::default()
    });
    let bumps = starts(&run, spin_of(SpinCause::Bump));
    assert_eq!(bumps.len(), 1, "the presses during the spin are ignored");
    let i = bumps[0];
    let end = (i..run.len())
        .find(|&j| !spin_of(SpinCause::Bump)(&run[j].2))
        .unwrap();
    // Segments are quantized to the 5 ms tick: 2456 ms becomes 2460 ms (180.3°).
    assert_eq!(run[end].0 - run[i].0, SPIN_180_NS.div_ceil(DT_NS) * DT_NS);
    let turned = wrap(run[end].1.heading - run[i].1.heading)
        .abs()
        .to_degrees();
    assert!((turned - 180.0).abs() <= 2.0, "{turned}");
    let reversals: Vec<f64> = starts(&run, spin_of(SpinCause::Timer))
        .iter()
        .map(|&i| run[i].0 as f64 * 1e-9)
        .collect();
    assert_eq!(
        reversals,
        vec![20.0, 40.0],
        "the 20 s timer keeps its phase"
    );
}

#[test]
fn reversal_due_during_a_touch_spin_follows_it() {
    let run = run_target(7, Profile::Firmware, 24.0, |t| Switches {
        top_touch: t == 19_800_000_000,
        ..Default::default()
    });
    let touch = starts(&run, spin_of(SpinCause::Touch))[0];
    let rev = starts(&run, spin_of(SpinCause::Timer))[0];
    assert_eq!(run[touch].0, 19_800_000_000);
    assert_eq!(
        run[rev].0 - run[touch].0,
        SPIN_45_NS.div_ceil(DT_NS) * DT_NS,
        "queued until the touch spin ends"
    );
}

#[test]
fn obstacles_drive_their_5_m_circle_clockwise_at_0_33_m_s() {
    let mut rng = robot_rng(1, 10);
    for start in layout::obstacles((10.0, 10.0), 5.0, 4, &mut rng) {
        assert!((1.0..=2.0).contains(&start.pole_height));
        let mut fw = ObstacleFirmware::new(Profile::Firmware, 5.0);
        let mut pose = start.pose;
        let mut dist = 0.0;
        let mut angle0 = (pose.y - 10.0).atan2(pose.x - 10.0);
        let mut swept = 0.0;
        for k in 0..120_000u64 {
            let w = fw.step(k * DT_NS, false);
            let next = drive(pose, w, DT);
            dist += (next.x - pose.x).hypot(next.y - pose.y);
            pose = next;
            let r = (pose.x - 10.0).hypot(pose.y - 10.0);
            assert!((r - 5.0).abs() <= 0.1, "off its circle: r = {r}");
            let a = (pose.y - 10.0).atan2(pose.x - 10.0);
            swept += wrap(a - angle0);
            angle0 = a;
        }
        assert!(
            (dist / 600.0 - 0.33).abs() < 0.005,
            "speed {}",
            dist / 600.0
        );
        assert!(swept < 0.0, "clockwise");
    }
}

#[test]
fn obstacle_stops_while_blocked() {
    let mut fw = ObstacleFirmware::new(Profile::Firmware, 5.0);
    for k in 0..600u64 {
        let blocked = (200..400).contains(&k);
        let w = fw.step(k * DT_NS, blocked);
        assert_eq!(w.forward() == 0.0, blocked, "tick {k}");
        assert_eq!(fw.is_stopped(), blocked);
    }
    // Paper profile: a single hit pauses it for 2 s.
    let mut fw = ObstacleFirmware::new(Profile::Paper, 5.0);
    let stopped: Vec<bool> = (0..1000u64)
        .map(|k| fw.step(k * DT_NS, k == 100).forward() == 0.0)
        .collect();
    assert_eq!(stopped.iter().filter(|&&s| s).count(), 400, "2 s at 200 Hz");
    assert!(stopped[100] && stopped[499] && !stopped[500]);
}

#[test]
fn paper_profile_heading_noise_is_gaussian_20_degrees() {
    let mut angles = Vec::new();
    for seed in 0..30 {
        let run = run_target(500 + seed, Profile::Paper, 600.0, |_| Switches::default());
        for i in starts(&run, spin_of(SpinCause::HeadingNoise)) {
            let end = (i..run.len())
                .find(|&j| !spin_of(SpinCause::HeadingNoise)(&run[j].2))
                .unwrap();
            angles.push(wrap(run[end].1.heading - run[i].1.heading));
        }
    }
    let n = angles.len() as f64;
    assert!(n > 2000.0);
    let mean = angles.iter().sum::<f64>() / n;
    let sd = (angles.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    assert!(mean.abs() < 0.02, "mean {mean}");
    assert!(
        (sd.to_degrees() - 20.0).abs() < 2.0,
        "σ = {}°",
        sd.to_degrees()
    );
}

#[test]
fn start_layout_matches_the_rules() {
    let t = layout::targets((10.0, 10.0), 1.0, 10);
    assert_eq!(t.len(), 10);
    for (i, s) in t.iter().enumerate() {
        let r = (s.pose.x - 10.0).hypot(s.pose.y - 10.0);
        assert!((r - 1.0).abs() < 1e-12);
        let outward = (s.pose.y - 10.0).atan2(s.pose.x - 10.0);
        assert!(
            wrap(s.pose.heading - outward).abs() < 1e-12,
            "faces outward"
        );
        assert_eq!(
            s.color,
            if i % 2 == 0 {
                msgs::color::RED
            } else {
                msgs::color::GREEN
            }
        );
    }
    assert_eq!(
        t.iter().filter(|s| s.color == msgs::color::GREEN).count(),
        5
    );
}

#[test]
fn same_seed_same_noise_different_seed_different() {
    let a = run_target(9, Profile::Firmware, 120.0, |_| Switches::default());
    let b = run_target(9, Profile::Firmware, 120.0, |_| Switches::default());
    let c = run_target(10, Profile::Firmware, 120.0, |_| Switches::default());
    let bits = |r: &[(u64, Pose2, TargetMode)]| {
        r.iter()
            .map(|(_, p, _)| (p.x.to_bits(), p.y.to_bits(), p.heading.to_bits()))
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_ne!(bits(&a), bits(&c));
}
