//! A PX4-like simulated autopilot: what `arena_sim` runs in PX4's place, speaking MAVLink.
//!
//! Pure: MAVLink messages and the vehicle state in, motor commands and MAVLink messages out;
//! the caller owns the transports (UDP like PX4 SITL, or the in-process link of `m7 sim`).
//!
//! - Modes (PX4 custom modes in HEARTBEAT `custom_mode`): disarmed, HOLD (`AUTO.LOITER`),
//!   POSCTL (no sticks: the same as hold), TAKEOFF (`AUTO.TAKEOFF`), LAND (`AUTO.LAND`),
//!   OFFBOARD.
//! - Commands (COMMAND_LONG, answered with COMMAND_ACK on the link they came from):
//!   ARM_DISARM (arming checks: estimate valid, level, inside the field; disarm refused in
//!   the air unless forced with 21196), DO_SET_MODE, NAV_TAKEOFF, NAV_LAND, REQUEST_MESSAGE,
//!   REQUEST_AUTOPILOT_CAPABILITIES, SET_MESSAGE_INTERVAL; anything else: UNSUPPORTED.
//! - Offboard: SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, type mask honoured).
//!   OFFBOARD is refused unless setpoints arrived within `offboard_loss_timeout`; losing them
//!   for that long (PX4 `COM_OF_LOSS_T`) switches to hold, and after `offboard_loss_land_delay`
//!   in that failsafe hold, to land.
//! - Geofence: more than `geofence_margin` outside the field → land.
//! - Land detector; auto-disarm 2 s after landing (`COM_DISARM_LAND`) and 10 s after arming
//!   without taking off (`COM_DISARM_PRFLT`).
//! - Estimator (`estimator` in `[autopilot]`): `"truth"` replaces PX4's EKF2 by the
//!   simulator's true position, velocity and attitude (valid `estimator_init` after boot; the
//!   rate loop closes on the simulated gyroscope, noise and bias included; ODOMETRY is only
//!   counted). `"ekf2"`: everything that acts (controller, land detector, geofence, arming
//!   checks, hold setpoints, LOCAL_POSITION_NED, ATTITUDE_QUATERNION) uses
//!   [`crate::estimator::Ekf2`], which propagates on the IMU, fuses external-vision ODOMETRY
//!   (converted at [`ev_from_odometry`], with its delay) and the rangefinder; the rate loop
//!   closes on the bias-corrected gyroscope. Without a valid position estimate arming,
//!   OFFBOARD, TAKEOFF, HOLD and POSCTL are refused; in the air, losing it (no EV fused for
//!   `noaid_timeout`) is the `position_loss` failsafe: land, level, on the rangefinder and
//!   the IMU.
//! - Telemetry per link at PX4-like rates: HEARTBEAT, HIGHRES_IMU, ATTITUDE_QUATERNION,
//!   LOCAL_POSITION_NED, DISTANCE_SENSOR, EXTENDED_SYS_STATE, SYS_STATUS (simulated battery),
//!   STATUSTEXT on mode changes and refusals, AUTOPILOT_VERSION on request, TIMESYNC replies.

use crate::control::{self, Controller, Target};
use crate::estimator::{Ekf2, Estimate, EstimatorKind, EvSample, ImuSample};
pub use crate::params::AutopilotParams;
use crate::params::VehicleParams;
use mavlink::dialects::common::*;
use msgs::frames;

/// PX4 custom main modes (`px4_custom_mode.h`).
pub mod px4_mode {
    /// Manual.
    pub const MANUAL: u8 = 1;
    /// Altitude control.
    pub const ALTCTL: u8 = 2;
    /// Position control.
    pub const POSCTL: u8 = 3;
    /// Auto (sub modes below).
    pub const AUTO: u8 = 4;
    /// Acro.
    pub const ACRO: u8 = 5;
    /// Offboard.
    pub const OFFBOARD: u8 = 6;
    /// Stabilized.
    pub const STABILIZED: u8 = 7;
    /// Auto sub mode take-off.
    pub const AUTO_TAKEOFF: u8 = 2;
    /// Auto sub mode loiter (hold).
    pub const AUTO_LOITER: u8 = 3;
    /// Auto sub mode land.
    pub const AUTO_LAND: u8 = 6;

    /// HEARTBEAT `custom_mode` of a main and sub mode.
    pub fn custom_mode(main: u8, sub: u8) -> u32 {
        (u32::from(main) << 16) | (u32::from(sub) << 24)
    }
}

/// The force-disarm magic number of MAV_CMD_COMPONENT_ARM_DISARM's param2.
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;

/// Flight modes of the simulated autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Position hold (`AUTO.LOITER`).
    Hold,
    /// Position control without sticks (`POSCTL`): holds like [`Mode::Hold`].
    Position,
    /// Climb to the take-off altitude, then hold (`AUTO.TAKEOFF`).
    Takeoff,
    /// Descend and disarm (`AUTO.LAND`).
    Land,
    /// Follow the companion's setpoints (`OFFBOARD`).
    Offboard,
}

impl Mode {
    /// PX4's main and sub mode.
    pub fn px4(self) -> (u8, u8) {
        match self {
            Mode::Hold => (px4_mode::AUTO, px4_mode::AUTO_LOITER),
            Mode::Position => (px4_mode::POSCTL, 0),
            Mode::Takeoff => (px4_mode::AUTO, px4_mode::AUTO_TAKEOFF),
            Mode::Land => (px4_mode::AUTO, px4_mode::AUTO_LAND),
            Mode::Offboard => (px4_mode::OFFBOARD, 0),
        }
    }

    /// m7's [`msgs::flight_mode`] value.
    pub fn flight_mode(self) -> u8 {
        match self {
            Mode::Hold => msgs::flight_mode::HOLD,
            Mode::Position => msgs::flight_mode::POSITION,
            Mode::Takeoff => msgs::flight_mode::TAKEOFF,
            Mode::Land => msgs::flight_mode::LAND,
            Mode::Offboard => msgs::flight_mode::OFFBOARD,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Mode::Hold => "Hold",
            Mode::Position => "Position",
            Mode::Takeoff => "Takeoff",
            Mode::Land => "Land",
            Mode::Offboard => "Offboard",
        }
    }

    /// The mode of a DO_SET_MODE's main and sub mode, if supported.
    pub fn from_px4(main: u8, sub: u8) -> Option<Mode> {
        match (main, sub) {
            (px4_mode::AUTO, px4_mode::AUTO_LOITER) => Some(Mode::Hold),
            (px4_mode::AUTO, px4_mode::AUTO_TAKEOFF) => Some(Mode::Takeoff),
            (px4_mode::AUTO, px4_mode::AUTO_LAND) => Some(Mode::Land),
            (px4_mode::POSCTL, _) => Some(Mode::Position),
            (px4_mode::OFFBOARD, _) => Some(Mode::Offboard),
            _ => None,
        }
    }
}

/// The kind of a MAVLink link, which sets its default stream rates (PX4's `onboard` and
/// `normal` mavlink modes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkKind {
    /// The companion computer (PX4 SITL: UDP 14580 ↔ 14540).
    Onboard,
    /// A ground station (PX4 SITL: UDP 18570 → 14550).
    Gcs,
}

/// Message ids of the streams, in the order they are sent within a tick.
const STREAMS: [u32; 7] = [0, 105, 31, 32, 132, 245, 1];

fn default_interval_us(kind: LinkKind, id: u32) -> i64 {
    let hz = match (kind, id) {
        (_, 0) => 1.0,
        (LinkKind::Onboard, 105) => 50.0,
        (LinkKind::Onboard, 31) => 50.0,
        (LinkKind::Onboard, 32) => 50.0,
        (LinkKind::Onboard, 132) => 50.0,
        (LinkKind::Onboard, 245) => 5.0,
        (LinkKind::Onboard, 1) => 5.0,
        (LinkKind::Gcs, 105) => 0.0,
        (LinkKind::Gcs, 31) => 10.0,
        (LinkKind::Gcs, 32) => 10.0,
        (LinkKind::Gcs, 132) => 5.0,
        (LinkKind::Gcs, 245) => 1.0,
        (LinkKind::Gcs, 1) => 1.0,
        _ => 0.0,
    };
    if hz > 0.0 { (1e6 / hz) as i64 } else { -1 }
}

struct Link {
    kind: LinkKind,
    /// Per stream: interval `[us]` (−1 off) and next due time `[ns]`.
    streams: Vec<(u32, i64, u64)>,
    out: Vec<MavMessage>,
}

/// What the autopilot measures this tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sensors {
    /// True state from the simulator (the EKF2 stand-in), world ENU / body FLU.
    pub state: control::State,
    /// Newest accelerometer sample, body FLU `[m/s^2]` (HIGHRES_IMU).
    pub accel: [f64; 3],
    /// A new rangefinder reading this tick `[m]` (NaN: no return).
    pub range: Option<f32>,
    /// Sample time of a new IMU sample this tick (`accel` and `state.rates` are then that
    /// sample) `[ns]`; `None`: no new sample.
    pub imu_stamp_ns: Option<u64>,
}

impl Sensors {
    /// The autopilot's measurements in the simulator: the true state with the rates of the
    /// newest gyroscope sample (`imu`, else the previous one), and a new range reading.
    pub fn from_sim(
        truth: &msgs::DroneTruth,
        imu: Option<&msgs::Imu>,
        range: Option<&msgs::Range>,
        previous: &Sensors,
    ) -> Sensors {
        let d = |a: [f32; 3]| a.map(f64::from);
        Sensors {
            state: control::State {
                position: d(truth.position),
                velocity: d(truth.velocity),
                orientation: truth.orientation.map(f64::from),
                rates: imu.map_or(previous.state.rates, |i| d(i.gyro)),
            },
            accel: imu.map_or(previous.accel, |i| d(i.accel)),
            range: range.map(|r| r.distance),
            imu_stamp_ns: imu.map(|i| i.header.stamp_ns),
        }
    }
}

/// What the autopilot did over the run (for summaries and tests).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlightLog {
    /// The vehicle left the ground at least once.
    pub took_off: bool,
    /// It landed (in the land detector's sense) after a take-off.
    pub landed: bool,
    /// Highest altitude above the home position `[m]`.
    pub max_altitude: f64,
    /// Time spent in the air `[s]`.
    pub flight_seconds: f64,
    /// Failsafes triggered, in order (`offboard_loss`, `geofence`, ...).
    pub failsafes: Vec<String>,
    /// Mode changes, `(time [s], mode name)`.
    pub modes: Vec<(f64, String)>,
    /// Force-disarms received.
    pub force_disarms: u32,
    /// ODOMETRY messages received (external vision).
    pub odometry_received: u64,
    /// The estimator the autopilot acts on (`"truth"`, `"ekf2"`).
    pub estimator: String,
    /// EV samples fused (ekf2).
    pub ev_fused: u64,
    /// EV samples rejected: innovation gate, too old, before initialisation (ekf2).
    pub ev_rejected: u64,
    /// ODOMETRY messages skipped: NaN position, unsupported frame (ekf2).
    pub ev_invalid: u64,
    /// Rangefinder readings fused (ekf2).
    pub range_fused: u64,
    /// Rangefinder readings rejected by the gate or the tilt limit (ekf2).
    pub range_rejected: u64,
    /// IMU samples skipped for NaN or infinite values (ekf2).
    pub imu_invalid: u64,
    /// Estimator position / yaw resets (ekf2).
    pub estimator_resets: u64,
    /// Largest horizontal error of the estimated position against the truth in the air
    /// (ekf2) `[m]`.
    pub max_position_error_xy: f64,
    /// RMS of that error in the air (ekf2) `[m]`.
    pub rms_position_error_xy: f64,
    /// RMS of the vertical error in the air (ekf2) `[m]`.
    pub rms_position_error_z: f64,
}

/// The simulated autopilot.
pub struct Autopilot {
    p: AutopilotParams,
    v: VehicleParams,
    field: f64,
    ctl: Controller,
    links: Vec<Link>,
    t_ns: u64,
    dt: f64,
    takeoff_altitude: f64,
    mode: Mode,
    armed: bool,
    armed_at_ns: u64,
    landed: bool,
    landed_since_ns: Option<u64>,
    /// Took off since the last arming (PX4's auto-disarm timers run per arming: a vehicle
    /// re-armed on the ground gets `disarm_preflight` to take off again).
    flew_since_arm: bool,
    home: [f64; 3],
    hold_sp: [f64; 3],
    yaw_sp: f64,
    land_xy: [f64; 2],
    offboard: Option<OffboardSetpoint>,
    last_setpoint_ns: Option<u64>,
    failsafe_hold_since: Option<u64>,
    sensors: Sensors,
    last_range: f32,
    range_new: bool,
    commands: [f64; 4],
    last_output: control::Output,
    battery_used_ah: f64,
    log: FlightLog,
    /// The EKF2-like estimator (`estimator = "ekf2"`).
    ekf: Option<Ekf2>,
    /// The state everything acts on: the truth or the estimate.
    acting: control::State,
    /// The estimator's last output (default with `"truth"`).
    estimate: Estimate,
    /// ODOMETRY messages in an unsupported frame.
    ev_unsupported: u64,
    /// The position-loss failsafe fired in this flight (cleared at arming).
    position_lost: bool,
    /// Sums of squared horizontal / vertical estimate errors in the air and their count.
    err_sq: (f64, f64, u64),
}

/// An offboard setpoint, converted to ENU; `None` = ignored by the type mask.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OffboardSetpoint {
    position: [Option<f64>; 3],
    velocity: [Option<f64>; 3],
    acceleration: [Option<f64>; 3],
    yaw: Option<f64>,
    yaw_rate: Option<f64>,
}

fn finite(x: f32) -> Option<f64> {
    x.is_finite().then_some(f64::from(x))
}

impl Autopilot {
    /// An autopilot for `vehicle` in a field of `field_size` `[m]`, with one link per entry
    /// of `links` (index = the `link` argument of the other methods).
    pub fn new(
        params: AutopilotParams,
        vehicle: &VehicleParams,
        field_size: f64,
        links: &[LinkKind],
    ) -> Autopilot {
        let takeoff_altitude = params.takeoff_altitude;
        let ekf = (params.estimator == EstimatorKind::Ekf2).then(|| Ekf2::new(params.ekf2.clone()));
        let log = FlightLog {
            estimator: params.estimator.name().to_string(),
            ..Default::default()
        };
        Autopilot {
            ekf,
            acting: control::State::default(),
            estimate: Estimate::default(),
            ev_unsupported: 0,
            position_lost: false,
            err_sq: (0.0, 0.0, 0),
            ctl: Controller::new(params.control.clone(), &vehicle.airframe),
            p: params,
            v: vehicle.clone(),
            field: field_size,
            links: links
                .iter()
                .map(|&kind| Link {
                    kind,
                    streams: STREAMS
                        .iter()
                        .map(|&id| (id, default_interval_us(kind, id), 0))
                        .collect(),
                    out: Vec::new(),
                })
                .collect(),
            t_ns: 0,
            dt: 0.0,
            takeoff_altitude,
            mode: Mode::Hold,
            armed: false,
            armed_at_ns: 0,
            landed: true,
            landed_since_ns: Some(0),
            flew_since_arm: false,
            home: [0.0; 3],
            hold_sp: [0.0; 3],
            yaw_sp: 0.0,
            land_xy: [0.0; 2],
            offboard: None,
            last_setpoint_ns: None,
            failsafe_hold_since: None,
            sensors: Sensors::default(),
            last_range: f32::NAN,
            range_new: false,
            commands: [0.0; 4],
            last_output: control::Output::default(),
            battery_used_ah: 0.0,
            log,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The land detector's state.
    pub fn landed(&self) -> bool {
        self.landed
    }

    /// What happened so far.
    pub fn flight_log(&self) -> &FlightLog {
        &self.log
    }

    /// The last controller output (setpoints of the inner loops).
    pub fn last_output(&self) -> &control::Output {
        &self.last_output
    }

    /// The normalised motor commands of the last step, in [0, 1].
    pub fn motor_commands(&self) -> [f64; 4] {
        self.commands
    }

    /// Takes the messages queued for `link` (replies, telemetry, status texts).
    pub fn take_outgoing(&mut self, link: usize) -> Vec<MavMessage> {
        self.links
            .get_mut(link)
            .map(|l| std::mem::take(&mut l.out))
            .unwrap_or_default()
    }

    /// The estimator's last output (`None` with `estimator = "truth"`).
    pub fn estimate(&self) -> Option<&Estimate> {
        self.ekf.as_ref().map(|_| &self.estimate)
    }

    /// The state the controller and the checks act on (the truth or the estimate).
    pub fn acting_state(&self) -> &control::State {
        &self.acting
    }

    fn estimate_valid(&self) -> bool {
        self.t_ns as f64 * 1e-9 >= self.p.estimator_init
            && self.acting.position.iter().all(|x| x.is_finite())
            && self.acting.rates.iter().all(|x| x.is_finite())
            && self.position_valid()
    }

    /// Horizontal position and height valid (always with `"truth"`).
    fn position_valid(&self) -> bool {
        self.ekf.is_none()
            || (self.estimate.attitude_valid
                && self.estimate.position_valid
                && self.estimate.height_valid)
    }

    fn text(&mut self, severity: MavSeverity, text: &str) {
        let msg = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
            ..Default::default()
        });
        for l in &mut self.links {
            l.out.push(msg.clone());
        }
    }

    fn set_mode(&mut self, mode: Mode) {
        if mode == self.mode {
            return;
        }
        let s = &self.acting;
        match mode {
            Mode::Hold | Mode::Position => {
                self.hold_sp = s.position;
                if self.landed {
                    self.hold_sp[2] = self.home[2];
                }
            }
            Mode::Land => self.land_xy = [s.position[0], s.position[1]],
            Mode::Takeoff => {
                self.hold_sp = [
                    s.position[0],
                    s.position[1],
                    self.home[2] + self.takeoff_altitude,
                ]
            }
            Mode::Offboard => {}
        }
        if mode != Mode::Hold {
            self.failsafe_hold_since = None;
        }
        self.yaw_sp = control::yaw_of(s.orientation);
        self.mode = mode;
        self.log
            .modes
            .push((self.t_ns as f64 * 1e-9, mode.name().to_string()));
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("Mode: {}", mode.name()),
        );
    }

    fn failsafe(&mut self, what: &str, mode: Mode, text: &str) {
        self.log.failsafes.push(what.to_string());
        self.text(MavSeverity::MAV_SEVERITY_CRITICAL, text);
        self.set_mode(mode);
        if what == "offboard_loss" {
            self.failsafe_hold_since = Some(self.t_ns);
        }
    }

    fn disarm(&mut self, why: &str) {
        if self.armed {
            self.armed = false;
            self.ctl.reset();
            self.text(
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("Disarmed by {why}"),
            );
        }
    }

    fn setpoint_fresh(&self) -> bool {
        self.last_setpoint_ns.is_some_and(|t| {
            (self.t_ns.saturating_sub(t)) as f64 * 1e-9 <= self.p.offboard_loss_timeout
        })
    }

    /// Handles one message received on `link` at the current time.
    pub fn handle_message(&mut self, link: usize, header: &mavlink::MavHeader, msg: &MavMessage) {
        match msg {
            MavMessage::COMMAND_LONG(c) => {
                if c.target_system != 0 && c.target_system != self.p.system_id {
                    return;
                }
                let (result, param2) = self.command(link, c);
                if let Some(l) = self.links.get_mut(link) {
                    l.out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: c.command,
                        result,
                        result_param2: param2,
                        target_system: header.system_id as u8,
                        target_component: header.component_id,
                        ..Default::default()
                    }));
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                if sp.target_system != 0 && sp.target_system != self.p.system_id {
                    return;
                }
                if sp.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
                    self.text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Offboard: only MAV_FRAME_LOCAL_NED setpoints are supported",
                    );
                    return;
                }
                let m = sp.type_mask;
                let ign = |flag: PositionTargetTypemask| m.contains(flag);
                use PositionTargetTypemask as T;
                let pos_ned = [
                    (!ign(T::POSITION_TARGET_TYPEMASK_X_IGNORE)).then_some(sp.x),
                    (!ign(T::POSITION_TARGET_TYPEMASK_Y_IGNORE)).then_some(sp.y),
                    (!ign(T::POSITION_TARGET_TYPEMASK_Z_IGNORE)).then_some(sp.z),
                ];
                let vel_ned = [
                    (!ign(T::POSITION_TARGET_TYPEMASK_VX_IGNORE)).then_some(sp.vx),
                    (!ign(T::POSITION_TARGET_TYPEMASK_VY_IGNORE)).then_some(sp.vy),
                    (!ign(T::POSITION_TARGET_TYPEMASK_VZ_IGNORE)).then_some(sp.vz),
                ];
                let acc_ned = [
                    (!ign(T::POSITION_TARGET_TYPEMASK_AX_IGNORE)).then_some(sp.afx),
                    (!ign(T::POSITION_TARGET_TYPEMASK_AY_IGNORE)).then_some(sp.afy),
                    (!ign(T::POSITION_TARGET_TYPEMASK_AZ_IGNORE)).then_some(sp.afz),
                ];
                // NED (x north, y east, z down) → ENU: (x, y, z)_ENU = (y, x, −z)_NED.
                let enu = |a: [Option<f32>; 3]| {
                    [
                        a[1].and_then(finite),
                        a[0].and_then(finite),
                        a[2].and_then(finite).map(|z| -z),
                    ]
                };
                self.offboard = Some(OffboardSetpoint {
                    position: enu(pos_ned),
                    velocity: enu(vel_ned),
                    acceleration: enu(acc_ned),
                    yaw: (!ign(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE))
                        .then_some(sp.yaw)
                        .and_then(finite)
                        .map(|y| f64::from(frames::yaw_ned_to_enu(y as f32))),
                    yaw_rate: (!ign(T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE))
                        .then_some(sp.yaw_rate)
                        .and_then(finite)
                        .map(|r| -r),
                });
                self.last_setpoint_ns = Some(self.t_ns);
            }
            MavMessage::TIMESYNC(ts) if ts.tc1 == 0 => {
                if let Some(l) = self.links.get_mut(link) {
                    l.out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: self.t_ns as i64,
                        ts1: ts.ts1,
                        target_system: header.system_id as u8,
                        target_component: header.component_id,
                    }));
                }
            }
            MavMessage::ODOMETRY(o) => {
                self.log.odometry_received += 1;
                let now = self.ekf.as_ref().map_or(self.t_ns, |e| e.time_ns());
                match (self.ekf.as_mut(), ev_from_odometry(o, now)) {
                    (Some(ekf), Some(ev)) => {
                        ekf.fuse_ev(&ev);
                    }
                    (Some(_), None) => self.ev_unsupported += 1,
                    (None, _) => {}
                }
            }
            _ => {}
        }
    }

    fn command(&mut self, link: usize, c: &COMMAND_LONG_DATA) -> (MavResult, i32) {
        use MavCmd::*;
        use MavResult::*;
        match c.command {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.param1 >= 0.5 {
                    (self.try_arm(), 0)
                } else if c.param2 == FORCE_DISARM_MAGIC {
                    self.log.force_disarms += 1;
                    self.disarm("force-disarm (kill)");
                    (MAV_RESULT_ACCEPTED, 0)
                } else if !self.landed && self.armed {
                    self.text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Disarming denied: not landed",
                    );
                    (MAV_RESULT_DENIED, 0)
                } else {
                    self.disarm("command");
                    (MAV_RESULT_ACCEPTED, 0)
                }
            }
            MAV_CMD_DO_SET_MODE => {
                let custom = (c.param1 as u32) & 1 != 0;
                let Some(mode) = Mode::from_px4(c.param2 as u8, c.param3 as u8).filter(|_| custom)
                else {
                    self.text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Mode change denied: unsupported mode",
                    );
                    return (MAV_RESULT_UNSUPPORTED, 0);
                };
                self.request_mode(mode)
            }
            MAV_CMD_NAV_TAKEOFF => {
                // m7 has no global frame: param7 is the altitude above home [m]; NaN or
                // none = the configured take-off altitude (PX4's MIS_TAKEOFF_ALT).
                self.takeoff_altitude = if c.param7.is_finite() && c.param7 > 0.0 {
                    f64::from(c.param7)
                } else {
                    self.p.takeoff_altitude
                };
                self.request_mode(Mode::Takeoff)
            }
            MAV_CMD_NAV_LAND => self.request_mode(Mode::Land),
            MAV_CMD_REQUEST_MESSAGE => {
                let id = c.param1 as u32;
                match self.build(id) {
                    Some(m) => {
                        if let Some(l) = self.links.get_mut(link) {
                            l.out.push(m);
                        }
                        (MAV_RESULT_ACCEPTED, 0)
                    }
                    None => (MAV_RESULT_DENIED, 0),
                }
            }
            // Deprecated since 2019, still sent by older ground stations.
            #[allow(deprecated)]
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                let m = self.build(148);
                if let (Some(l), Some(m)) = (self.links.get_mut(link), m) {
                    l.out.push(m);
                }
                (MAV_RESULT_ACCEPTED, 0)
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.param1 as u32;
                let Some(l) = self.links.get_mut(link) else {
                    return (MAV_RESULT_FAILED, 0);
                };
                let kind = l.kind;
                match l.streams.iter_mut().find(|s| s.0 == id) {
                    Some(s) => {
                        s.1 = match c.param2 {
                            0.0 => default_interval_us(kind, id),
                            x if x < 0.0 => -1,
                            x => x as i64,
                        };
                        s.2 = self.t_ns;
                        (MAV_RESULT_ACCEPTED, 0)
                    }
                    None => (MAV_RESULT_DENIED, 0),
                }
            }
            _ => (MAV_RESULT_UNSUPPORTED, 0),
        }
    }

    fn request_mode(&mut self, mode: Mode) -> (MavResult, i32) {
        use MavResult::*;
        match mode {
            Mode::Offboard if !self.setpoint_fresh() => {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available: no setpoint stream",
                );
                (MAV_RESULT_TEMPORARILY_REJECTED, 0)
            }
            Mode::Offboard | Mode::Takeoff | Mode::Hold | Mode::Position
                if !self.position_valid() =>
            {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!(
                        "Switching to {} is currently not available: no valid local position",
                        mode.name()
                    ),
                );
                (MAV_RESULT_TEMPORARILY_REJECTED, 0)
            }
            Mode::Takeoff if !self.armed => {
                self.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Takeoff denied: disarmed",
                );
                (MAV_RESULT_TEMPORARILY_REJECTED, 0)
            }
            _ => {
                self.set_mode(mode);
                (MAV_RESULT_ACCEPTED, 0)
            }
        }
    }

    fn try_arm(&mut self) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        let s = self.acting;
        let refuse = if !self.estimate_valid() {
            Some("Arming denied: no valid state estimate")
        } else if control::tilt_of(s.orientation).to_degrees() > self.p.max_arm_tilt_deg {
            Some("Arming denied: vehicle not level")
        } else if !self.inside_fence(&s.position) {
            Some("Arming denied: outside the geofence")
        } else if self.mode == Mode::Land {
            Some("Arming denied: in Land mode")
        } else {
            None
        };
        if let Some(why) = refuse {
            self.text(MavSeverity::MAV_SEVERITY_CRITICAL, why);
            return MavResult::MAV_RESULT_DENIED;
        }
        self.armed = true;
        self.position_lost = false;
        self.armed_at_ns = self.t_ns;
        self.flew_since_arm = false;
        self.home = s.position;
        self.hold_sp = s.position;
        self.yaw_sp = control::yaw_of(s.orientation);
        self.ctl.reset();
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Armed by command");
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn inside_fence(&self, p: &[f64; 3]) -> bool {
        let m = self.p.geofence_margin;
        p[0] >= -m && p[0] <= self.field + m && p[1] >= -m && p[1] <= self.field + m
    }

    /// One control step at time `t_ns` `[ns]` with this tick's measurements; returns the
    /// motor commands (all 0 when disarmed) and queues the telemetry due.
    pub fn step(&mut self, t_ns: u64, sensors: &Sensors) -> ([f64; 4], bool) {
        let dt = t_ns.saturating_sub(self.t_ns) as f64 * 1e-9;
        self.t_ns = t_ns;
        self.dt = dt;
        self.sensors = *sensors;
        if let Some(r) = sensors.range {
            self.last_range = r;
            self.range_new = true;
        }
        let s = self.update_estimate(sensors);
        if !self.armed {
            self.landed = true;
            self.home = s.position;
        }
        // Land detector: near home height, slow, for 0.3 s (in the air: well above it).
        let height = s.position[2] - self.home[2];
        let slow = s.velocity.iter().map(|v| v * v).sum::<f64>().sqrt() < 0.25;
        if self.armed {
            if self.landed {
                if height > 0.15 {
                    self.landed = false;
                    self.landed_since_ns = None;
                    self.log.took_off = true;
                    self.flew_since_arm = true;
                }
            } else if height < 0.08 && slow {
                let since = *self.landed_since_ns.get_or_insert(t_ns);
                if t_ns - since >= 300_000_000 {
                    self.landed = true;
                    self.log.landed = true;
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                }
            } else {
                self.landed_since_ns = None;
            }
            if !self.landed {
                self.log.flight_seconds += dt;
                self.log.max_altitude = self.log.max_altitude.max(height);
            }
        }
        // Failsafes and automatic disarming.
        if self.armed {
            if self.mode == Mode::Offboard && !self.setpoint_fresh() {
                self.failsafe(
                    "offboard_loss",
                    Mode::Hold,
                    "Failsafe: offboard setpoints lost, holding",
                );
            }
            if let Some(since) = self.failsafe_hold_since
                && self.mode == Mode::Hold
                && (t_ns - since) as f64 * 1e-9 >= self.p.offboard_loss_land_delay
            {
                self.failsafe_hold_since = None;
                self.failsafe(
                    "offboard_loss_land",
                    Mode::Land,
                    "Failsafe: no offboard setpoints, landing",
                );
            }
            if self.ekf.is_some() && !self.landed && !self.position_valid() && !self.position_lost {
                self.position_lost = true;
                self.failsafe(
                    "position_loss",
                    Mode::Land,
                    "Failsafe: no local position, landing",
                );
            }
            if !self.landed
                && self.position_valid()
                && !self.inside_fence(&s.position)
                && self.mode != Mode::Land
            {
                self.failsafe("geofence", Mode::Land, "Geofence violated: landing");
            }
            if self.mode == Mode::Takeoff && height >= self.takeoff_altitude - 0.1 {
                self.set_mode(Mode::Hold);
            }
            let since_land = self
                .landed_since_ns
                .map_or(0.0, |t| (t_ns - t) as f64 * 1e-9);
            if self.landed && self.flew_since_arm && since_land >= self.p.disarm_after_land {
                self.disarm("auto-disarm after landing");
                if self.mode == Mode::Land {
                    self.set_mode(Mode::Hold);
                }
            } else if self.landed
                && !self.flew_since_arm
                && (t_ns - self.armed_at_ns) as f64 * 1e-9 >= self.p.disarm_preflight
            {
                self.disarm("auto-disarm: no take-off");
            }
        }
        // Control.
        let out = if !self.armed {
            self.ctl.reset();
            control::Output::default()
        } else {
            let target = self.target();
            let wants_up = target.position[2].is_some_and(|z| z > self.home[2] + 0.1)
                || target.velocity[2].is_some_and(|v| v > 0.05)
                || target.acceleration[2].is_some_and(|a| a > 0.0);
            if self.landed && (!wants_up || self.mode == Mode::Land) {
                self.ctl.idle()
            } else {
                self.ctl.step(&target, &s, dt.max(1e-4))
            }
        };
        self.commands = if self.armed { out.commands } else { [0.0; 4] };
        self.last_output = out;
        // Battery.
        let thrust: f64 = out.thrust.iter().sum();
        self.battery_used_ah += thrust * self.p.battery_current_per_newton * dt / 3600.0;
        self.telemetry();
        (self.commands, self.armed)
    }

    /// Runs the estimator on this tick's measurements (ekf2) and returns the state to act on.
    fn update_estimate(&mut self, sensors: &Sensors) -> control::State {
        let Some(ekf) = self.ekf.as_mut() else {
            self.acting = sensors.state;
            return self.acting;
        };
        ekf.set_in_air(self.armed && !self.landed);
        if let Some(t) = sensors.imu_stamp_ns {
            ekf.predict(&ImuSample {
                t_ns: t,
                accel: sensors.accel,
                gyro: sensors.state.rates,
            });
        }
        if let Some(r) = sensors.range {
            ekf.fuse_range(f64::from(r));
        }
        let e = ekf.estimate();
        let st = ekf.stats();
        self.estimate = e;
        self.acting = control::State {
            position: e.position,
            velocity: e.velocity,
            orientation: e.orientation,
            rates: e.rates,
        };
        let l = &mut self.log;
        l.ev_fused = st.ev_fused;
        l.ev_rejected = st.ev_rejected;
        l.ev_invalid = st.ev_invalid + self.ev_unsupported;
        l.range_fused = st.range_fused;
        l.range_rejected = st.range_rejected;
        l.imu_invalid = st.imu_invalid;
        l.estimator_resets = st.resets;
        let truth = sensors.state.position;
        if self.armed && !self.landed && truth.iter().all(|x| x.is_finite()) {
            let exy = (e.position[0] - truth[0]).hypot(e.position[1] - truth[1]);
            let ez = e.position[2] - truth[2];
            self.err_sq.0 += exy * exy;
            self.err_sq.1 += ez * ez;
            self.err_sq.2 += 1;
            let n = self.err_sq.2 as f64;
            l.max_position_error_xy = l.max_position_error_xy.max(exy);
            l.rms_position_error_xy = (self.err_sq.0 / n).sqrt();
            l.rms_position_error_z = (self.err_sq.1 / n).sqrt();
        }
        self.acting
    }

    fn target(&mut self) -> Target {
        let s = self.acting;
        let hold = |p: [f64; 3], yaw: f64| Target {
            position: p.map(Some),
            yaw,
            ..Default::default()
        };
        match self.mode {
            Mode::Hold | Mode::Position | Mode::Takeoff => hold(self.hold_sp, self.yaw_sp),
            // Without a position: descend level (no horizontal position or velocity loop).
            Mode::Land if !self.position_valid() => Target {
                acceleration: [Some(0.0), Some(0.0), None],
                velocity: [None, None, Some(-self.p.land_speed)],
                yaw: self.yaw_sp,
                ..Default::default()
            },
            Mode::Land => Target {
                position: [Some(self.land_xy[0]), Some(self.land_xy[1]), None],
                velocity: [None, None, Some(-self.p.land_speed)],
                yaw: self.yaw_sp,
                ..Default::default()
            },
            Mode::Offboard => {
                let Some(sp) = self.offboard else {
                    return hold(s.position, self.yaw_sp);
                };
                if let Some(y) = sp.yaw {
                    self.yaw_sp = y;
                } else if let Some(r) = sp.yaw_rate {
                    self.yaw_sp = control::wrap_pi(self.yaw_sp + r * self.dt);
                }
                let mut t = Target {
                    position: sp.position,
                    velocity: sp.velocity,
                    acceleration: sp.acceleration,
                    yaw: self.yaw_sp,
                    yaw_rate: sp.yaw_rate.unwrap_or(0.0),
                };
                // An axis with nothing set holds where it is.
                for i in 0..3 {
                    if t.position[i].is_none()
                        && t.velocity[i].is_none()
                        && t.acceleration[i].is_none()
                    {
                        t.position[i] = Some(s.position[i]);
                    }
                }
                t
            }
        }
    }

    fn custom_mode(&self) -> u32 {
        let (main, sub) = self.mode.px4();
        px4_mode::custom_mode(main, sub)
    }

    /// Builds the message with MAVLink id `id` from the current state, if this autopilot
    /// produces it.
    pub fn build(&self, id: u32) -> Option<MavMessage> {
        let s = &self.acting;
        let boot_ms = (self.t_ns / 1_000_000) as u32;
        let f = |a: [f64; 3]| a.map(|x| x as f32);
        Some(match id {
            0 => {
                let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
                if self.armed {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                if matches!(self.mode, Mode::Offboard) {
                    base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
                }
                if matches!(self.mode, Mode::Hold | Mode::Land | Mode::Takeoff) {
                    base |= MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
                        | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
                }
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: self.custom_mode(),
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                    base_mode: base,
                    system_status: if self.failsafe_hold_since.is_some() {
                        MavState::MAV_STATE_CRITICAL
                    } else if self.armed {
                        MavState::MAV_STATE_ACTIVE
                    } else {
                        MavState::MAV_STATE_STANDBY
                    },
                    mavlink_version: 3,
                })
            }
            105 => {
                let a = frames::flu_to_frd(f(self.sensors.accel));
                let g = frames::flu_to_frd(f(self.sensors.state.rates));
                use HighresImuUpdatedFlags as H;
                MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                    time_usec: self.t_ns / 1000,
                    xacc: a[0],
                    yacc: a[1],
                    zacc: a[2],
                    xgyro: g[0],
                    ygyro: g[1],
                    zgyro: g[2],
                    xmag: f32::NAN,
                    ymag: f32::NAN,
                    zmag: f32::NAN,
                    abs_pressure: f32::NAN,
                    diff_pressure: f32::NAN,
                    pressure_alt: f32::NAN,
                    temperature: 40.0,
                    fields_updated: H::HIGHRES_IMU_UPDATED_XACC
                        | H::HIGHRES_IMU_UPDATED_YACC
                        | H::HIGHRES_IMU_UPDATED_ZACC
                        | H::HIGHRES_IMU_UPDATED_XGYRO
                        | H::HIGHRES_IMU_UPDATED_YGYRO
                        | H::HIGHRES_IMU_UPDATED_ZGYRO
                        | H::HIGHRES_IMU_UPDATED_TEMPERATURE,
                    ..Default::default()
                })
            }
            31 => {
                let q = frames::attitude_enu_flu_to_ned_frd(s.orientation.map(|x| x as f32));
                let w = frames::flu_to_frd(f(s.rates));
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: boot_ms,
                    q1: q[3],
                    q2: q[0],
                    q3: q[1],
                    q4: q[2],
                    rollspeed: w[0],
                    pitchspeed: w[1],
                    yawspeed: w[2],
                    ..Default::default()
                })
            }
            32 => {
                let p = frames::enu_to_ned(f(s.position));
                let v = frames::enu_to_ned(f(s.velocity));
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: boot_ms,
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    vx: v[0],
                    vy: v[1],
                    vz: v[2],
                })
            }
            132 => {
                let r = self.last_range;
                let rf = &self.v.rangefinder;
                MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    time_boot_ms: boot_ms,
                    min_distance: (rf.min_range * 100.0) as u16,
                    max_distance: (rf.max_range * 100.0) as u16,
                    // MAVLink: UINT16_MAX = unknown / no return.
                    current_distance: if r.is_finite() {
                        (r * 100.0).round().clamp(0.0, 65534.0) as u16
                    } else {
                        u16::MAX
                    },
                    mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                    id: 0,
                    orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                    covariance: (rf.sigma * 100.0).powi(2).round().min(254.0) as u8,
                    horizontal_fov: 0.0,
                    vertical_fov: 0.0,
                    quaternion: [0.0; 4],
                    signal_quality: if r.is_finite() { 100 } else { 0 },
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: if !self.armed || self.landed {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                } else if self.mode == Mode::Land {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                } else if self.mode == Mode::Takeoff {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                } else {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                },
            }),
            1 => {
                let (v, remaining, current) = self.battery();
                use MavSysStatusSensor as S;
                let sensors = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_LASER_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_SENSOR_BATTERY;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 250,
                    voltage_battery: (v * 1000.0) as u16,
                    current_battery: (current * 100.0) as i16,
                    battery_remaining: (remaining * 100.0).round() as i8,
                    ..Default::default()
                })
            }
            148 => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                uid: 0x6d37_0000_0000_0001,
                // PX4 encodes major.minor.patch.type in bytes; 1.15.0 release (type 255).
                flight_sw_version: (1 << 24) | (15 << 16) | 255,
                flight_custom_version: *b"m7-sim\0\0",
                vendor_id: 0,
                product_id: 0,
                ..Default::default()
            }),
            _ => return None,
        })
    }

    /// Battery voltage `[V]`, remaining fraction and current `[A]`.
    fn battery(&self) -> (f64, f64, f64) {
        let remaining = (1.0 - self.battery_used_ah / self.p.battery_capacity).clamp(0.0, 1.0);
        let current =
            self.last_output.thrust.iter().sum::<f64>() * self.p.battery_current_per_newton;
        let cell = 3.5 + 0.7 * remaining;
        let v = f64::from(self.p.battery_cells) * cell - 0.01 * current;
        (v, remaining, current)
    }

    fn telemetry(&mut self) {
        let t = self.t_ns;
        for li in 0..self.links.len() {
            for si in 0..self.links[li].streams.len() {
                let (id, interval, due) = self.links[li].streams[si];
                if interval < 0 || t < due {
                    continue;
                }
                if id == 132 && !self.range_new && interval >= 20_000 {
                    continue;
                }
                let next = due + interval as u64 * 1000;
                self.links[li].streams[si].2 = if next <= t {
                    t + interval as u64 * 1000
                } else {
                    next
                };
                if let Some(m) = self.build(id) {
                    self.links[li].out.push(m);
                }
            }
        }
        self.range_new = false;
    }
}

/// The frame boundary of external vision: a MAVLink ODOMETRY (frame MAV_FRAME_LOCAL_NED or
/// MAV_FRAME_LOCAL_FRD, child MAV_FRAME_BODY_FRD or the local frame, as
/// `mavlink_link::odometry_to_mavlink` writes it) as an [`EvSample`] in world ENU / body FLU.
/// The inverse of the companion's conversion (`mavlink_link::boundary::to_px4`; this crate
/// stays free of the bus, so it is repeated here on [`msgs::frames`] and tested against it).
///
/// `now_ns`: the autopilot's time. The sample's time is the message's `time_usec` when it
/// lies within the last second before `now_ns` (a shared clock, as in `m7 sim`), else
/// `now_ns` (the receive time, as PX4 does before its time sync has converged). `None`: an
/// unsupported frame. NaN fields stay NaN (the estimator counts and skips them).
pub fn ev_from_odometry(o: &ODOMETRY_DATA, now_ns: u64) -> Option<EvSample> {
    use MavFrame::*;
    if !matches!(o.frame_id, MAV_FRAME_LOCAL_NED | MAV_FRAME_LOCAL_FRD) {
        return None;
    }
    let stamp = o.time_usec.saturating_mul(1000);
    let t_ns = if stamp <= now_ns && now_ns - stamp <= 1_000_000_000 {
        stamp
    } else {
        now_ns
    };
    let d = |a: [f32; 3]| a.map(f64::from);
    let position = d(frames::ned_to_enu([o.x, o.y, o.z]));
    let [w, x, y, z] = o.q;
    let q_ok = o.q.iter().all(|c| c.is_finite()) && (w * w + x * x + y * y + z * z) > 0.5;
    let q_enu = frames::attitude_ned_frd_to_enu_flu([x, y, z, w]).map(f64::from);
    let yaw = if q_ok {
        control::yaw_of(q_enu)
    } else {
        f64::NAN
    };
    // Pose covariance: upper triangle of (x, y, z, roll, pitch, yaw) NED, row-major; the
    // diagonal is at 0, 6, 11, 15, 18, 20. NED → ENU swaps x and y.
    let pc = &o.pose_covariance;
    let (position_var, yaw_var) = if pc[0].is_finite() {
        ([pc[6], pc[0], pc[11]].map(f64::from), f64::from(pc[20]))
    } else {
        ([f64::NAN; 3], f64::NAN)
    };
    let v_body = [o.vx, o.vy, o.vz];
    let vc = &o.velocity_covariance;
    let v_var_local = if vc[0].is_finite() {
        [vc[0], vc[6], vc[11]].map(f64::from)
    } else {
        [f64::NAN; 3]
    };
    let (velocity, velocity_var) = match o.child_frame_id {
        MAV_FRAME_BODY_FRD if q_ok => {
            // v_enu = R_enu_flu · v_flu.
            let v_flu = d(frames::frd_to_flu(v_body));
            let var_flu = [v_var_local[0], v_var_local[1], v_var_local[2]];
            let v = control::qrot(q_enu, v_flu);
            // Diagonal of R Σ Rᵀ for a diagonal Σ.
            let mut var = [0.0; 3];
            for (k, &sk) in var_flu.iter().enumerate() {
                let mut e = [0.0; 3];
                e[k] = 1.0;
                let col = control::qrot(q_enu, e);
                for i in 0..3 {
                    var[i] += col[i] * col[i] * sk;
                }
            }
            (v, var)
        }
        MAV_FRAME_LOCAL_NED | MAV_FRAME_LOCAL_FRD if o.child_frame_id == o.frame_id => (
            d(frames::ned_to_enu(v_body)),
            [v_var_local[1], v_var_local[0], v_var_local[2]],
        ),
        _ => ([f64::NAN; 3], [f64::NAN; 3]),
    };
    Some(EvSample {
        t_ns,
        position,
        position_var,
        yaw,
        yaw_var,
        velocity,
        velocity_var,
        reset_counter: o.reset_counter,
    })
}
