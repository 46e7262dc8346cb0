//! The mission's state machine driven directly (no simulator): the preflight order PX4 needs,
//! refusals, link loss, a top touch sensed by the rangefinder, and the landing at the end.

use mission::{Field, Mission, MissionConfig};
use msgs::{
    Header, Range, RobotTrack, Tracks, VehicleCommandAck, VehicleLocalPosition, VehicleStatus,
    action, command_result, flight_mode, link_state, maneuver_kind, robot_kind, robot_mode,
    vehicle_command,
};

const MS: u64 = 1_000_000;

fn status(armed: bool, mode: u8, link: u8) -> VehicleStatus {
    VehicleStatus {
        armed: armed as u8,
        mode,
        link,
        ..Default::default()
    }
}

fn local(t: u64, p: [f32; 3]) -> VehicleLocalPosition {
    VehicleLocalPosition {
        header: Header {
            stamp_ns: t,
            ..Default::default()
        },
        position: p,
        orientation: [0.0, 0.0, 0.0, 1.0],
        ..Default::default()
    }
}

/// A rangefinder reading of `distance` `[m]` at `t` `[ns]`.
fn range(t: u64, distance: f32) -> Range {
    Range {
        header: Header {
            stamp_ns: t,
            ..Default::default()
        },
        distance,
        ..Default::default()
    }
}

fn ack(id: u32, command: u16, result: u8) -> VehicleCommandAck {
    VehicleCommandAck {
        command,
        result,
        request_id: id,
        ..Default::default()
    }
}

fn field() -> Field {
    Field {
        size: 20.0,
        game_length: 600.0,
        obstacle_circle_radius: 5.0,
    }
}

/// A mission armed, in OFFBOARD and climbing at t = 2 s; the ARM and OFFBOARD requests.
fn airborne() -> Mission {
    let mut m = Mission::new(MissionConfig::default(), field());
    m.on_status(&status(false, flight_mode::HOLD, link_state::CONNECTED));
    m.on_local(&local(0, [0.5, 0.5, 0.15]));
    assert!(
        m.tick(0).command.is_none(),
        "no command before the setpoint stream"
    );
    let o = m.tick(20 * MS);
    assert!(o.command.is_none(), "no command before the setpoint stream");
    assert_eq!(
        o.decision.unwrap().action,
        action::GOTO,
        "the pad streamed as a goal"
    );
    let arm = m.tick(600 * MS).command.expect("ARM after 0.5 s of stream");
    assert_eq!(arm.command, vehicle_command::ARM);
    let off = m
        .on_ack(
            &ack(
                arm.request_id,
                vehicle_command::ARM,
                command_result::ACCEPTED,
            ),
            700 * MS,
        )
        .expect("OFFBOARD after ARM");
    assert_eq!(off.command, vehicle_command::SET_MODE_OFFBOARD);
    assert!(
        m.on_ack(
            &ack(off.request_id, off.command, command_result::ACCEPTED),
            800 * MS
        )
        .is_none()
    );
    m.on_status(&status(true, flight_mode::OFFBOARD, link_state::CONNECTED));
    m
}

#[test]
fn preflight_streams_then_arms_then_switches_to_offboard_then_climbs() {
    let mut m = airborne();
    let d = m.tick(900 * MS).decision.expect("a climb goal");
    let cruise = 0.15 + MissionConfig::default().cruise_height;
    assert!(
        (f64::from(d.goal_position[2]) - cruise).abs() < 1e-5,
        "{d:?}"
    );
    assert_eq!(m.report().phase, "takeoff");
}

#[test]
fn a_refused_arm_is_retried_and_five_refusals_stop_the_mission() {
    let mut m = Mission::new(MissionConfig::default(), field());
    m.on_status(&status(false, flight_mode::HOLD, link_state::CONNECTED));
    m.on_local(&local(0, [0.5, 0.5, 0.15]));
    m.tick(0);
    let mut cmd = m.tick(600 * MS).command.unwrap();
    let mut t = 600 * MS;
    for _ in 0..5 {
        assert_eq!(cmd.command, vehicle_command::ARM);
        m.on_ack(&ack(cmd.request_id, cmd.command, command_result::DENIED), t);
        t += 1_100 * MS;
        match m.tick(t).command {
            Some(c) => cmd = c,
            None => break,
        }
    }
    assert!(
        m.report()
            .aborted
            .as_deref()
            .unwrap_or("")
            .contains("ARM failed 5 times"),
        "{:?}",
        m.report()
    );
    assert!(!m.active());
}

#[test]
fn a_lost_link_stops_commanding() {
    let mut m = airborne();
    m.tick(900 * MS);
    m.on_status(&status(true, flight_mode::OFFBOARD, link_state::LOST));
    let o = m.tick(1_000 * MS);
    assert!(o.decision.is_none() && o.command.is_none());
    assert!(m.report().aborted.as_deref().unwrap().contains("link lost"));
}

/// A `tracks` message at `t` holding `track` alone, the timer phase at 2 s.
fn tracks_of(t: u64, track: RobotTrack) -> Tracks {
    let mut tr = Tracks {
        header: Header {
            stamp_ns: t,
            ..Default::default()
        },
        count: 1,
        timer_phase: 2.0,
        timer_phase_variance: 1e-4,
        ..Default::default()
    };
    tr.tracks[0] = track;
    tr
}

fn one_target(t: u64, p: [f32; 2], heading: f32) -> Tracks {
    let mut probs = [0.0; robot_mode::COUNT];
    probs[robot_mode::DRIVING as usize] = 1.0;
    tracks_of(
        t,
        RobotTrack {
            id: 7,
            kind: robot_kind::TARGET,
            color: msgs::color::RED,
            components: 1,
            position: p,
            heading,
            speed: 0.33,
            covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
            mode_probabilities: probs,
            time_in_mode: 1.0,
            reserved: 0,
            last_seen_ns: t,
        },
    )
}

/// `tr` with a second target like its first, as track `id` at `position` `[m]`.
fn and_another(mut tr: Tracks, id: u32, position: [f32; 2]) -> Tracks {
    let k = tr.count as usize;
    tr.tracks[k] = RobotTrack {
        id,
        position,
        ..tr.tracks[0]
    };
    tr.count += 1;
    tr
}

/// Where a vehicle that teleports to the goal (at its stamp) is, and its velocity: at the
/// goal's position, never under the 0.10 m plates above its resting height `home` `[m]`,
/// moving horizontally at the goal's velocity.
fn teleport(d: &msgs::Decision, home: f32) -> ([f32; 3], [f32; 3]) {
    let mut pos = d.goal_position;
    pos[2] = pos[2].max(home + 0.10);
    let vel = if d.goal_velocity[0].is_finite() {
        [d.goal_velocity[0], d.goal_velocity[1], 0.0]
    } else {
        [0.0; 3]
    };
    (pos, vel)
}

#[test]
fn a_short_rangefinder_reading_on_a_plate_is_a_top_touch_reported_once() {
    // A target heading west (two touches turn it north; a block would send it east) reported
    // at a fixed place, and a vehicle that teleports where the mission asks, at the goal's
    // velocity: over it at the hover height, then down onto its plate (0.10 m up), where the
    // rangefinder reads below its minimum (NaN).
    let mut m = airborne();
    let cfg = MissionConfig::default();
    let home = 0.15f32;
    let mut t = 900 * MS;
    let mut pos = [0.5f32, 0.5, home];
    let mut vel = [0.0f32; 3];
    let mut touched = None;
    for _ in 0..3000 {
        t += 20 * MS;
        let tr = one_target(t, [10.0, 12.0], std::f32::consts::PI);
        m.on_tracks(&tr);
        let mut l = local(t, pos);
        l.velocity = vel;
        m.on_local(&l);
        let on_plate = (pos[2] - home - 0.10).abs() < 0.02 && (pos[0] - 10.0).abs() < 0.2;
        m.on_range(&range(t, if on_plate { f32::NAN } else { pos[2] - home }));
        let o = m.tick(t);
        if let Some(x) = o.maneuver {
            assert_eq!(x.kind, maneuver_kind::TOP_TOUCH);
            assert_eq!(x.target_id, 7);
            touched = Some(t);
            break;
        }
        if let Some(d) = o.decision {
            // Go straight to the goal (at its stamp), but not through the plate.
            (pos, vel) = teleport(&d, home);
        }
    }
    assert!(touched.is_some(), "no touch sensed: {:?}", m.report());
    assert_eq!(m.report().touches, 1);
    assert!(f64::from(pos[2] - home) <= cfg.plate_height[1] + 1e-6);
}

#[test]
fn it_lands_before_the_game_ends() {
    let mut m = airborne();
    let mut t = 900 * MS;
    let mut pos = [0.5f32, 0.5, 0.15];
    let mut land = None;
    while t < 600_000 * MS {
        t += 100 * MS;
        m.on_local(&local(t, pos));
        let o = m.tick(t);
        if let Some(d) = o.decision {
            pos = d.goal_position;
        }
        if let Some(c) = o.command
            && c.command == vehicle_command::LAND
        {
            land = Some(t);
            break;
        }
    }
    let t = land.expect("LAND commanded") as f64 * 1e-9;
    let cfg = MissionConfig::default();
    let margin = cfg.land_before_end.min(60.0);
    assert!(t >= 600.0 - margin - 1e-6 && t < 600.0, "{t}");
}

#[test]
fn far_goals_are_flown_facing_them_near_ones_hold_the_yaw() {
    // The drone moves 0.5 m toward each goal per 100 ms (so goals are far for a while).
    let mut m = airborne();
    let mut t = 900 * MS;
    let mut pos = [0.5f32, 0.5, 0.15];
    let (mut far, mut near, mut watched) = (0, 0, 0);
    while t < 120_000 * MS {
        t += 100 * MS;
        m.on_local(&local(t, pos));
        let o = m.tick(t);
        if let Some(d) = o.decision {
            let (dx, dy) = (d.goal_position[0] - pos[0], d.goal_position[1] - pos[1]);
            let dist = dx.hypot(dy);
            if dist > MissionConfig::default().face_distance as f32 + 0.01 {
                let err = (d.goal_yaw - dy.atan2(dx) + std::f32::consts::PI)
                    .rem_euclid(std::f32::consts::TAU)
                    - std::f32::consts::PI;
                assert!(
                    err.abs() <= mission::TRAVEL_YAW_HYSTERESIS as f32 + 1e-4,
                    "goal {:?} from {pos:?}: yaw {} off the bearing by {err}",
                    d.goal_position,
                    d.goal_yaw
                );
                far += 1;
            } else if dist < MissionConfig::default().face_distance as f32 - 0.01 {
                // Near: the yaw held, except low maneuvers by the obstacles' circle, which
                // watch up it.
                let watch = matches!(d.action, action::TOUCH | action::BLOCK)
                    .then(|| {
                        mission::watch_yaw(
                            &MissionConfig::default(),
                            &field(),
                            [f64::from(d.goal_position[0]), f64::from(d.goal_position[1])],
                        )
                    })
                    .flatten();
                match watch {
                    Some(y) => {
                        assert!((d.goal_yaw - y as f32).abs() < 1e-5, "{d:?} against {y}");
                        watched += 1;
                    }
                    None => assert!(d.goal_yaw.is_nan(), "{d:?}"),
                }
                near += 1;
            }
            let step = 0.5f32.min(dist);
            if dist > 0.0 {
                pos[0] += dx / dist * step;
                pos[1] += dy / dist * step;
            }
            pos[2] = d.goal_position[2];
        }
    }
    assert!(far > 0 && near > 0, "far {far}, near {near}");
    eprintln!("far {far}, near {near}, watched {watched}");
}

/// The watch yaw by hand: from (15, 10), on the circle of 5 m about (10, 10) at angle 0, the
/// point 3.5 m up it (counter-clockwise, against the obstacles' clockwise drive) is at angle
/// 0.7 rad, (13.824, 13.221); the chord to it bisects the two tangents (the obstacles'
/// headings there, angle − 90°: −90° and −49.9°), reversed. Off the band, none; off, none.
#[test]
fn a_maneuver_by_the_obstacle_circle_watches_up_it() {
    let cfg = MissionConfig {
        watch_band: 1.5,
        ..MissionConfig::default()
    };
    let y = mission::watch_yaw(&cfg, &field(), [15.0, 10.0]).unwrap();
    let want = (13.221_088_f64 - 10.0).atan2(13.824_211 - 15.0);
    assert!((y - want).abs() < 1e-5, "{y} against {want}");
    let bisector = 0.5 * ((-90.0_f64).to_radians() + (0.7_f64 - std::f64::consts::FRAC_PI_2));
    assert!(
        (y - (bisector + std::f64::consts::PI)).abs() < 1e-9,
        "{y} against the bisector reversed {}",
        bisector + std::f64::consts::PI
    );
    // 1.4 m inside the circle: in the band; at the centre and 2 m outside: not.
    assert!(mission::watch_yaw(&cfg, &field(), [13.6, 10.0]).is_some());
    assert!(mission::watch_yaw(&cfg, &field(), [10.0, 10.0]).is_none());
    assert!(mission::watch_yaw(&cfg, &field(), [17.0, 10.0]).is_none());
    // Off, the default.
    assert!(mission::watch_yaw(&MissionConfig::default(), &field(), [15.0, 10.0]).is_none());
}

fn imu(t: u64, h: f32, z: f32) -> msgs::Imu {
    msgs::Imu {
        header: Header {
            stamp_ns: t,
            ..Default::default()
        },
        accel: [h, 0.0, z],
        ..Default::default()
    }
}

#[test]
fn a_bump_is_a_horizontal_jolt_after_vertical_quiet_not_a_bounce_or_the_motor_idle() {
    use mission::BumpDetector;
    const G: f32 = 9.81;
    let cfg = MissionConfig::default();
    let h = cfg.bump_acceleration as f32;
    let mut b = BumpDetector::new(cfg.bump_acceleration);
    let ms5 = 5 * MS;
    let mut t = 0;
    let feed = |b: &mut BumpDetector, t: &mut u64, n: u32, hx: f32, z: f32| {
        for _ in 0..n {
            *t += ms5;
            b.on_imu(&imu(*t, hx, z));
        }
    };
    // Touchdown, then a bounce seen in the simulator at 14 N: 0.4 s of near free fall (the
    // box off the floor), the second impact with a horizontal spike of 3 × the threshold.
    feed(&mut b, &mut t, 60, 0.1, G);
    let since = t;
    feed(&mut b, &mut t, 80, 0.7, G - 8.1);
    feed(&mut b, &mut t, 1, 3.0 * h, G + 28.0);
    assert!(!b.felt_since(since, t), "the bounce's impact is not a bump");
    feed(&mut b, &mut t, 1, 3.0 * h, G + 5.0);
    assert!(!b.felt_since(since, t), "nor its ringing right after");
    // The autopilot idles its motors: the legs unload while the box jolts sideways.
    feed(&mut b, &mut t, 100, 0.1, G);
    feed(&mut b, &mut t, 2, 1.2 * h, G - 4.0);
    assert!(!b.felt_since(since, t), "the motor idle is not a bump");
    // Standing still for 0.5 s, then a robot's bumper: sideways and onto the legs.
    feed(&mut b, &mut t, 100, 0.1, G);
    assert!(!b.felt_since(since, t));
    feed(&mut b, &mut t, 1, 2.0 * h, G + 4.5);
    assert!(b.felt_since(since, t), "the bump");
    assert!(!b.felt_since(t + 1, t + 1), "not felt since after it");
    // NaN samples are ignored and do not reset anything.
    b.on_imu(&imu(t + ms5, f32::NAN, f32::NAN));
    assert!(b.felt_since(since, t + ms5));
}

#[test]
fn the_final_landing_point_keeps_clear_of_a_stopped_obstacle_driving_on() {
    // Seed 30 at perfect information crashed so: at the landing's start an obstacle stood
    // stopped (against a target) 2.4 m west of the landing point on its circle, then drove
    // on, east along the circle, into the landing drone.
    let centre = [10.0f64, 10.0];
    let (o0, heading) = ([9.02f32, 14.79], 0.209f32);
    let obstacle = |t: u64| {
        let mut probs = [0.0; robot_mode::COUNT];
        probs[robot_mode::STOPPED as usize] = 1.0;
        tracks_of(
            t,
            RobotTrack {
                id: 11,
                kind: robot_kind::OBSTACLE,
                position: o0,
                heading,
                speed: 0.0,
                covariance: [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-6],
                mode_probabilities: probs,
                last_seen_ns: t,
                ..Default::default()
            },
        )
    };
    let mut m = airborne();
    let mut t = 900 * MS;
    // The drone 2.4 m east of it, on its circle: clear of it as it stands.
    let mut pos = [11.4f32, 15.0, 3.3];
    let mut point = None;
    while t < 600_000 * MS {
        t += 100 * MS;
        m.on_local(&local(t, pos));
        m.on_tracks(&obstacle(t));
        let o = m.tick(t);
        if let Some(d) = o.decision {
            if m.report().phase == "land_transit" {
                point = Some([f64::from(d.goal_position[0]), f64::from(d.goal_position[1])]);
                break;
            }
            // Stay there until the landing starts.
            pos = [11.4, 15.0, 3.3];
        }
    }
    let p = point.expect("a landing point");
    // The obstacle driving on along its circle (clockwise, 0.33 m/s) for 15 s.
    let r = [f64::from(o0[0]) - centre[0], f64::from(o0[1]) - centre[1]];
    let rr = r[0].hypot(r[1]);
    let a0 = r[1].atan2(r[0]);
    let clearance = MissionConfig::default().land_clearance;
    for k in 0..=30 {
        let a = a0 - 0.33 / rr * (k as f64 * 0.5);
        let q = [centre[0] + rr * a.cos(), centre[1] + rr * a.sin()];
        let d = (q[0] - p[0]).hypot(q[1] - p[1]);
        assert!(
            d >= clearance,
            "landing at {p:?}: the obstacle passes {d:.2} m from it"
        );
    }
}

#[test]
fn a_high_transit_climbs_where_it_began_and_crosses_once_the_climb_has_settled() {
    // A target 12 m away from a drone at the hover height: too far for a low transit. The
    // climb's goal stays where the climb began while the drone drifts, and the far goal comes
    // only once the climb has slowed (a plan to it that began climbing at 1.5 m/s rose 1.9 m
    // over the cruise height).
    let mut m = airborne();
    let cfg = MissionConfig::default();
    let home = 0.15f32;
    let cruise = home + cfg.cruise_height as f32;
    let hover = home + cfg.hover_height as f32;
    let near = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4);
    let mut t = 900 * MS;
    let target = [16.0f32, 12.0];
    let mut step = |t: u64, p: [f32; 3], vz: f32| {
        m.on_tracks(&one_target(t, target, std::f32::consts::PI));
        let mut l = local(t, p);
        l.velocity = [0.0, 0.0, vz];
        m.on_local(&l);
        let d = m.tick(t).decision;
        if let Some(d) = d
            && p[0] > 1.0
        {
            assert_eq!(d.action, action::TOUCH, "{d:?}");
        }
        d.map(|d| d.goal_position)
    };
    // Take off: the cruise height reached, herding begins.
    for _ in 0..10 {
        t += 100 * MS;
        step(t, [0.5, 0.5, cruise], 0.0);
    }
    // Down at the hover height far from the target (as after a maneuver elsewhere); 20 ms
    // steps from here, within one replan period.
    t += 20 * MS;
    let g = step(t, [4.0, 4.0, hover], 0.0).expect("a goal");
    assert!(near(g, [4.0, 4.0, cruise]), "a climb in place: {g:?}");
    // Climbing and drifting: the same point.
    t += 20 * MS;
    let g = step(t, [4.2, 4.1, 1.8], 1.5).unwrap_or(g);
    assert!(near(g, [4.0, 4.0, cruise]), "the climb's point kept: {g:?}");
    // Near the cruise height but still rising fast: still the climb.
    t += 20 * MS;
    let g = step(t, [4.3, 4.1, cruise - 0.1], 1.2).unwrap_or(g);
    assert!(
        near(g, [4.0, 4.0, cruise]),
        "not across before the climb settles: {g:?}"
    );
    // Settled: across at the cruise height toward the target.
    t += 20 * MS;
    let g = step(t, [4.3, 4.1, cruise], 0.1).unwrap_or(g);
    assert!(
        (g[2] - cruise).abs() < 1e-5 && (g[0] - 4.0).hypot(g[1] - 4.0) > 5.0,
        "across: {g:?}"
    );
}

/// Tracks at `t` `[ns]`: a target at (16, 4) m driving west and an obstacle stopped at
/// `pole` `[m]`, both seen just now.
fn target_and_pole(t: u64, pole: [f32; 2]) -> Tracks {
    let mut probs = [0.0; robot_mode::COUNT];
    probs[robot_mode::STOPPED as usize] = 1.0;
    let mut tr = one_target(t, [16.0, 4.0], std::f32::consts::PI);
    tr.count = 2;
    tr.tracks[1] = RobotTrack {
        id: 11,
        kind: robot_kind::OBSTACLE,
        position: pole,
        heading: 0.0,
        speed: 0.0,
        covariance: [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-6],
        mode_probabilities: probs,
        last_seen_ns: t,
        ..Default::default()
    };
    tr
}

#[test]
fn an_escape_from_a_pole_the_drone_closes_on_brakes_at_once_holding_the_yaw() {
    // Seeds 13 and 22 (perfect information, low transits of 6 m): a drone at the hover height
    // flying 3.5 m/s toward a pole was sent to a point between the two, facing it (a 130-160°
    // turn): the plan went on accelerating and overshot into the pole. The escape's point is
    // now never nearer the pole than the drone already is, and it is flown holding the yaw.
    let pole = [10.0f32, 10.0];
    let tracks = |t: u64| target_and_pole(t, pole);
    let mut m = airborne();
    let cruise = 0.15 + MissionConfig::default().cruise_height as f32;
    let hover = 0.15 + MissionConfig::default().hover_height as f32;
    let mut t = 900 * MS;
    for _ in 0..10 {
        t += 100 * MS;
        m.on_tracks(&tracks(t));
        m.on_local(&local(t, [0.5, 0.5, cruise]));
        m.tick(t);
    }
    // Low, 5 m north of the pole, closing on it at 3 m/s.
    t += 20 * MS;
    m.on_tracks(&tracks(t));
    let mut l = local(t, [10.0, 15.0, hover]);
    l.velocity = [0.0, -3.0, 0.0];
    m.on_local(&l);
    let d = m.tick(t).decision.expect("a goal");
    assert_eq!(d.action, action::GOTO, "the keep-clear layer's: {d:?}");
    let dist = (d.goal_position[0] - pole[0]).hypot(d.goal_position[1] - pole[1]);
    assert!(
        dist >= 5.0 - 1e-3,
        "the escape aims {dist:.2} m from the pole, nearer than the drone's 5 m: {d:?}"
    );
    assert!(d.goal_yaw.is_nan(), "the yaw held: {d:?}");
}

#[test]
fn a_drone_accelerating_toward_a_pole_escapes_before_its_velocity_alone_says_so() {
    // Detector level, seed 137, 559 s: 2.5 m from a pole, moving toward it at 0.9 m/s and
    // accelerating at 3.7 m/s², the drone was thought to stop 0.3 m on (from its velocity
    // alone); its plans took 0.4 s to stop accelerating and it hit the pole. Here: the same
    // drone 2 m from a stopped pole, at 0.8 m/s toward it, accelerating at 3.7 m/s² (its
    // estimate's velocity changing so) is sent away; at a steady 0.8 m/s it is not.
    let pole = [10.0f32, 10.0];
    let tracks = |t: u64| target_and_pole(t, pole);
    let cruise = 0.15 + MissionConfig::default().cruise_height as f32;
    let hover = 0.15 + MissionConfig::default().hover_height as f32;
    // Up at the cruise height (the take-off done), then 40 estimates 20 ms apart ending 2 m north of the pole at 0.8 m/s south; with `accel`,
    // the last 0.2 s of them accelerating at 3.7 m/s² from 0.06 m/s.
    let escapes = |accel: bool| -> bool {
        let n = 40;
        let dt = 0.02f32;
        let v = |k: usize| -> f32 {
            let tau = (k as f32 - n as f32) * dt;
            if !accel {
                -0.8
            } else if tau <= -0.2 {
                -0.06
            } else {
                -0.06 - 3.7 * (tau + 0.2)
            }
        };
        let mut m = airborne();
        let mut t = 900 * MS;
        for _ in 0..10 {
            t += 100 * MS;
            m.on_tracks(&tracks(t));
            let mut l = local(t, [10.0, 16.0, cruise]);
            l.velocity = [0.0, v(1), 0.0];
            m.on_local(&l);
            m.tick(t);
        }
        let travel: f32 = (1..=n).map(|k| v(k) * dt).sum();
        let mut y = 12.0 - travel;
        let mut escaped = false;
        for k in 1..=n {
            t += 20 * MS;
            y += v(k) * dt;
            m.on_tracks(&tracks(t));
            let mut l = local(t, [10.0, y, hover]);
            l.velocity = [0.0, v(k), 0.0];
            m.on_local(&l);
            if let Some(d) = m.tick(t).decision {
                escaped |= d.action == action::GOTO;
            }
        }
        assert!((y - 12.0).abs() < 1e-3, "{y}");
        escaped
    };
    assert!(escapes(true), "accelerating toward the pole: no escape");
    assert!(!escapes(false), "a steady 0.8 m/s, 2 m off: an escape");
}

#[test]
fn an_escape_between_two_poles_climbs_in_place_instead_of_toward_the_other() {
    // Seed 198 at perfect information, 405 s: the drone low between a pole stopped 1.5 m to
    // the south-east and one driving at it from 2 m to the north-west. The point away from
    // either lies by the other: it was sent toward each in turn and came within 0.1 m of the
    // moving one. It climbs where it is instead, and stays there.
    let obstacle = |id: u32, p: [f32; 2], heading: f32, mode: u32, t: u64| {
        let mut probs = [0.0; robot_mode::COUNT];
        probs[mode as usize] = 1.0;
        RobotTrack {
            id,
            kind: robot_kind::OBSTACLE,
            position: p,
            heading,
            speed: if mode == robot_mode::STOPPED {
                0.0
            } else {
                0.33
            },
            covariance: [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-6],
            mode_probabilities: probs,
            last_seen_ns: t,
            ..Default::default()
        }
    };
    let (stopped, moving) = ([13.9f32, 12.65], [11.45f32, 15.1]);
    let tracks = |t: u64, k: u32| {
        let mut tr = one_target(t, [16.0, 4.0], std::f32::consts::PI);
        let dt = k as f32 * 0.02;
        let heading = -0.3f32;
        let at = [
            moving[0] + 0.33 * heading.cos() * dt,
            moving[1] + 0.33 * heading.sin() * dt,
        ];
        tr.count = 3;
        tr.tracks[1] = obstacle(11, stopped, 2.0, robot_mode::STOPPED, t);
        tr.tracks[2] = obstacle(12, at, heading, robot_mode::DRIVING, t);
        tr
    };
    let mut m = airborne();
    let cfg = MissionConfig::default();
    let cruise = 0.15 + cfg.cruise_height as f32;
    let hover = 0.15 + cfg.hover_height as f32;
    let mut t = 900 * MS;
    for _ in 0..10 {
        t += 100 * MS;
        m.on_tracks(&tracks(t, 0));
        m.on_local(&local(t, [0.5, 0.5, cruise]));
        m.tick(t);
    }
    let here = [12.85f32, 13.7];
    let mut decisions = 0;
    for k in 0..50 {
        t += 20 * MS;
        m.on_tracks(&tracks(t, k));
        // Drifting a little, as a drone braking does.
        let p = [
            here[0] + 0.002 * k as f32,
            here[1] - 0.001 * k as f32,
            hover,
        ];
        m.on_local(&local(t, p));
        let Some(d) = m.tick(t).decision else {
            continue;
        };
        decisions += 1;
        assert_eq!(d.action, action::GOTO, "the keep-clear layer's: {d:?}");
        let g = d.goal_position;
        assert!(
            (g[0] - here[0]).hypot(g[1] - here[1]) < 0.01 && (g[2] - cruise).abs() < 1e-4,
            "tick {k}: up where the climb began, not across: {g:?}"
        );
    }
    assert!(decisions > 0);
}

#[test]
fn a_wait_far_from_a_low_drone_climbs_in_place_first() {
    // Seed 82 at perfect information, 534 s: the wait over the targets went from the hover
    // height straight for a point 6 m off at the cruise height, climbing on the way, and met a
    // 1.7 m pole. A target heading north by the green edge is worth no maneuver: the drone
    // waits over it, and from low and far it climbs where it is first.
    let mut m = airborne();
    let cfg = MissionConfig::default();
    let cruise = 0.15 + cfg.cruise_height as f32;
    let hover = 0.15 + cfg.hover_height as f32;
    let mut t = 900 * MS;
    let target = [10.0f32, 19.0];
    let mut last = None;
    for k in 0..12 {
        t += 100 * MS;
        m.on_tracks(&one_target(t, target, std::f32::consts::FRAC_PI_2));
        let p = if k < 10 {
            [0.5, 0.5, cruise]
        } else {
            [4.0, 4.0, hover]
        };
        m.on_local(&local(t, p));
        if let Some(d) = m.tick(t).decision {
            last = Some(d);
        }
    }
    let d = last.expect("a goal");
    assert_eq!(d.action, action::WAIT, "{d:?}");
    let g = d.goal_position;
    assert!(
        (g[0] - 4.0).abs() < 1e-4 && (g[1] - 4.0).abs() < 1e-4 && (g[2] - cruise).abs() < 1e-4,
        "a climb in place, not toward the wait point: {g:?}"
    );
}

#[test]
fn no_touch_descends_on_a_target_with_another_robot_beside_it() {
    // Two targets heading west side by side, 0.7 m apart (inside the box's corner reach,
    // 0.665 m + 0.1 m, of each other): a drone low over either would meet the other's side
    // (seed 40 at perfect information). Reported at fixed places; the vehicle teleports to the
    // goals as in the touch test above.
    let mut m = airborne();
    let cfg = MissionConfig::default();
    let home = 0.15f32;
    let mut t = 900 * MS;
    let mut pos = [0.5f32, 0.5, home];
    let mut vel = [0.0f32; 3];
    let mut lowest_over = f32::INFINITY;
    for _ in 0..2000 {
        t += 20 * MS;
        let tr = and_another(
            one_target(t, [10.0, 12.0], std::f32::consts::PI),
            8,
            [10.0, 12.7],
        );
        m.on_tracks(&tr);
        let mut l = local(t, pos);
        l.velocity = vel;
        m.on_local(&l);
        m.on_range(&range(t, pos[2] - home));
        let o = m.tick(t);
        if let Some(x) = o.maneuver {
            assert_ne!(x.kind, maneuver_kind::TOP_TOUCH, "{x:?}");
        }
        if let Some(d) = o.decision {
            (pos, vel) = teleport(&d, home);
        }
        let near = [[10.0f32, 12.0], [10.0, 12.7]]
            .iter()
            .any(|q| (pos[0] - q[0]).hypot(pos[1] - q[1]) < 0.3);
        if near {
            lowest_over = lowest_over.min(pos[2] - home);
        }
    }
    assert!(
        f64::from(lowest_over) > cfg.hover_height - 0.3,
        "descended to {lowest_over} m over a target: {:?}",
        m.report()
    );
}

#[test]
fn a_target_whose_track_takes_a_new_id_stays_the_one_worked_on() {
    // A target (id 7) is chosen; then its track comes back as id 9 at the same place (the
    // tracker gave it a new identity) and a second target (id 8) appears, nearer the drone. The
    // planner's commitment is keyed on the id: carried over to id 9 the drone keeps to it.
    // The vehicle hovers where it is, so the transit is replanned every second.
    let mut m = airborne();
    let home = 0.15f32;
    let mut t = 900 * MS;
    let pos = [1.0f32, 1.0, home + 2.9];
    let mut first = None;
    let mut last = None;
    for _ in 0..400 {
        t += 20 * MS;
        let mut tr = one_target(t, [12.0, 12.0], std::f32::consts::PI);
        if first.is_some() {
            tr.tracks[0].id = 9;
            tr = and_another(tr, 8, [6.0, 7.0]);
        }
        m.on_tracks(&tr);
        m.on_local(&local(t, pos));
        m.on_range(&range(t, pos[2] - home));
        if let Some(d) = m.tick(t).decision
            && matches!(d.action, action::TOUCH | action::BLOCK)
        {
            if first.is_none() {
                assert_eq!(d.target_id, 7, "{d:?}");
                first = Some(t);
            } else if t > first.unwrap() + 3_000 * MS {
                last = Some(d.target_id);
            }
        }
    }
    assert!(first.is_some(), "no target chosen: {:?}", m.report());
    assert_eq!(last, Some(9), "the drone went for another target");
}

/// A target at `p` `[m]` heading `heading` `[rad]` in `mode`, `time_in_mode` `[s]` into it.
fn target_in_mode(t: u64, p: [f32; 2], heading: f32, mode: u32, time_in_mode: f32) -> Tracks {
    let mut tr = one_target(t, p, heading);
    let mut probs = [0.0; robot_mode::COUNT];
    probs[mode as usize] = 1.0;
    tr.tracks[0].mode_probabilities = probs;
    tr.tracks[0].time_in_mode = time_in_mode;
    tr
}

/// Flies a block on a target driving south from (10, 12) at 0.33 m/s with a vehicle that
/// teleports to the goals, until the drone stands on its landing point (or `descending`: is on
/// its way down, held 0.3 m up). Returns the mission, the time `[ns]`, the drone's position,
/// and the target's track position then.
fn standing_for_a_block(descending: bool) -> (Mission, u64, [f32; 3], [f32; 2]) {
    let mut m = airborne();
    let home = 0.15f32;
    let mut t = 900 * MS;
    let (mut pos, mut vel) = ([0.5f32, 0.5, home], [0.0f32; 3]);
    let heading = -std::f32::consts::FRAC_PI_2;
    for _ in 0..5000 {
        t += 20 * MS;
        let s = (t as f64 * 1e-9 - 0.9) as f32;
        let tp = [10.0, 12.0 - 0.33 * s];
        m.on_tracks(&one_target(t, tp, heading));
        let mut l = local(t, pos);
        l.velocity = vel;
        m.on_local(&l);
        m.on_range(&range(t, pos[2] - home));
        let o = m.tick(t);
        if let Some(d) = o.decision {
            (pos, vel) = teleport(&d, home);
            if d.action == action::BLOCK && d.phase == msgs::mission_phase::BLOCK_DESCENT {
                if descending {
                    pos[2] = home + 0.3;
                    return (m, t, pos, tp);
                }
                pos[2] = home;
            }
            if d.action == action::BLOCK && d.phase == msgs::mission_phase::BLOCK_WAIT {
                return (m, t, pos, tp);
            }
        }
    }
    panic!("no block flown: {:?}", m.report());
}

#[test]
fn a_target_that_bumps_the_box_at_its_corner_ends_the_block_without_a_jolt() {
    // Seed 47 at perfect information: the target bumped the standing box at its corner, 0.61 m
    // centre to centre, and turned; no jolt, and its track not within 0.60 m, the drone waited
    // out the timeout, and the timer reversal that followed met the box's side as it took off.
    let (mut m, mut t, pos, _) = standing_for_a_block(false);
    let blocks = m.report().blocks;
    let at = [pos[0] + 0.61 * 0.6, pos[1] + 0.61 * 0.8];
    let mut ended = None;
    for k in 0..50 {
        t += 20 * MS;
        let tim = 0.1 + 0.02 * k as f32;
        m.on_tracks(&target_in_mode(t, at, 1.0, robot_mode::SPIN_BUMP, tim));
        m.on_local(&local(t, pos));
        m.on_range(&range(t, 0.0));
        let o = m.tick(t);
        if let Some(x) = o.maneuver {
            assert_eq!(x.kind, maneuver_kind::BLOCK);
            assert_eq!(x.evidence, msgs::maneuver_evidence::TRACK_CONTACT);
            ended = Some(k);
            break;
        }
    }
    assert!(ended.is_some(), "no block reported: {:?}", m.report());
    assert_eq!(m.report().blocks, blocks + 1);
}

#[test]
fn a_block_descent_gives_up_over_a_target_spinning_within_the_box_corner_reach() {
    // Seed 86 at perfect information: the drone came down 0.65 m from its target spinning in
    // its timer reversal, and the box met its side.
    let (mut m, mut t, pos, _) = standing_for_a_block(true);
    let misses = m.report().block_misses;
    let at = [pos[0] + 0.65 * 0.6, pos[1] + 0.65 * 0.8];
    let mut up = false;
    for k in 0..10 {
        t += 20 * MS;
        let tim = 0.1 + 0.02 * k as f32;
        m.on_tracks(&target_in_mode(t, at, 1.0, robot_mode::SPIN_TIMER, tim));
        m.on_local(&local(t, pos));
        m.on_range(&range(t, 0.3));
        let o = m.tick(t);
        if o.decision
            .is_some_and(|d| d.goal_position[2] > pos[2] + 0.2)
        {
            up = true;
            break;
        }
    }
    assert!(up, "still coming down: {:?}", m.report());
    assert_eq!(m.report().block_misses, misses + 1);
}
