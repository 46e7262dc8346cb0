//! The rapier arena: robots move by their firmware, push and bump each other, leave the field
//! and score; a seeded game is bit-for-bit reproducible.

use arena_sim::layout::Start;
use arena_sim::{Arena, ArenaConfig, Pose2};
use msgs::{event_kind, robot_mode};
use std::f64::consts::{FRAC_PI_2, PI};

fn target(x: f64, y: f64, heading: f64) -> Start {
    Start {
        pose: Pose2 { x, y, heading },
        color: msgs::color::RED,
        pole_height: 0.0,
    }
}

fn cfg() -> ArenaConfig {
    ArenaConfig {
        drone: false,
        ..ArenaConfig::mission7(1)
    }
}

/// The same targets with every robot kept in the rapier world (`engage_all`).
fn reference(targets: &[Start]) -> Arena {
    Arena::with_starts(
        ArenaConfig {
            engage_all: true,
            ..cfg()
        },
        targets,
        &[],
    )
}

fn run(arena: &mut Arena, seconds: f64) -> Vec<msgs::GameEvent> {
    let ticks = (seconds * 200.0) as usize;
    (0..ticks).flat_map(|_| arena.step().events).collect()
}

#[test]
fn each_edge_removes_and_only_green_scores_once() {
    // North (green, y = 20), south (red), east, west: 0.5 m inside, facing out.
    let starts = [
        target(10.0, 19.5, FRAC_PI_2),
        target(10.0, 0.5, -FRAC_PI_2),
        target(19.5, 10.0, 0.0),
        target(0.5, 10.0, PI),
    ];
    let mut a = Arena::with_starts(cfg(), &starts, &[]);
    let events = run(&mut a, 4.0);
    let scored: Vec<u32> = events
        .iter()
        .filter(|e| e.kind == event_kind::SCORED)
        .map(|e| e.robot_id)
        .collect();
    let lost: Vec<u32> = events
        .iter()
        .filter(|e| e.kind == event_kind::LOST)
        .map(|e| e.robot_id)
        .collect();
    assert_eq!(scored, vec![0]);
    let mut lost_sorted = lost.clone();
    lost_sorted.sort();
    assert_eq!(lost_sorted, vec![1, 2, 3]);
    // Removed once fully off: (0.5 + 0.17) m at 0.33 m/s ≈ 2.03 s.
    let t = events
        .iter()
        .find(|e| e.kind == event_kind::SCORED)
        .unwrap()
        .stamp_ns as f64
        * 1e-9;
    assert!((t - 0.67 / 0.33).abs() < 0.05, "left at {t} s");
    let s = a.score();
    assert_eq!((s.over_green, s.lost), (1, 3));
    assert_eq!(a.targets_remaining(), 0);
    assert_eq!(a.robot_mode(0), Some(robot_mode::LEFT_FIELD));
    run(&mut a, 30.0);
    assert_eq!(a.score().over_green, 1, "scores once");
    let truth = a.truth();
    assert_eq!(truth.robots[0].mode, robot_mode::LEFT_FIELD);
    assert!(truth.robots[0].position[1] > 20.17);
}

#[test]
fn head_on_targets_both_bump_and_turn_around() {
    let mut a = Arena::with_starts(cfg(), &[target(5.0, 10.0, 0.0), target(6.0, 10.0, PI)], &[]);
    let events = run(&mut a, 1.5);
    let bumped: Vec<u32> = events
        .iter()
        .filter(|e| e.kind == event_kind::BUMPER)
        .map(|e| e.robot_id)
        .collect();
    assert!(bumped.contains(&0) && bumped.contains(&1), "{bumped:?}");
    // They met after (1 − 0.34) / 0.66 ≈ 1.0 s.
    let t = events[0].stamp_ns as f64 * 1e-9;
    assert!((t - 0.66 / 0.66).abs() < 0.05, "met at {t} s");
    assert_eq!(a.robot_mode(0), Some(robot_mode::SPIN_BUMP));
    run(&mut a, 3.0);
    // After the 180° spin each drives back the way it came.
    let (p0, p1) = (a.robot_pose(0).unwrap(), a.robot_pose(1).unwrap());
    assert!(p0.x < 5.4 && p1.x > 5.6, "{p0:?} {p1:?}");
    assert!(
        (p0.heading.rem_euclid(2.0 * PI) - PI).abs() < 0.06,
        "heading {}",
        p0.heading
    );
}

#[test]
fn a_follower_at_equal_speed_never_presses_a_bumper() {
    let mut a = Arena::with_starts(
        cfg(),
        &[target(5.0, 10.0, 0.0), target(5.5, 10.0, 0.0)],
        &[],
    );
    // Same heading, same speed: they never touch.
    let events = run(&mut a, 4.0);
    assert!(
        events.iter().all(|e| e.kind != event_kind::BUMPER),
        "{events:?}"
    );
}

#[test]
fn obstacle_stops_while_a_robot_blocks_its_front() {
    // Obstacle at the bottom of its circle heading west (clockwise about (10,10) at (10,5)),
    // a target 0.4 m ahead of it facing it.
    let obstacle = Start {
        pose: Pose2 {
            x: 10.0,
            y: 5.0,
            heading: PI,
        },
        color: msgs::color::UNKNOWN,
        pole_height: 1.5,
    };
    let mut a = Arena::with_starts(cfg(), &[target(9.55, 5.0, 0.0)], &[obstacle]);
    let mut stopped = 0;
    for _ in 0..200 {
        a.step();
        if a.robot_mode(1) == Some(robot_mode::STOPPED) {
            stopped += 1;
        }
    }
    assert!(
        stopped > 0,
        "the obstacle must stop while its front bumper is pressed"
    );
}

fn truth_bits(seed: u64, seconds: f64) -> Vec<u8> {
    let mut a = Arena::new(ArenaConfig::mission7(seed));
    let mut out = Vec::new();
    for k in 0..(seconds * 200.0) as usize {
        a.step();
        if k % 4 == 0 {
            out.extend_from_slice(bytemuck::bytes_of(&a.truth()));
        }
    }
    out
}

#[test]
fn same_seed_same_truth_bits_even_under_load_different_seed_differs() {
    let a = truth_bits(3, 90.0);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s = stop.clone();
    let burner = std::thread::spawn(move || {
        let mut x = 1u64;
        while !s.load(std::sync::atomic::Ordering::Relaxed) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    });
    let b = truth_bits(3, 90.0);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    burner.join().unwrap();
    assert!(a == b, "same seed must give identical truth bytes");
    assert!(
        truth_bits(4, 90.0) != a,
        "different seeds give different games"
    );
}

#[test]
fn standard_game_moves_every_robot() {
    let mut a = Arena::new(ArenaConfig::mission7(1));
    let before: Vec<Pose2> = (0..14).map(|i| a.robot_pose(i).unwrap()).collect();
    run(&mut a, 10.0);
    for (i, b) in before.iter().enumerate() {
        if let Some(p) = a.robot_pose(i as u32) {
            assert!((p.x - b.x).hypot(p.y - b.y) > 1.0, "robot {i} barely moved");
        }
    }
    let t = a.truth();
    assert_eq!(t.robot_count, 14);
    assert_eq!(t.robots[10].kind, msgs::robot_kind::OBSTACLE);
    assert!((1.0..=2.0).contains(&t.robots[12].pole_height));
}

#[test]
fn in_the_physics_world_obstacles_keep_their_circle_and_targets_their_spins() {
    // Obstacles alone (no targets to meet): 10 minutes on the 5 m circle at 0.33 m/s.
    let mut rng = arena_sim::robot_rng(1, 99);
    let obstacles = arena_sim::layout::obstacles((10.0, 10.0), 5.0, 4, &mut rng);
    let mut a = Arena::with_starts(cfg(), &[], &obstacles);
    let start: Vec<Pose2> = (0..4).map(|i| a.robot_pose(i).unwrap()).collect();
    let mut path = [0.0f64; 4];
    let mut last = start.clone();
    for _ in 0..120_000 {
        a.step();
        for (i, l) in last.iter_mut().enumerate() {
            let p = a.robot_pose(i as u32).unwrap();
            let r = (p.x - 10.0).hypot(p.y - 10.0);
            assert!(
                (r - 5.0).abs() <= 0.1,
                "obstacle {i} off its circle: r = {r}"
            );
            path[i] += (p.x - l.x).hypot(p.y - l.y);
            *l = p;
        }
    }
    for d in path {
        assert!((d / 600.0 - 0.33).abs() < 0.005, "speed {}", d / 600.0);
    }
    // A lone target in the world: cruise 330 mm/s and a 180° ± 2° reversal at 20 s.
    let mut b = Arena::with_starts(cfg(), &[target(10.0, 10.0, 0.0)], &[]);
    for _ in 0..(4.9 * 200.0) as usize {
        b.step();
    }
    let p = b.robot_pose(0).unwrap();
    assert!(
        ((p.x - 10.0).hypot(p.y - 10.0) / 4.9 - 0.330).abs() < 0.005,
        "cruise in the world"
    );
    while b.time_ns() < 20_000_000_000 {
        b.step();
    }
    let before = b.robot_pose(0).unwrap().heading;
    for _ in 0..(2.6 * 200.0) as usize {
        b.step();
    }
    let turned = (b.robot_pose(0).unwrap().heading - before + PI).rem_euclid(2.0 * PI) - PI;
    assert!(
        (turned.abs().to_degrees() - 180.0).abs() <= 2.0,
        "reversal turned {}°",
        turned.to_degrees()
    );
}

fn wrap_angle(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

#[test]
fn a_robot_outside_the_physics_world_moves_as_the_solver_would_move_it() {
    // One target for 45 s (five noise segments, two reversals): once with the engagement
    // scheme (alone, it never joins the world) and once with every robot always in the world
    // (rapier integrates its wheel velocities). The two must agree.
    let start = [target(4.0, 4.0, 0.6)];
    let mut free = Arena::with_starts(cfg(), &start, &[]);
    let mut reference = reference(&start);
    let (mut worst_pos, mut worst_heading) = (0.0f64, 0.0f64);
    for _ in 0..(45 * 200) {
        free.step();
        reference.step();
        assert_eq!(free.robot_engaged(0), Some(false));
        assert_eq!(reference.robot_engaged(0), Some(true));
        let (p, q) = (
            free.robot_pose(0).unwrap(),
            reference.robot_pose(0).unwrap(),
        );
        worst_pos = worst_pos.max((p.x - q.x).hypot(p.y - q.y));
        worst_heading = worst_heading.max(wrap_angle(p.heading - q.heading).abs());
    }
    // The solver's explicit step and the exact arc differ by O(v ω dt²) a tick, and rapier
    // rounds in f32 at ~10 m: millimetres over 45 s, against a path of 10 m.
    assert!(worst_pos < 3e-3, "position differs by {worst_pos} m");
    assert!(
        worst_heading < 1e-3,
        "heading differs by {worst_heading} rad"
    );
    let moved = free.robot_pose(0).unwrap();
    assert!((moved.x - 4.0).hypot(moved.y - 4.0) > 1.0, "{moved:?}");
}

#[test]
fn robots_join_the_physics_world_before_they_touch_and_leave_it_once_clear() {
    // Head-on from 2 m apart: clear at first, in the world when they bump, clear again after
    // they have spun round and driven apart.
    let mut a = Arena::with_starts(cfg(), &[target(4.5, 10.0, 0.0), target(6.5, 10.0, PI)], &[]);
    assert!(run(&mut a, 0.5).is_empty());
    assert_eq!(a.robot_engaged(0), Some(false));
    assert_eq!(a.robot_engaged(1), Some(false));
    let mut bump_seen = false;
    for _ in 0..(3 * 200) {
        let out = a.step();
        if out.events.iter().any(|e| e.kind == event_kind::BUMPER) {
            bump_seen = true;
            assert_eq!(a.robot_engaged(0), Some(true));
            assert_eq!(a.robot_engaged(1), Some(true));
        }
    }
    assert!(bump_seen, "the head-on pair must bump");
    // The gap at the bump is the solver's: no overlap beyond its allowed error.
    run(&mut a, 5.0);
    let (p0, p1) = (a.robot_pose(0).unwrap(), a.robot_pose(1).unwrap());
    assert!((p0.x - p1.x).abs() > 1.0, "{p0:?} {p1:?}");
    assert_eq!(a.robot_engaged(0), Some(false));
    assert_eq!(a.robot_engaged(1), Some(false));
}

#[test]
fn engagement_does_not_change_the_contact_physics() {
    // The same head-on meeting, once with engagement and once with both always in the world:
    // bump times equal to the tick and poses after the spins within millimetres.
    let starts = [target(4.5, 10.0, 0.0), target(6.5, 10.0, PI)];
    let mut a = Arena::with_starts(cfg(), &starts, &[]);
    let mut b = reference(&starts);
    let bumps = |arena: &mut Arena| -> Vec<(u64, u32)> {
        run(arena, 4.9)
            .iter()
            .filter(|e| e.kind == event_kind::BUMPER)
            .map(|e| (e.stamp_ns, e.robot_id))
            .collect()
    };
    let (ea, eb) = (bumps(&mut a), bumps(&mut b));
    assert!(!ea.is_empty());
    assert_eq!(ea, eb);
    for id in 0..2 {
        let (p, q) = (a.robot_pose(id).unwrap(), b.robot_pose(id).unwrap());
        assert!((p.x - q.x).hypot(p.y - q.y) < 3e-3, "{p:?} vs {q:?}");
    }
}

#[test]
fn no_target_stays_jammed_in_place() {
    // Seed 8 once wedged a target between another target and an obstacle for 330 s: with
    // frictionless shells its bump spins alternated between the two and nothing moved. No
    // target may stand within 2 cm of one spot for a minute in these games.
    for seed in 1..=10u64 {
        let mut a = Arena::new(ArenaConfig {
            drone: false,
            ..ArenaConfig::mission7(seed)
        });
        let mut anchor: Vec<Option<(f64, f64, u64)>> = vec![None; 10];
        for k in 0..(600 * 200u64) {
            a.step();
            if k % 20 != 0 {
                continue;
            }
            for id in 0..10u32 {
                let Some(p) = a.robot_pose(id) else { continue };
                let slot = &mut anchor[id as usize];
                match slot {
                    Some((x, y, since)) if (p.x - *x).hypot(p.y - *y) < 0.02 => {
                        let held = (k - *since) as f64 / 200.0;
                        assert!(
                            held < 60.0,
                            "seed {seed}: target {id} jammed at {p:?} for {held} s"
                        );
                    }
                    _ => *slot = Some((p.x, p.y, k)),
                }
            }
        }
    }
}
