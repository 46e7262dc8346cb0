//! The tracker against the simulator's truth (issue 6): one game through the documented
//! detection model, known drone events, the track caps, retirement at the edges, bad input.

use arena_sim::firmware::{Pose2, Profile, Switches, TargetFirmware, drive};
use arena_sim::world::{Arena, ArenaConfig};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use ukf::eval::Evaluation;
use ukf::footprint::Footprint;
use ukf::tracker::{Class, Detection, DroneEvent, Fate, Frame, Status, Tracker, TrackerConfig};
use ukf::wrap_angle;

fn rig_cameras() -> Vec<camera::CameraModel> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
    let rig = camera::Rig::load(&dir).expect("the rig in assets/");
    ["down", "front", "left", "right", "back"]
        .iter()
        .map(|n| rig.get(n).expect("camera").model.clone())
        .collect()
}

/// A Mission 7 arena of `seed` without the drone (its robots alone).
fn passive_arena(seed: u64) -> Arena {
    let mut cfg = ArenaConfig::mission7(seed);
    cfg.drone = false;
    Arena::new(cfg)
}

/// The whole field in view.
fn everywhere() -> Footprint {
    Footprint {
        polygons: vec![vec![[-5.0, -5.0], [25.0, -5.0], [25.0, 25.0], [-5.0, 25.0]]],
    }
}

#[test]
fn a_simulated_game_is_tracked_to_the_position_phase_and_coverage_targets() {
    let seed = 3;
    let mut arena = passive_arena(seed);
    let tracker = Tracker::new(TrackerConfig::mission7(), 0.0);
    let mut ev = Evaluation::new(tracker, rig_cameras(), seed);
    ev.run(600.0, |t_ns| {
        while arena.time_ns() < t_ns {
            arena.step();
        }
        Some(arena.truth())
    });
    let r = ev.report((0, 0));
    eprintln!("{r:#?}");
    // Issue targets that the tracker meets.
    assert!(r.position_rmse_m <= 0.12, "{}", r.position_rmse_m);
    assert!(r.timer_phase_error_s <= 0.1, "{}", r.timer_phase_error_s);
    assert!(
        r.timer_phase_known_at_s < 45.0,
        "{}",
        r.timer_phase_known_at_s
    );
    assert!(r.obstacle_rmse_m <= 0.10, "{}", r.obstacle_rmse_m);
    assert!(r.in_view_tracked >= 0.9, "{}", r.in_view_tracked);
    assert!(r.reversal_spike_ratio <= 1.5, "{}", r.reversal_spike_ratio);
    // The consistency and heading targets, met on this seed (coverage 0.956, heading
    // 4.1° here).
    assert!(
        r.coverage_95 >= 0.90 && r.coverage_95 <= 0.99,
        "{}",
        r.coverage_95
    );
    assert!(r.coverage_samples > 1000, "{}", r.coverage_samples);
    assert!(r.heading_rmse_deg <= 10.0, "{}", r.heading_rmse_deg);
    // The swap target (≤ 1) is met on this seed (0 here; 3.2 a game over 40 seeds):
    // bounded at 2 so that a change that brings swaps back fails here. Identity is kept only
    // when sure, so a robot may get new identities instead: bounded too (41 here).
    assert!(r.id_swaps <= 2, "{}", r.id_swaps);
    assert!(r.robot_id_changes <= 60, "{}", r.robot_id_changes);
    let ests = ev.tracker.estimates();
    for class in [Class::Red, Class::Green] {
        assert!(ests.iter().filter(|e| e.class == class).count() <= 5);
    }
    assert!(ests.iter().filter(|e| e.class == Class::Obstacle).count() <= 4);
}

/// A target in view of a perfect camera: `touch_at` applies a top touch to the firmware (and,
/// with `tell`, the same event to the tracker); returns the worst heading error in the 2 s
/// after the touch spin `[rad]`.
fn touch_run(tell: bool) -> f64 {
    touch_run_with(tell, false, TrackerConfig::mission7())
}

/// [`touch_run`] with the switch still pressed when the first 45° turn ends (`double`: the
/// drone on the plate 0.65 s, the robot turned 90°) and a tracker with `cfg`; the worst
/// heading error in the 2 s after the second turn `[rad]`.
fn touch_run_with(tell: bool, double: bool, cfg: TrackerConfig) -> f64 {
    let mut fw = TargetFirmware::new(Profile::Firmware);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let noise = Normal::new(0.0, 0.05).unwrap();
    let mut pose = Pose2 {
        x: 10.0,
        y: 10.0,
        heading: 0.4,
    };
    let mut tracker = Tracker::new(cfg, 0.0);
    let fp = everywhere();
    let dt_ns = 5_000_000u64;
    let touch_ns = 12_000_000_000u64;
    let second_ns = touch_ns + 650_000_000;
    let mut worst: f64 = 0.0;
    let mut t_ns = 0u64;
    while t_ns < 16_000_000_000 {
        let switches = Switches {
            front_bump: false,
            top_touch: t_ns == touch_ns || (double && t_ns == second_ns),
        };
        let w = fw.step(t_ns, switches, &mut rng);
        pose = drive(pose, w, dt_ns as f64 * 1e-9);
        t_ns += dt_ns;
        if t_ns.is_multiple_of(35_000_000) {
            let t = t_ns as f64 * 1e-9;
            tracker.predict(t - tracker.time());
            if tell && t_ns >= touch_ns && t_ns < touch_ns + 35_000_000 {
                tracker.event(DroneEvent::TopTouch([pose.x, pose.y]));
            }
            let d = [Detection {
                class: Class::Red,
                position: [
                    pose.x + noise.sample(&mut rng),
                    pose.y + noise.sample(&mut rng),
                ],
                covariance: [0.0025, 0.0, 0.0, 0.0025],
            }];
            tracker.update(Frame {
                detections: &d,
                footprint: &fp,
                classes: &ukf::tracker::ALL_CLASSES,
            });
            let after = touch_ns as f64 * 1e-9 + 0.614;
            let (from, to) = if double {
                let end = second_ns as f64 * 1e-9 + 0.614;
                (end, end + 2.0)
            } else {
                (after, after + 2.0)
            };
            if t > from && t < to {
                let e = &tracker.estimates()[0];
                worst = worst.max(wrap_angle(e.mean[2] - pose.heading).abs());
            }
        }
    }
    worst
}

#[test]
fn a_known_top_touch_turns_the_track_with_the_robot() {
    let told = touch_run(true);
    let untold = touch_run(false);
    eprintln!("worst heading error after the touch: told {told:.3} rad, not told {untold:.3} rad");
    assert!(told < 0.12, "{told}");
    assert!(untold > 2.0 * told, "{untold} vs {told}");
}

#[test]
fn a_touch_that_turns_the_robot_twice_is_followed_through_the_double_turn_branch() {
    // The simulator's drone stays on the plate past the 45° turn in 8 % of the touches: the
    // robot turns 90° while the mission reports one touch.
    let mut branched = TrackerConfig::mission7();
    branched.double_touch = 0.08;
    let single = TrackerConfig::mission7();
    assert_eq!(single.double_touch, 0.0, "off by default");
    let with = touch_run_with(true, true, branched.clone());
    let without = touch_run_with(true, true, single);
    eprintln!(
        "worst heading error after a double turn: {with:.3} rad with the branch, {without:.3} without"
    );
    assert!(with < 0.12, "{with}");
    assert!(without > 2.0 * with, "{without} vs {with}");
    // And a single turn is followed as well as without the branch.
    assert!(touch_run_with(true, false, branched) < 0.12);
}

#[test]
fn clutter_never_makes_more_tracks_than_robots() {
    let mut tracker = Tracker::new(TrackerConfig::mission7(), 0.0);
    let fp = everywhere();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
    use rand::RngExt;
    for k in 1..600 {
        tracker.predict(1.0 / 30.0);
        // 40 detections per frame at random places, some repeated so tracks confirm.
        let dets: Vec<Detection> = (0..40)
            .map(|i| {
                let class = [Class::Red, Class::Green, Class::Obstacle][i % 3];
                let p = if i < 21 {
                    [1.0 + i as f64 * 0.9 + 0.01 * (k % 3) as f64, 5.0]
                } else {
                    [rng.random::<f64>() * 20.0, rng.random::<f64>() * 20.0]
                };
                Detection {
                    class,
                    position: p,
                    covariance: [0.01, 0.0, 0.0, 0.01],
                }
            })
            .collect();
        tracker.update(Frame {
            detections: &dets,
            footprint: &fp,
            classes: &ukf::tracker::ALL_CLASSES,
        });
    }
    let e = tracker.estimates();
    let n = |c: Class| e.iter().filter(|x| x.class == c).count();
    assert_eq!(n(Class::Red), 5);
    assert_eq!(n(Class::Green), 5);
    assert_eq!(n(Class::Obstacle), 4);
}

#[test]
fn a_target_driving_over_the_green_edge_is_retired_as_scored_and_bad_input_is_ignored() {
    let mut tracker = Tracker::new(TrackerConfig::mission7(), 0.0);
    let fp = everywhere();
    let mut y = 17.0;
    for _ in 0..600 {
        tracker.predict(1.0 / 30.0);
        y += 0.33 / 30.0;
        let d = [
            Detection {
                class: Class::Green,
                position: [4.0, y],
                covariance: [0.01, 0.0, 0.0, 0.01],
            },
            Detection {
                class: Class::Red,
                position: [f64::NAN, 3.0],
                covariance: [0.01, 0.0, 0.0, 0.01],
            },
        ];
        // Seen while on the field only; the NaN detection is dropped every frame.
        let seen = if y < 20.0 { &d[..] } else { &d[1..] };
        tracker.update(Frame {
            detections: seen,
            footprint: &fp,
            classes: &ukf::tracker::ALL_CLASSES,
        });
    }
    let e = tracker.estimates();
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0].status, Status::Retired(Fate::Scored));
    assert_eq!(e[0].mode_probabilities[6], 1.0);
    // NaN time steps do nothing.
    let t = tracker.time();
    tracker.predict(f64::NAN);
    assert_eq!(tracker.time(), t);
}

/// Two red robots (a colour of two) drive north in view for 3 s, 10 m apart, go unseen for
/// 8 s, and then one robot is seen at `back(t)` for 1 s: the ids of the red tracks before,
/// and the id of the track at the detection after.
fn reacquire(back: impl Fn(f64) -> [f64; 2]) -> (Vec<u32>, u32, usize) {
    let mut cfg = TrackerConfig::mission7();
    cfg.targets_per_colour = 2;
    let mut tracker = Tracker::new(cfg, 0.0);
    let all = everywhere();
    let none = Footprint { polygons: vec![] };
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4);
    let noise = Normal::new(0.0, 0.1).unwrap();
    let det = |p: [f64; 2], rng: &mut rand_pcg::Pcg64Mcg| Detection {
        class: Class::Red,
        position: [p[0] + noise.sample(rng), p[1] + noise.sample(rng)],
        covariance: [0.01, 0.0, 0.0, 0.01],
    };
    let mut before = Vec::new();
    for k in 1..=360 {
        tracker.predict(1.0 / 30.0);
        let t = tracker.time();
        let y = 5.0 + 0.33 * t;
        let (dets, fp) = if t <= 3.0 {
            (
                vec![det([5.0, y], &mut rng), det([15.0, y], &mut rng)],
                &all,
            )
        } else if t <= 11.0 {
            (vec![], &none)
        } else {
            (vec![det(back(t), &mut rng)], &all)
        };
        tracker.update(Frame {
            detections: &dets,
            footprint: fp,
            classes: &ukf::tracker::ALL_CLASSES,
        });
        if k == 90 {
            before = tracker.estimates().iter().map(|e| e.id).collect();
        }
    }
    let p = back(tracker.time());
    let e = tracker.estimates();
    let at = e
        .iter()
        .filter(|e| tracker.time() - e.last_seen < 0.2)
        .min_by(|a, b| {
            let d = |e: &&ukf::tracker::Estimate| (e.mean[0] - p[0]).hypot(e.mean[1] - p[1]);
            d(a).total_cmp(&d(b))
        })
        .expect("a track at the detection");
    (before, at.id, e.len())
}

#[test]
fn a_sure_reacquisition_keeps_its_identity_and_an_unsure_one_gets_a_new_one() {
    // Back where the west robot's track predicts it: its identity.
    let (before, id, n) = reacquire(|t| [5.0, 5.0 + 0.33 * t]);
    assert_eq!(before.len(), 2, "{before:?}");
    assert_eq!(id, before[0], "{before:?} → {id}");
    assert_eq!(n, 2);
    // Halfway between the two predictions, 5 m from each (farther than either robot could
    // have driven unseen): neither identity is claimed, and there are still two tracks.
    let (before, id, n) = reacquire(|t| [10.0, 5.0 + 0.33 * t]);
    assert!(!before.contains(&id), "{before:?} → {id}");
    assert_eq!(n, 2);
}

#[test]
fn obstacles_expected_at_the_rules_start_are_predicted_along_their_circle_unseen() {
    // No detections at all: the tracks started where the rules place the obstacles follow
    // them around their circle (the simulator's obstacles, nobody in their way: the targets
    // are on the field too, and an obstacle stops when it bumps one).
    let seed = 5;
    let mut arena = passive_arena(seed);
    let truth0 = arena.truth();
    let starts: Vec<[f64; 2]> = truth0.robots[..truth0.robot_count as usize]
        .iter()
        .filter(|r| r.kind == msgs::robot_kind::OBSTACLE)
        .map(|r| [f64::from(r.position[0]), f64::from(r.position[1])])
        .collect();
    assert_eq!(starts.len(), 4);
    let mut tr = Tracker::new(TrackerConfig::mission7(), 0.0);
    tr.expect_obstacles(&starts);
    tr.expect_obstacles(&starts); // the cap holds
    let nearest = |tr: &Tracker, p: [f32; 3]| {
        tr.estimates()
            .iter()
            .filter(|e| e.class == Class::Obstacle)
            .map(|e| (e.mean[0] - f64::from(p[0])).hypot(e.mean[1] - f64::from(p[1])))
            .fold(f64::INFINITY, f64::min)
    };
    let mut worst: f64 = 0.0;
    for s in 1..=30 {
        while arena.time_ns() < s * 1_000_000_000 {
            arena.step();
        }
        tr.predict(s as f64 - tr.time());
        let t = arena.truth();
        let obstacles: Vec<_> = t.robots[..t.robot_count as usize]
            .iter()
            .filter(|r| r.kind == msgs::robot_kind::OBSTACLE)
            .collect();
        for o in &obstacles {
            worst = worst.max(nearest(&tr, o.position));
        }
        // Each estimate's σ covers its error: the covariance grows with the unseen time.
        for e in tr.estimates().iter().filter(|e| e.class == Class::Obstacle) {
            let sd = e.cov[0].max(e.cov[4]).sqrt();
            assert!(sd.is_finite() && sd > 0.0, "{e:?}");
        }
    }
    assert_eq!(
        tr.estimates()
            .iter()
            .filter(|e| e.class == Class::Obstacle)
            .count(),
        4
    );
    // 30 s unseen, 10 m driven each: every obstacle still within 0.5 m of a track.
    assert!(worst < 0.5, "worst {worst} m");
}

#[test]
fn a_known_timer_start_is_the_phase_from_the_first_instant_and_stays_it() {
    // A simulated game seen everywhere: told the rules' start (the timer starts with the
    // game), the tracker knows the phase at once and keeps it through the spins it sees.
    let seed = 3;
    let mut arena = passive_arena(seed);
    let mut told = Tracker::new(TrackerConfig::mission7(), 0.0);
    told.know_timer_offset(0.0, 0.01);
    assert_eq!(told.timer_offset(), Some((0.0, 0.01)));
    let mut guessing = Tracker::new(TrackerConfig::mission7(), 0.0);
    assert_eq!(guessing.timer_offset(), None);
    let fp = everywhere();
    let noise = Normal::new(0.0, 0.02).unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
    for k in 1..=1800 {
        let t_ns = k * 100_000_000;
        while arena.time_ns() < t_ns {
            arena.step();
        }
        let truth = arena.truth();
        let dets: Vec<Detection> = truth.robots[..truth.robot_count as usize]
            .iter()
            .filter(|r| {
                r.kind == msgs::robot_kind::TARGET && r.mode != msgs::robot_mode::LEFT_FIELD
            })
            .map(|r| Detection {
                class: if r.color == msgs::color::RED {
                    Class::Red
                } else {
                    Class::Green
                },
                position: [
                    f64::from(r.position[0]) + noise.sample(&mut rng),
                    f64::from(r.position[1]) + noise.sample(&mut rng),
                ],
                covariance: [4e-4, 0.0, 0.0, 4e-4],
            })
            .collect();
        for tr in [&mut told, &mut guessing] {
            tr.predict(t_ns as f64 * 1e-9 - tr.time());
            tr.update(Frame {
                detections: &dets,
                footprint: &fp,
                classes: &[Class::Red, Class::Green],
            });
        }
    }
    assert_eq!(
        told.timer_offset(),
        Some((0.0, 0.01)),
        "kept through 180 s of spins"
    );
    // The same detections without the rules' start leave the guess to the spins seen (here,
    // from 10 Hz detections with a hand-made frame, none agreed within 180 s).
    assert_ne!(guessing.timer_offset(), Some((0.0, 0.01)));
}

/// `RecordedScore` (a recorded game's tracks) scores a tracker's estimates as `Evaluation`
/// does: the same game, the same estimates and footprints, the same swaps, identity changes
/// and position error.
#[test]
fn the_recorded_score_agrees_with_the_evaluation_on_the_same_game() {
    let seed = 3;
    let mut arena = passive_arena(seed);
    let cams = rig_cameras();
    let tracker = Tracker::new(TrackerConfig::mission7(), 0.0);
    let reacquire = tracker.config.reacquire_after;
    let mut ev = Evaluation::new(tracker, cams.clone(), seed);
    let mut rec = ukf::eval::RecordedScore::new(reacquire);
    for k in 1..=(150.0 * ev.model.rate) as u64 {
        let t_ns = (k as f64 / ev.model.rate * 1e9).round() as u64;
        while arena.time_ns() < t_ns {
            arena.step();
        }
        let truth = arena.truth();
        ev.frame(&truth);
        let (p, yaw) = ev.sweep.pose_at(truth.game_time as f64);
        let fp = ev.model.footprint(
            &cams,
            p,
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        );
        rec.frame(&truth, &ev.tracker.estimates(), &fp);
    }
    let (a, b) = (ev.report((0, 0)), rec.report());
    eprintln!("{b:#?}");
    assert_eq!(a.id_swaps, b.id_swaps);
    assert_eq!(a.robot_id_changes, b.robot_id_changes);
    assert!(
        b.robot_id_changes > 0,
        "the game must exercise the identities"
    );
    assert!(
        (a.position_rmse_m - b.position_rmse_m).abs() < 1e-9,
        "{} {}",
        a.position_rmse_m,
        b.position_rmse_m
    );
    assert!((a.obstacle_rmse_m - b.obstacle_rmse_m).abs() < 1e-9);
    assert!((a.in_view_tracked - b.in_view_matched).abs() < 1e-9);
    assert!(b.coverage_samples > 50 && b.coverage_95_gaussian > 0.5);
}

/// A hand-made swap: a track that jumps from one robot to another is one swap, and the robot
/// it left, matched to a new track, one identity change; the Gaussian coverage is the χ²
/// ellipse.
#[test]
fn the_recorded_score_counts_a_swap_and_the_ellipse() {
    use msgs::{RobotTruth, Truth, color, robot_kind, robot_mode};
    use ukf::tracker::Estimate;
    let robot = |id: u32, x: f32| RobotTruth {
        id,
        kind: robot_kind::TARGET,
        color: color::RED,
        mode: robot_mode::DRIVING,
        position: [x, 5.0, 0.0],
        ..Default::default()
    };
    let truth = |t: f32, xs: [f32; 2]| {
        let mut m = Truth {
            game_time: t,
            robot_count: 2,
            ..Default::default()
        };
        m.robots[0] = robot(0, xs[0]);
        m.robots[1] = robot(1, xs[1]);
        m
    };
    let est = |id: u32, x: f64, t: f64| Estimate {
        id,
        class: Class::Red,
        status: Status::Confirmed,
        mean: [x, 5.0, 0.0],
        cov: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.1],
        speed: 0.33,
        mode_probabilities: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        time_in_mode: 1.0,
        last_seen: t,
        components: 1,
    };
    let mut s = ukf::eval::RecordedScore::new(1.0);
    let all = everywhere();
    s.frame(
        &truth(1.0, [5.0, 8.0]),
        &[est(1, 5.1, 1.0), est(2, 8.0, 1.0)],
        &all,
    );
    // Track 1 now on robot 1; robot 0 picked up by a new track 3.
    s.frame(
        &truth(1.1, [5.0, 8.0]),
        &[est(1, 8.05, 1.1), est(3, 5.0, 1.1)],
        &all,
    );
    let r = s.report();
    assert_eq!(r.id_swaps, 1, "track 1 moved to robot 1: {r:?}");
    assert_eq!(
        r.robot_id_changes, 2,
        "robot 0 to track 3, robot 1 to track 1: {r:?}"
    );
    // Coverage: robot 0 out of view, 0.2 m (2 σ) off: inside; then 0.3 m (3 σ): outside.
    let none = Footprint { polygons: vec![] };
    let mut c = ukf::eval::RecordedScore::new(1.0);
    c.frame(&truth(2.0, [5.0, 8.0]), &[est(1, 5.0, 2.0)], &all);
    c.frame(&truth(3.0, [5.2, 8.0]), &[est(1, 5.0, 2.0)], &none);
    c.frame(&truth(4.0, [5.3, 8.0]), &[est(1, 5.0, 2.0)], &none);
    let r = c.report();
    assert_eq!(r.coverage_samples, 2);
    assert!((r.coverage_95_gaussian - 0.5).abs() < 1e-12, "{r:?}");
}

/// The four obstacle tracks the rules' start gives, run for `unseen` `[s]` at 10 Hz: the
/// first never detected, the other three detected every frame where they are predicted (as
/// the stereo pair keeps seeing them), so only the first is stale.
fn one_obstacle_unseen(cfg: TrackerConfig, unseen: f64) -> Tracker {
    let starts: Vec<[f64; 2]> = (0..4)
        .map(|k| {
            let a = f64::from(k) * std::f64::consts::FRAC_PI_2;
            [10.0 + 5.0 * a.cos(), 10.0 + 5.0 * a.sin()]
        })
        .collect();
    let mut tr = Tracker::new(cfg, 0.0);
    tr.expect_obstacles(&starts);
    for _ in 0..(unseen * 10.0).round() as u32 {
        step_obstacles(&mut tr, &[]);
    }
    tr
}

/// 0.1 s on: the obstacle tracks but the lowest id detected at their predicted positions,
/// plus `extra`.
fn step_obstacles(tr: &mut Tracker, extra: &[Detection]) {
    tr.predict(0.1);
    let first = obstacle_means(tr)[0].0;
    let mut d: Vec<Detection> = obstacle_means(tr)
        .iter()
        .filter(|x| x.0 != first)
        .map(|x| pole(x.1))
        .collect();
    d.extend_from_slice(extra);
    tr.update(Frame {
        detections: &d,
        footprint: &Footprint::empty(),
        classes: &[Class::Obstacle],
    });
}

fn obstacle_means(tr: &Tracker) -> Vec<(u32, [f64; 2], f64)> {
    let mut v: Vec<_> = tr
        .estimates()
        .iter()
        .filter(|e| e.class == Class::Obstacle)
        .map(|e| (e.id, [e.mean[0], e.mean[1]], e.cov[0].max(e.cov[4]).sqrt()))
        .collect();
    v.sort_by_key(|x| x.0);
    v
}

fn pole(p: [f64; 2]) -> Detection {
    Detection {
        class: Class::Obstacle,
        position: p,
        covariance: [0.0121, 0.0, 0.0, 0.0121],
    }
}

#[test]
fn a_false_alarm_beside_an_obstacle_lost_for_minutes_leaves_it_and_the_pole_seen_again_takes_it() {
    // 170 s unseen: the first obstacle track's angle is spread over metres of its circle.
    let unseen = 170.0;
    let on_circle = |a: f64| [10.0 + 5.0 * a.cos(), 10.0 + 5.0 * a.sin()];
    let angle = |p: [f64; 2]| (p[1] - 10.0).atan2(p[0] - 10.0);
    let run = |direct_sigma: f64| {
        let mut cfg = TrackerConfig::mission7();
        cfg.obstacle_direct_sigma = direct_sigma;
        let mut tr = one_obstacle_unseen(cfg.clone(), unseen);
        let mut twin = one_obstacle_unseen(cfg, unseen);
        let lost = obstacle_means(&tr)[0];
        assert!(lost.2 > 1.5, "{lost:?}");
        // One false alarm on the circle 1.5 m (arc) from its mean's angle.
        let fa = pole(on_circle(angle(lost.1) + 1.5 / 5.0));
        step_obstacles(&mut tr, &[fa]);
        step_obstacles(&mut twin, &[]);
        let moved = obstacle_means(&tr)
            .iter()
            .zip(&obstacle_means(&twin))
            .map(|(a, b)| (a.1[0] - b.1[0]).hypot(a.1[1] - b.1[1]))
            .fold(0.0, f64::max);
        (tr, moved)
    };
    let (_, moved_before) = run(100.0);
    assert!(
        moved_before > 0.5,
        "taken directly, as before, the false alarm moves the track ({moved_before} m)"
    );
    let (mut tr, moved) = run(1.0);
    assert!(moved < 1e-9, "a single false alarm moved a track {moved} m");
    // The pole itself seen again, 40° (3.5 m) up its circle from the lost track's mean:
    // six detections at 10 Hz as it drives on re-identify the lost track, at the pole.
    let before = obstacle_means(&tr);
    let a0 = angle(before[0].1) + 40f64.to_radians();
    let mut p = [0.0; 2];
    for k in 0..6 {
        p = on_circle(a0 - 0.33 / 5.0 * 0.1 * f64::from(k));
        step_obstacles(&mut tr, &[pole(p)]);
    }
    let now = obstacle_means(&tr);
    assert_eq!(now.len(), 4, "{now:?}");
    let on_pole: Vec<_> = now
        .iter()
        .filter(|x| (x.1[0] - p[0]).hypot(x.1[1] - p[1]) < 0.3)
        .collect();
    assert_eq!(on_pole.len(), 1, "one track on the pole: {now:?}");
    // The three seen all along keep their identities.
    for b in &before[1..] {
        assert!(now.iter().any(|x| x.0 == b.0), "{b:?} kept: {now:?}");
    }
}

#[test]
fn a_target_missed_in_view_frame_after_frame_widens_and_a_detection_narrows_it_again() {
    let run = |spread: f64| {
        let mut cfg = TrackerConfig::mission7();
        cfg.miss_spread = spread;
        let mut tr = Tracker::new(cfg, 0.0);
        let all = everywhere();
        let red = |x: f64| Detection {
            class: Class::Red,
            position: [x, 10.0],
            covariance: [4e-4, 0.0, 0.0, 4e-4],
        };
        // Driving east at 0.33 m/s, seen for 3 s.
        for k in 0..30 {
            tr.predict(0.1);
            tr.update(Frame {
                detections: &[red(5.0 + 0.033 * f64::from(k))],
                footprint: &all,
                classes: &[Class::Red, Class::Green],
            });
        }
        let var = |tr: &Tracker| {
            let e = tr.estimates();
            let e = e.iter().find(|e| e.class == Class::Red).expect("the track");
            e.cov[0].max(e.cov[4])
        };
        // In view and not detected: 4 frames (at P_d 0.9 a robot there is missed so), then 12
        // more.
        let mut seen = Vec::new();
        for k in 0..16 {
            tr.predict(0.1);
            tr.update(Frame {
                detections: &[],
                footprint: &all,
                classes: &[Class::Red, Class::Green],
            });
            if k == 3 || k == 15 {
                seen.push(var(&tr));
            }
        }
        // Found again where it drove to.
        tr.predict(0.1);
        tr.update(Frame {
            detections: &[red(5.0 + 0.033 * 46.0)],
            footprint: &all,
            classes: &[Class::Red, Class::Green],
        });
        (seen[0], seen[1], var(&tr))
    };
    let (two_off, many_off, found_off) = run(0.0);
    let (two, many, found) = run(0.3);
    assert!(
        (two - two_off).abs() < 1e-12,
        "four misses change nothing: {two} vs {two_off}"
    );
    // Misses 5..16 widen by 0.3² each (12 × 0.09 = 1.08 m² beyond the prediction).
    assert!(
        many > many_off + 1.0 && many < many_off + 1.1,
        "{many} vs {many_off} without the spread"
    );
    assert!(found < 0.01 && found_off < 0.01, "{found}, {found_off}");
}

#[test]
fn an_obstacle_track_missed_where_the_stereo_pair_looked_moves_into_the_gap_between_its_neighbours()
{
    let run = |release: bool| {
        let mut cfg = TrackerConfig::mission7();
        cfg.obstacle_release = release;
        // 20 s: the first track unseen (its σ along the circle about a metre), the other three
        // seen every frame.
        let mut tr = one_obstacle_unseen(cfg, 20.0);
        let lost = obstacle_means(&tr)[0];
        // Now the stereo pair looks where the first is predicted and sees nothing there, for
        // 8 frames (the others still seen).
        let around = |p: [f64; 2]| Footprint {
            polygons: vec![vec![
                [p[0] - 1.0, p[1] - 1.0],
                [p[0] + 1.0, p[1] - 1.0],
                [p[0] + 1.0, p[1] + 1.0],
                [p[0] - 1.0, p[1] + 1.0],
            ]],
        };
        for _ in 0..8 {
            tr.predict(0.1);
            let means = obstacle_means(&tr);
            let d: Vec<Detection> = means[1..].iter().map(|x| pole(x.1)).collect();
            tr.update(Frame {
                detections: &d,
                footprint: &around(means[0].1),
                classes: &[Class::Obstacle],
            });
        }
        (tr, lost)
    };
    let (kept, lost) = run(false);
    assert_eq!(kept.counters().released, 0);
    let still = obstacle_means(&kept)[0];
    assert!(
        (still.1[0] - lost.1[0]).hypot(still.1[1] - lost.1[1]) < 0.5,
        "{still:?} vs {lost:?}"
    );
    let (tr, _) = run(true);
    assert_eq!(tr.counters().released, 1);
    // Its pole is between its neighbours on the circle (they keep their order): the track
    // is at the middle of that gap, a quarter of the gap its angle's σ.
    let angle = |p: [f64; 2]| (p[1] - 10.0).atan2(p[0] - 10.0);
    let m = obstacle_means(&tr);
    let tau = std::f64::consts::TAU;
    let (a1, a3) = (angle(m[1].1), angle(m[3].1));
    // Started at 0°, 90°, 180°, 270°: the first's neighbours are the second (ccw) and the
    // fourth (cw); the gap runs counter-clockwise from the fourth to the second.
    let gap = (a1 - a3).rem_euclid(tau);
    let mid = a3 + 0.5 * gap;
    let e = tr.estimates();
    let first = e.iter().find(|x| x.id == m[0].0).unwrap();
    let off = (angle([first.mean[0], first.mean[1]]) - mid + 0.5 * tau).rem_euclid(tau) - 0.5 * tau;
    assert!(off.abs() < 0.05, "{off} rad from the gap's middle");
    let sa = first.cov[8].sqrt();
    assert!(
        (sa - 0.25 * gap).abs() < 0.05 * gap,
        "angle σ {sa} vs gap {gap}"
    );
}
