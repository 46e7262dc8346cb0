//! The 2017 rules the simulator enforces and measures: the drone launches from a corner
//! square, every drone–target contact is a top touch, a block or a counted violation, and the
//! clearance to the obstacles matches the box-to-cylinder closed form.

use arena_sim::layout::Start;
use arena_sim::world::{DRONE_HALF_EXTENTS, POLE_RADIUS, ROBOT_RADIUS, ROBOT_TOP};
use arena_sim::{Arena, ArenaConfig, Pose2};
use msgs::event_kind;

fn target(x: f64, y: f64, heading: f64) -> Start {
    Start {
        pose: Pose2 { x, y, heading },
        color: msgs::color::RED,
        pole_height: 0.0,
    }
}

/// One target at (10, 10) heading `heading`, the drone placed at `drone` (resting, motors
/// off); the events of the next 0.5 s.
fn contact(heading: f64, drone: [f64; 3]) -> (Vec<u32>, arena_sim::world::Score) {
    let mut a = Arena::with_starts(
        ArenaConfig::mission7(3),
        &[target(10.0, 10.0, heading)],
        &[],
    );
    a.place_drone(drone);
    let mut kinds = Vec::new();
    for _ in 0..100 {
        kinds.extend(a.step().events.iter().map(|e| e.kind));
    }
    (kinds, a.score())
}

#[test]
fn the_drone_starts_on_the_south_west_corner_square() {
    let a = Arena::new(ArenaConfig::mission7(1));
    let p = a.drone_truth().unwrap().position;
    assert!(
        (p[0] - 0.5).abs() < 1e-4 && (p[1] - 0.5).abs() < 1e-4,
        "{p:?}"
    );
    let mut cfg = ArenaConfig::mission7(1);
    cfg.drone_start = [19.5, 19.5];
    let p = Arena::new(cfg).drone_truth().unwrap().position;
    assert!(
        (p[0] - 19.5).abs() < 1e-4 && (p[1] - 19.5).abs() < 1e-4,
        "{p:?}"
    );
}

#[test]
fn a_contact_from_the_side_or_the_rear_is_a_violation_and_from_the_front_a_block() {
    let hz = f64::from(DRONE_HALF_EXTENTS[2]);
    // The robot's sphere (centre 7 cm below the floor) is widest within the box's height at
    // the floor: sqrt(0.17² − 0.07²) = 0.155 m; the box's half side is 0.35 m.
    let r = f64::from(ROBOT_RADIUS);
    let reach = (r * r - 0.07f64.powi(2)).sqrt() + f64::from(DRONE_HALF_EXTENTS[0]);
    // Side: the box's face 1 cm into the robot's left flank, the robot heading 20° away from
    // it (exactly abeam is the bumper's edge).
    let (k, s) = contact(-20f64.to_radians(), [10.0, 10.0 + reach - 0.01, hz]);
    assert!(k.contains(&event_kind::VIOLATION), "{k:?}");
    assert_eq!((s.violations, s.blocks, s.top_touches), (1, 0, 0));
    // Rear: behind it (it drives away; the first contact counts).
    let (k, s) = contact(0.0, [10.0 - reach + 0.01, 10.0, hz]);
    assert!(k.contains(&event_kind::VIOLATION), "{k:?}");
    assert_eq!((s.violations, s.blocks), (1, 0));
    // Front: in its path, a block (its bumper), no violation.
    let (k, s) = contact(0.0, [10.0 + reach + 0.05, 10.0, hz]);
    assert!(k.contains(&event_kind::BUMPER), "{k:?}");
    assert_eq!((s.violations, s.blocks), (0, 1));
    // Above: resting on its plate, a top touch, no violation.
    let (_, s) = contact(0.0, [10.0, 10.0, f64::from(ROBOT_TOP) + hz + 0.005]);
    assert_eq!((s.violations, s.top_touches), (0, 1));
}

#[test]
fn the_obstacle_clearance_is_the_box_to_cylinder_distance() {
    let obstacle = Start {
        pose: Pose2 {
            x: 10.0,
            y: 10.0,
            heading: 0.0,
        },
        color: msgs::color::UNKNOWN,
        pole_height: 1.5,
    };
    let mut a = Arena::with_starts(ArenaConfig::mission7(4), &[], &[obstacle]);
    let hx = f64::from(DRONE_HALF_EXTENTS[0]);
    let hz = f64::from(DRONE_HALF_EXTENTS[2]);
    let o = a.robot_pose(0).unwrap();
    // Level with the body: 2 m from its axis, the box's face 2 - 0.35 m away; the body's
    // 0.17 m radius is the nearer surface.
    a.place_drone([o.x + 2.0, o.y, 1.0]);
    let c = a.obstacle_clearance().unwrap();
    let expect = 2.0 - hx - f64::from(POLE_RADIUS);
    assert!((c - expect).abs() < 1e-4, "{c} vs {expect}");
    // Above the pole's top by 0.4 m, straight over it: the vertical gap.
    a.place_drone([o.x, o.y, 1.5 + 0.4 + hz]);
    let c = a.obstacle_clearance().unwrap();
    assert!((c - 0.4).abs() < 1e-4, "{c}");
    // Standing on the floor 2 m away: the body (up to its plate) is nearer than the pole.
    a.place_drone([o.x + 2.0, o.y, hz]);
    let c = a.obstacle_clearance().unwrap();
    let expect = 2.0 - hx - f64::from(ROBOT_RADIUS);
    assert!((c - expect).abs() < 1e-4, "{c} vs {expect}");
    a.step();
    assert!(a.min_obstacle_clearance() <= expect + 1e-3);
}

#[test]
fn with_the_drone_on_its_corner_pad_a_passive_game_has_no_drone_interactions() {
    // IARC 2017: the drone waits on its corner square; no robot reaches it (at the centre,
    // 8 robots a game reversed into it). Three full games.
    for seed in 1..=3 {
        let mut a = Arena::new(ArenaConfig::mission7(seed));
        for _ in 0..(600 * 200) {
            a.step();
        }
        let s = a.score();
        assert_eq!(
            (s.top_touches, s.blocks, s.violations, s.crashes),
            (0, 0, 0, 0),
            "seed {seed}: {s:?}"
        );
    }
}
