//! The simulated autopilot in closed loop with the rapier quadrotor (IMU noise on): hover
//! accuracy, step response, motor limits, OFFBOARD entry rules, offboard-loss failsafe,
//! geofence, force-disarm, arming checks, and bit-reproducibility.

use arena_sim::autopilot::{FORCE_DISARM_MAGIC, Mode, Sensors};
use arena_sim::{Arena, ArenaConfig, Autopilot, LinkKind};
use mavlink::MavHeader;
use mavlink::dialects::common::*;

const COMPANION: MavHeader = MavHeader {
    system_id: 1,
    component_id: 191,
    sequence: 0,
};

/// External vision as the companion sends it: truth + noise, in ODOMETRY messages built by
/// `mavlink_link::link::odometry_to_mavlink`, delivered after a latency.
struct EvFeed {
    on: bool,
    rate: f64,
    sigma: f64,
    latency_ns: (u64, u64),
    next_ns: u64,
    queue: std::collections::VecDeque<(u64, MavMessage)>,
    rng: rand_pcg::Pcg64Mcg,
}

struct Sim {
    arena: Arena,
    ap: Autopilot,
    sensors: Sensors,
    ev: Option<EvFeed>,
    /// Max and min thrust the mixer asked for over the run [N].
    thrust_range: (f64, f64),
    commands_ok: bool,
}

impl Sim {
    fn new(seed: u64) -> Sim {
        Sim::with(seed, |_| {})
    }

    /// With the autopilot's parameters changed by `f`.
    fn with(seed: u64, f: impl FnOnce(&mut arena_sim::AutopilotParams)) -> Sim {
        // No ground robots: these tests are about the vehicle.
        let mut cfg = ArenaConfig::mission7(seed);
        f(&mut cfg.vehicle.autopilot);
        let ap = Autopilot::new(
            cfg.vehicle.autopilot.clone(),
            &cfg.vehicle,
            cfg.size,
            &[LinkKind::Onboard],
        );
        let arena = Arena::with_starts(cfg, &[], &[]);
        Sim {
            arena,
            ap,
            sensors: Sensors::default(),
            ev: None,
            thrust_range: (f64::MAX, f64::MIN),
            commands_ok: true,
        }
    }

    fn t(&self) -> f64 {
        self.arena.time_ns() as f64 * 1e-9
    }

    /// EV at 30 Hz, σ 2 cm, 20–40 ms latency.
    fn with_ev(mut self, seed: u64) -> Sim {
        use rand::SeedableRng;
        self.ev = Some(EvFeed {
            on: true,
            rate: 30.0,
            sigma: 0.02,
            latency_ns: (20_000_000, 40_000_000),
            next_ns: 0,
            queue: Default::default(),
            rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed),
        });
        self
    }

    fn feed_ev(&mut self) {
        use rand::RngExt;
        let now = self.arena.time_ns();
        let Some(ev) = self.ev.as_mut() else {
            return;
        };
        if ev.on && now >= ev.next_ns {
            ev.next_ns = now + (1e9 / ev.rate) as u64;
            let t = self.arena.drone_truth().unwrap();
            let n = |rng: &mut rand_pcg::Pcg64Mcg, s: f64| {
                let z: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng);
                (z * s) as f32
            };
            let mut pose_cov = [0.0f32; 21];
            let mut vel_cov = [0.0f32; 21];
            let s2 = (ev.sigma * ev.sigma) as f32;
            for i in [0usize, 6, 11] {
                pose_cov[i] = s2;
                vel_cov[i] = 0.05 * 0.05;
            }
            for i in [15usize, 18, 20] {
                pose_cov[i] = 0.01 * 0.01;
                vel_cov[i] = 0.01;
            }
            let o = msgs::Odometry {
                header: msgs::Header {
                    stamp_ns: now,
                    ..Default::default()
                },
                position: [0, 1, 2].map(|i| t.position[i] + n(&mut ev.rng, ev.sigma)),
                orientation: t.orientation,
                velocity: [0, 1, 2].map(|i| t.velocity[i] + n(&mut ev.rng, 0.05)),
                angular_velocity: t.angular_velocity,
                pose_covariance: pose_cov,
                velocity_covariance: vel_cov,
                ..Default::default()
            };
            let lat = ev.rng.random_range(ev.latency_ns.0..=ev.latency_ns.1);
            ev.queue
                .push_back((now + lat, mavlink_link::link::odometry_to_mavlink(&o)));
        }
        let mut due = Vec::new();
        while let Some((t, _)) = ev.queue.front() {
            if *t > now {
                break;
            }
            due.push(ev.queue.pop_front().unwrap().1);
        }
        for m in due {
            self.ap.handle_message(0, &COMPANION, &m);
        }
    }

    fn tick(&mut self) {
        self.feed_ev();
        let out = self.arena.step();
        let truth = self.arena.drone_truth().unwrap();
        self.sensors =
            Sensors::from_sim(&truth, out.imu.as_ref(), out.range.as_ref(), &self.sensors);
        let (cmd, armed) = self.ap.step(self.arena.time_ns(), &self.sensors);
        self.arena.set_armed(armed);
        self.arena.set_motor_commands(cmd);
        if armed {
            let th = self.ap.last_output().thrust;
            for f in th {
                self.thrust_range.0 = self.thrust_range.0.min(f);
                self.thrust_range.1 = self.thrust_range.1.max(f);
            }
        }
        self.commands_ok &= cmd.iter().all(|u| (0.0..=1.0).contains(u));
        self.ap.take_outgoing(0);
    }

    fn send(&mut self, msg: MavMessage) -> Vec<MavMessage> {
        self.ap.handle_message(0, &COMPANION, &msg);
        self.ap.take_outgoing(0)
    }

    fn command(&mut self, command: MavCmd, p: [f32; 3]) -> MavResult {
        let replies = self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param7: f32::NAN,
            command,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        replies
            .iter()
            .find_map(|m| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .expect("every COMMAND_LONG is acknowledged")
    }

    /// A position setpoint, world ENU.
    fn setpoint(&mut self, p: [f32; 3]) {
        let ignore_all_but_pos = PositionTargetTypemask::from_bits_truncate(0b0000_1101_1111_1000);
        self.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                x: p[1],
                y: p[0],
                z: -p[2],
                type_mask: ignore_all_but_pos,
                target_system: 1,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            },
        ));
    }

    /// Runs for `secs`, streaming `sp` at 50 Hz when given; calls `f` after every tick.
    fn run(&mut self, secs: f64, sp: Option<[f32; 3]>, mut f: impl FnMut(&Sim)) {
        let end = self.t() + secs;
        let mut k = 0u64;
        while self.t() < end - 1e-9 {
            if let Some(p) = sp
                && k.is_multiple_of(4)
            {
                self.setpoint(p);
            }
            self.tick();
            f(self);
            k += 1;
        }
    }

    fn position(&self) -> [f64; 3] {
        self.arena.drone_state().unwrap().0
    }

    /// Arms, enters OFFBOARD and climbs to `p`, hovering there for 8 s.
    fn take_off_to(&mut self, p: [f32; 3]) {
        self.run(1.5, None, |_| {});
        let here = self.position().map(|x| x as f32);
        self.run(0.5, Some(here), |_| {});
        assert_eq!(
            self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            self.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        self.run(8.0, Some(p), |_| {});
        assert_eq!(self.ap.mode(), Mode::Offboard);
    }
}

fn dist(a: [f64; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|i| (a[i] - f64::from(b[i])).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn hover_at_2_m_holds_within_10_cm_rms_for_30_s() {
    let mut s = Sim::new(3);
    let sp = [10.0, 10.0, 2.0];
    s.take_off_to(sp);
    let mut sq = 0.0;
    let mut n = 0.0;
    s.run(30.0, Some(sp), |s| {
        sq += dist(s.position(), sp).powi(2);
        n += 1.0;
    });
    let rms = (sq / n).sqrt();
    assert!(rms <= 0.1, "hover RMS error {rms:.4} m");
    assert!(s.commands_ok);
    let p = s.arena.truth().drone.motor_thrust;
    let total: f32 = p.iter().sum();
    // Thrust balances weight (drag is zero at rest) within 3 %.
    assert!(
        (f64::from(total) / (4.5 * 9.80665) - 1.0).abs() < 0.03,
        "{total} N"
    );
    eprintln!("hover RMS {rms:.4} m");
}

#[test]
fn a_2_m_step_settles_within_3_s_with_less_than_20_percent_overshoot() {
    for axis in [0usize, 2] {
        let mut s = Sim::new(4);
        let start = [10.0, 10.0, 2.0];
        s.take_off_to(start);
        let mut goal = start;
        goal[axis] += 2.0;
        let t0 = s.t();
        let mut overshoot: f64 = 0.0;
        let mut last_outside = t0;
        s.run(6.0, Some(goal), |s| {
            let p = s.position();
            let e = p[axis] - f64::from(goal[axis]);
            overshoot = overshoot.max(e);
            if dist(p, goal) > 0.1 {
                last_outside = s.t();
            }
        });
        let settle = last_outside - t0;
        assert!(
            settle <= 3.0,
            "axis {axis}: settles (5 % band) after {settle:.2} s"
        );
        assert!(overshoot < 0.4, "axis {axis}: overshoot {overshoot:.3} m");
        let (lo, hi) = s.thrust_range;
        assert!(
            lo >= 0.5 - 1e-9 && hi <= 25.0 + 1e-9,
            "mixer asked for [{lo}, {hi}] N"
        );
        assert!(s.commands_ok);
        eprintln!(
            "axis {axis}: settle {settle:.2} s, overshoot {:.1} %",
            overshoot / 2.0 * 100.0
        );
    }
}

#[test]
fn offboard_needs_a_setpoint_stream() {
    let mut s = Sim::new(5);
    s.run(1.5, None, |_| {});
    assert_eq!(
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0]),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(s.ap.mode(), Mode::Hold);
    let here = s.position().map(|x| x as f32);
    s.run(0.3, Some(here), |_| {});
    assert_eq!(
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(s.ap.mode(), Mode::Offboard);
    // A stale stream (older than COM_OF_LOSS_T) does not count.
    let mut s = Sim::new(5);
    s.run(1.0, Some([10.0, 10.0, 0.0]), |_| {});
    s.run(0.6, None, |_| {});
    assert_eq!(
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0]),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
}

#[test]
fn setpoint_loss_holds_within_half_a_second_then_lands_and_disarms() {
    let mut s = Sim::new(6);
    let z_ground = s.position()[2];
    s.take_off_to([10.0, 10.0, 2.0]);
    let t_loss = s.t();
    let mut hold_at = None;
    let mut land_at = None;
    s.run(15.0, None, |s| {
        if hold_at.is_none() && s.ap.mode() == Mode::Hold {
            hold_at = Some(s.t());
        }
        if land_at.is_none() && s.ap.mode() == Mode::Land {
            land_at = Some(s.t());
        }
    });
    let hold = hold_at.expect("switched to hold") - t_loss;
    assert!(hold <= 0.5 + 0.006, "hold after {hold:.3} s");
    let land = land_at.expect("then landed") - t_loss;
    assert!((land - 3.5).abs() < 0.02, "land after {land:.3} s");
    assert!(!s.ap.armed(), "disarmed after landing");
    assert!(
        (s.position()[2] - z_ground).abs() < 0.01,
        "z = {:.3}, log {:?}",
        s.position()[2],
        s.ap.flight_log()
    );
    let log = s.ap.flight_log();
    assert_eq!(log.failsafes, vec!["offboard_loss", "offboard_loss_land"]);
    assert!(log.took_off && log.landed);
}

#[test]
fn geofence_breach_lands() {
    let mut s = Sim::new(7);
    s.take_off_to([18.0, 10.0, 2.0]);
    let mut breach_x = None;
    s.run(10.0, Some([23.0, 10.0, 2.0]), |s| {
        if breach_x.is_none() && s.ap.mode() == Mode::Land {
            breach_x = Some(s.position()[0]);
        }
    });
    let x = breach_x.expect("the geofence triggered");
    assert!((21.0..21.2).contains(&x), "land triggered at x = {x:.3}");
    assert_eq!(s.ap.flight_log().failsafes, vec!["geofence"]);
}

#[test]
fn disarm_in_the_air_is_refused_but_force_disarm_cuts_the_motors() {
    let mut s = Sim::new(8);
    s.take_off_to([10.0, 10.0, 3.0]);
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0.0, 0.0]),
        MavResult::MAV_RESULT_DENIED
    );
    assert!(s.ap.armed());
    assert_eq!(
        s.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, FORCE_DISARM_MAGIC, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(!s.ap.armed());
    s.tick();
    assert_eq!(s.ap.motor_commands(), [0.0; 4]);
    // The motors spin down with their time constant; the drone falls.
    s.run(0.5, None, |_| {});
    let thrust: f32 = s.arena.truth().drone.motor_thrust.iter().sum();
    assert!(thrust < 0.01, "{thrust} N after 0.5 s");
    assert!(s.arena.drone_state().unwrap().1[2] < -2.0);
}

#[test]
fn arming_checks() {
    let mut s = Sim::new(9);
    s.tick();
    // Before the estimator is valid.
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
        MavResult::MAV_RESULT_DENIED
    );
    s.run(1.5, None, |_| {});
    // Not level: feed a 30° roll.
    let mut tilted = s.sensors;
    let h = (30f64.to_radians() / 2.0).sin_cos();
    tilted.state.orientation = [h.0, 0.0, 0.0, h.1];
    s.ap.step(s.arena.time_ns() + 5_000_000, &tilted);
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
        MavResult::MAV_RESULT_DENIED
    );
    s.tick();
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    // Armed on the ground without taking off: auto-disarm after 10 s.
    s.run(10.5, None, |_| {});
    assert!(!s.ap.armed());
}

#[test]
fn closed_loop_flight_is_bit_reproducible() {
    let fly = || {
        let mut s = Sim::new(11);
        s.take_off_to([10.0, 10.0, 2.0]);
        s.run(3.0, Some([12.0, 11.0, 2.5]), |_| {});
        let t = s.arena.truth();
        bytemuck::bytes_of(&t.drone).to_vec()
    };
    assert_eq!(fly(), fly());
}

#[test]
fn takeoff_climbs_to_param7_or_the_configured_altitude_then_holds() {
    for (p7, expect) in [(1.5f32, 1.5f64), (f32::NAN, 2.5)] {
        let mut s = Sim::new(12);
        let z0 = s.position()[2];
        s.run(1.5, None, |_| {});
        assert_eq!(
            s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let r = s.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param7: p7,
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        assert!(r.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)));
        assert_eq!(s.ap.mode(), Mode::Takeoff);
        s.run(8.0, None, |_| {});
        assert_eq!(s.ap.mode(), Mode::Hold, "hold after the climb");
        let h = s.position()[2] - z0;
        assert!(
            (h - expect).abs() < 0.15,
            "param7 {p7}: {h:.2} m above home"
        );
    }
}

fn ekf2(seed: u64) -> Sim {
    Sim::with(seed, |p| {
        p.estimator = arena_sim::estimator::EstimatorKind::Ekf2;
    })
    .with_ev(seed)
}

#[test]
fn ekf2_without_ev_refuses_to_arm_and_to_fly() {
    let mut s = Sim::with(20, |p| {
        p.estimator = arena_sim::estimator::EstimatorKind::Ekf2
    });
    s.run(2.0, None, |_| {});
    assert!(s.ap.estimate().unwrap().attitude_valid);
    assert!(!s.ap.estimate().unwrap().position_valid);
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
        MavResult::MAV_RESULT_DENIED
    );
    let here = s.position().map(|x| x as f32);
    s.run(0.3, Some(here), |_| {});
    assert_eq!(
        s.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0]),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert!(!s.ap.armed());
    assert_eq!(s.ap.flight_log().estimator, "ekf2");
}

#[test]
fn ekf2_on_vision_flies_an_offboard_square_within_15_cm() {
    let mut s = ekf2(21);
    s.take_off_to([10.0, 10.0, 2.0]);
    let corners = [
        [12.0, 10.0, 2.0],
        [12.0, 12.0, 2.0],
        [10.0, 12.0, 2.0],
        [10.0, 10.0, 2.0],
    ];
    let mut max_dev: f64 = 0.0;
    let mut est_sq = 0.0;
    let mut n = 0.0;
    let mut from = [10.0f32, 10.0, 2.0];
    for c in corners {
        let c = c.map(|x| x as f32);
        // Setpoints along the edge at 0.5 m/s, then 2 s at the corner.
        let t0 = s.t();
        let len = dist(from.map(f64::from), c);
        let dur = len / 0.5;
        let end = t0 + dur + 2.0;
        let mut k = 0u64;
        while s.t() < end {
            let a = ((s.t() - t0) / dur).clamp(0.0, 1.0) as f32;
            let sp = [0, 1, 2].map(|i| from[i] + a * (c[i] - from[i]));
            if k.is_multiple_of(4) {
                s.setpoint(sp);
            }
            s.tick();
            k += 1;
            // Distance from the straight path between the corners.
            let p = s.position();
            let d = point_segment(p, from, c);
            max_dev = max_dev.max(d);
            let e = s.ap.estimate().unwrap().position;
            est_sq += (0..3).map(|i| (e[i] - p[i]).powi(2)).sum::<f64>();
            n += 1.0;
        }
        from = c;
    }
    let rms = (est_sq / n).sqrt();
    let log = s.ap.flight_log().clone();
    eprintln!(
        "ekf2 square: max deviation from the path {max_dev:.3} m, estimate error RMS {rms:.4} m; \
         log: ev fused {} rejected {}, range fused {} rejected {}, xy error max {:.3} RMS {:.4} m, z RMS {:.4} m",
        log.ev_fused,
        log.ev_rejected,
        log.range_fused,
        log.range_rejected,
        log.max_position_error_xy,
        log.rms_position_error_xy,
        log.rms_position_error_z
    );
    assert!(max_dev <= 0.15, "max deviation {max_dev:.3} m");
    assert!(rms < 0.05, "estimate error RMS {rms:.4} m");
    assert_eq!(s.ap.mode(), Mode::Offboard);
    assert!(log.failsafes.is_empty(), "{:?}", log.failsafes);
    assert!(log.ev_fused > 500 && log.range_fused > 500);
}

fn point_segment(p: [f64; 3], a: [f32; 3], b: [f32; 3]) -> f64 {
    let a = a.map(f64::from);
    let b = b.map(f64::from);
    let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let l2: f64 = ab.iter().map(|x| x * x).sum();
    let t = if l2 > 0.0 {
        ((0..3).map(|i| (p[i] - a[i]) * ab[i]).sum::<f64>() / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (0..3)
        .map(|i| (p[i] - a[i] - t * ab[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn ekf2_vision_loss_in_flight_triggers_position_loss_and_lands() {
    let mut s = ekf2(22);
    let z_ground = s.position()[2];
    s.take_off_to([10.0, 10.0, 2.0]);
    s.ev.as_mut().unwrap().on = false;
    let t_loss = s.t();
    let mut land_at = None;
    s.run(20.0, Some([10.0, 10.0, 2.0]), |s| {
        if land_at.is_none() && s.ap.mode() == Mode::Land {
            land_at = Some(s.t());
        }
    });
    let log = s.ap.flight_log().clone();
    let land = land_at.expect("position-loss failsafe") - t_loss;
    eprintln!(
        "ekf2 EV loss: land after {land:.2} s, end at {:?}, log {:?}",
        s.position(),
        log
    );
    assert_eq!(log.failsafes, vec!["position_loss"]);
    // Counted from the last sample's capture time (up to 33 ms + latency before the loss).
    assert!((4.9..5.1).contains(&land), "land after {land:.3} s");
    assert!(!s.ap.armed(), "disarmed after landing");
    assert!(log.landed);
    assert!((s.position()[2] - z_ground).abs() < 0.02);
    let v = s.arena.drone_state().unwrap().1;
    assert!(v.iter().all(|x| x.abs() < 0.1), "at rest {v:?}");
    assert!(s.arena.score().crashes == 0);
}

#[test]
fn re_armed_after_a_landing_it_gets_the_preflight_time_again() {
    // PX4's auto-disarm timers run per arming: after a flight and a landing (auto-disarm
    // 2 s later), a re-armed vehicle on the ground has COM_DISARM_PRFLT (10 s) to take off.
    // Before the fix the landing's timer carried over and it disarmed in the same tick, so
    // a mission re-arming after a landing looped arm/disarm every tick.
    let mut s = Sim::new(13);
    s.take_off_to([10.0, 10.0, 2.0]);
    assert_eq!(
        s.command(MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    s.run(12.0, None, |_| {});
    assert!(!s.ap.armed(), "auto-disarmed after the landing");
    assert_eq!(
        s.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    s.run(5.0, None, |_| {});
    assert!(
        s.ap.armed(),
        "re-armed 5 s ago without taking off: still armed"
    );
    s.run(5.5, None, |_| {});
    assert!(
        !s.ap.armed(),
        "10 s after re-arming without a take-off: disarmed"
    );
}
