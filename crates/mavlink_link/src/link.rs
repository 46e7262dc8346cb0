//! The companion side of the link, as a pure state machine: messages and bus inputs in,
//! MAVLink messages and bus outputs out, time from the caller (so `m7 sim` is deterministic).
//!
//! - HEARTBEAT as an onboard controller (`MAV_TYPE_ONBOARD_CONTROLLER`) every second.
//! - Offboard setpoints: a new [`Setpoint`] goes out as SET_POSITION_TARGET_LOCAL_NED at once;
//!   when none came for `1 / setpoint_rate` the last one is re-sent, while it is younger than
//!   `setpoint_stale` (PX4 needs the stream above 2 Hz); a NaN field sets the type mask's
//!   ignore bit. The stream starts before OFFBOARD is requested: a request waits
//!   until `offboard_prestream` of stream has gone out, and fails with
//!   `NO_SETPOINT_STREAM` if none comes within `command_timeout × (retries + 1)`.
//! - Commands as COMMAND_LONG with COMMAND_ACK handling: `IN_PROGRESS` extends the wait,
//!   a timeout re-sends with `confirmation + 1`, up to `command_retries` times.
//! - Link health: no autopilot HEARTBEAT for `link_timeout` = lost; while lost nothing is
//!   commanded (setpoints stop, commands fail with `LINK_LOST`), so PX4's failsafe decides.
//! - One clock: TIMESYNC every `timesync_period`; the autopilot's stamps (HIGHRES_IMU,
//!   DISTANCE_SENSOR) are mapped onto the companion's clock through the fitted offset and skew
//!   ([`crate::timesync`]), or to their receive time until it has converged.
//! - [`Link::next_due_ns`]: when the state machine next has something to do (the stage's timer).
//! - ODOMETRY out from the VIO estimate (frame `MAV_FRAME_LOCAL_NED`, child `MAV_FRAME_BODY_FRD`,
//!   velocity in the body frame, covariance, reset counter) for EKF2's external vision.

use crate::boundary::{self, EnuState, Px4State};
use crate::timesync::{Timesync, TimesyncConfig};
use mavlink::MavHeader;
use mavlink::dialects::common::*;
use msgs::{
    Header, Imu, Odometry, Range, Setpoint, VehicleCommand, VehicleCommandAck,
    VehicleLocalPosition, VehicleStatus, command_result, flight_mode, frames, link_state,
    vehicle_command,
};

/// The link's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// Our system id (the vehicle's, as PX4 companions use) `[-]`.
    pub system_id: u8,
    /// Our component id (`MAV_COMP_ID_ONBOARD_COMPUTER` = 191) `[-]`.
    pub component_id: u8,
    /// The autopilot's system id `[-]`.
    pub target_system: u8,
    /// The autopilot's component id (`MAV_COMP_ID_AUTOPILOT1` = 1) `[-]`.
    pub target_component: u8,
    /// HEARTBEAT period `[s]`.
    pub heartbeat_period: f64,
    /// Setpoint stream rate (PX4 needs > 2 Hz; we use ≥ 30) `[Hz]`.
    pub setpoint_rate: f64,
    /// A setpoint older than this is no longer streamed `[s]`.
    pub setpoint_stale: f64,
    /// Stream time before OFFBOARD is requested `[s]`.
    pub offboard_prestream: f64,
    /// No heartbeat for this long = link lost `[s]`.
    pub link_timeout: f64,
    /// Time to wait for a COMMAND_ACK before re-sending `[s]`.
    pub command_timeout: f64,
    /// Re-sends after the first COMMAND_LONG `[-]`.
    pub command_retries: u32,
    /// Publish the autopilot's HIGHRES_IMU and DISTANCE_SENSOR as `imu` and `range` (off in
    /// `m7 sim`, where the simulator publishes the sensors at full rate itself).
    pub publish_sensors: bool,
    /// vehicle_status period `[s]` (also published on every change).
    pub status_period: f64,
    /// TIMESYNC request period `[s]` (0: never; then autopilot stamps are mapped to their
    /// receive time).
    pub timesync_period: f64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            system_id: 1,
            component_id: 191,
            target_system: 1,
            target_component: 1,
            heartbeat_period: 1.0,
            setpoint_rate: 50.0,
            setpoint_stale: 0.5,
            offboard_prestream: 0.3,
            link_timeout: 1.0,
            command_timeout: 0.5,
            command_retries: 3,
            publish_sensors: true,
            status_period: 0.1,
            timesync_period: 0.5,
        }
    }
}

/// What one call produced for the bus.
#[derive(Debug, Default, Clone)]
pub struct LinkOutput {
    /// MAVLink messages to send to the autopilot, in order.
    pub send: Vec<MavMessage>,
    /// A new vehicle status (periodic or changed).
    pub status: Option<VehicleStatus>,
    /// New autopilot state estimates.
    pub local_position: Vec<VehicleLocalPosition>,
    /// IMU samples from HIGHRES_IMU (when `publish_sensors`).
    pub imu: Vec<Imu>,
    /// Rangefinder samples from DISTANCE_SENSOR (when `publish_sensors`).
    pub range: Vec<Range>,
    /// Outcomes of commands.
    pub acks: Vec<VehicleCommandAck>,
    /// STATUSTEXT messages: `(severity, text)`.
    pub texts: Vec<(u8, String)>,
}

#[derive(Debug, Clone)]
struct Pending {
    req: VehicleCommand,
    long: COMMAND_LONG_DATA,
    created_ns: u64,
    sent_ns: Option<u64>,
    attempts: u8,
}

/// The companion link.
#[derive(Debug)]
pub struct Link {
    cfg: LinkConfig,
    now_ns: u64,
    last_heartbeat_ns: Option<u64>,
    next_heartbeat_ns: u64,
    next_status_ns: u64,
    next_setpoint_ns: u64,
    stream_since_ns: Option<u64>,
    setpoint: Option<Setpoint>,
    setpoint_rx_ns: u64,
    pending: Vec<Pending>,
    status: VehicleStatus,
    local: VehicleLocalPosition,
    have_attitude: bool,
    setpoints_sent: u64,
    /// A setpoint arrived that has not been sent yet.
    fresh_setpoint: bool,
    timesync: Timesync,
    next_timesync_ns: u64,
}

fn ms(s: f64) -> u64 {
    (s * 1e9) as u64
}

fn mode_of(custom_mode: u32) -> u8 {
    let main = ((custom_mode >> 16) & 0xFF) as u8;
    let sub = ((custom_mode >> 24) & 0xFF) as u8;
    match (main, sub) {
        (1, _) => flight_mode::MANUAL,
        (3, _) => flight_mode::POSITION,
        (4, 2) => flight_mode::TAKEOFF,
        (4, 3) => flight_mode::HOLD,
        (4, 6) => flight_mode::LAND,
        (6, _) => flight_mode::OFFBOARD,
        _ => flight_mode::UNKNOWN,
    }
}

/// SET_POSITION_TARGET_LOCAL_NED of a setpoint (NaN → the ignore bit), at the boundary.
pub fn setpoint_to_mavlink(sp: &Setpoint, time_boot_ms: u32, target: (u8, u8)) -> MavMessage {
    use PositionTargetTypemask as T;
    let p = frames::enu_to_ned(sp.position);
    let v = frames::enu_to_ned(sp.velocity);
    let a = frames::enu_to_ned(sp.acceleration);
    let mut mask = T::empty();
    let bits = [
        (p[0], T::POSITION_TARGET_TYPEMASK_X_IGNORE),
        (p[1], T::POSITION_TARGET_TYPEMASK_Y_IGNORE),
        (p[2], T::POSITION_TARGET_TYPEMASK_Z_IGNORE),
        (v[0], T::POSITION_TARGET_TYPEMASK_VX_IGNORE),
        (v[1], T::POSITION_TARGET_TYPEMASK_VY_IGNORE),
        (v[2], T::POSITION_TARGET_TYPEMASK_VZ_IGNORE),
        (a[0], T::POSITION_TARGET_TYPEMASK_AX_IGNORE),
        (a[1], T::POSITION_TARGET_TYPEMASK_AY_IGNORE),
        (a[2], T::POSITION_TARGET_TYPEMASK_AZ_IGNORE),
        (sp.yaw, T::POSITION_TARGET_TYPEMASK_YAW_IGNORE),
        (sp.yaw_rate, T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE),
    ];
    for (x, bit) in bits {
        if !x.is_finite() {
            mask |= bit;
        }
    }
    let z = |x: f32| if x.is_finite() { x } else { 0.0 };
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: z(p[0]),
        y: z(p[1]),
        z: z(p[2]),
        vx: z(v[0]),
        vy: z(v[1]),
        vz: z(v[2]),
        afx: z(a[0]),
        afy: z(a[1]),
        afz: z(a[2]),
        yaw: z(frames::yaw_enu_to_ned(sp.yaw)),
        // Yaw rate about world up (ENU) → about down (NED).
        yaw_rate: z(-sp.yaw_rate),
        type_mask: mask,
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// ODOMETRY for EKF2 external vision from a VIO estimate, at the boundary.
pub fn odometry_to_mavlink(o: &Odometry) -> MavMessage {
    let p = boundary::to_px4(&EnuState {
        position: o.position,
        velocity: o.velocity,
        orientation: o.orientation,
        angular_velocity: o.angular_velocity,
    });
    // Velocity in the body frame (child_frame_id = BODY_FRD): R(q)ᵀ v_ned.
    let q_xyzw = [p.q[1], p.q[2], p.q[3], p.q[0]];
    let inv = [-q_xyzw[0], -q_xyzw[1], -q_xyzw[2], q_xyzw[3]];
    let vb = frames::rotate(inv, p.velocity);
    let unknown = !o.pose_covariance[0].is_finite();
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: o.header.stamp_ns / 1000,
        x: p.position[0],
        y: p.position[1],
        z: p.position[2],
        q: p.q,
        vx: vb[0],
        vy: vb[1],
        vz: vb[2],
        rollspeed: p.angular_velocity[0],
        pitchspeed: p.angular_velocity[1],
        yawspeed: p.angular_velocity[2],
        // Covariances follow their axes: pose (position and a world rotation-vector error)
        // ENU → NED; velocity world ENU → body FRD, angular rate FLU → FRD. NaN in [0] is
        // MAVLink's "unknown".
        pose_covariance: if unknown {
            [f32::NAN; 21]
        } else {
            boundary::transform_covariance(
                &o.pose_covariance,
                &boundary::block_diag(boundary::ENU_TO_NED, boundary::ENU_TO_NED),
            )
        },
        velocity_covariance: if unknown || !o.velocity_covariance[0].is_finite() {
            [f32::NAN; 21]
        } else {
            // v_frd = Rᵀ T v_enu, R = the attitude FRD → NED.
            let r = boundary::rotation_matrix(q_xyzw);
            let t = boundary::ENU_TO_NED;
            let mut rt_t = [[0.0f32; 3]; 3];
            for (i, row) in rt_t.iter_mut().enumerate() {
                for (j, x) in row.iter_mut().enumerate() {
                    *x = (0..3).map(|k| r[k][i] * t[k][j]).sum();
                }
            }
            boundary::transform_covariance(
                &o.velocity_covariance,
                &boundary::block_diag(rt_t, boundary::FLU_TO_FRD),
            )
        },
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: (o.reset_counter & 0xFF) as u8,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
        quality: if unknown { 0 } else { 100 },
    })
}

impl Link {
    /// A link that has heard nothing yet.
    pub fn new(cfg: LinkConfig) -> Link {
        Link {
            cfg,
            now_ns: 0,
            last_heartbeat_ns: None,
            next_heartbeat_ns: 0,
            next_status_ns: 0,
            next_setpoint_ns: 0,
            stream_since_ns: None,
            setpoint: None,
            setpoint_rx_ns: 0,
            pending: Vec::new(),
            status: VehicleStatus {
                battery_voltage: f32::NAN,
                battery_remaining: f32::NAN,
                link: link_state::LOST,
                landed: 255,
                ..Default::default()
            },
            local: VehicleLocalPosition::default(),
            have_attitude: false,
            setpoints_sent: 0,
            fresh_setpoint: false,
            timesync: Timesync::new(TimesyncConfig::default()),
            next_timesync_ns: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &LinkConfig {
        &self.cfg
    }

    /// The newest vehicle status.
    pub fn status(&self) -> &VehicleStatus {
        &self.status
    }

    /// The autopilot's clock against ours (TIMESYNC).
    pub fn timesync(&self) -> &Timesync {
        &self.timesync
    }

    /// An autopilot stamp `[ns]` on the companion's clock: through TIMESYNC once it has
    /// converged, else the receive time `now`.
    fn companion_stamp(&self, autopilot_ns: u64) -> u64 {
        self.timesync
            .to_companion(autopilot_ns)
            .unwrap_or(self.now_ns)
    }

    /// The earliest time `[ns]` [`Link::poll`] has something to do without new input: the
    /// heartbeat, the status period, a setpoint re-send, a TIMESYNC request, a command retry
    /// or give-up, the stream going stale, or the link timing out.
    pub fn next_due_ns(&self) -> u64 {
        let mut due = self.next_heartbeat_ns.min(self.next_status_ns);
        if self.cfg.timesync_period > 0.0 {
            due = due.min(self.next_timesync_ns);
        }
        if let Some(t) = self.last_heartbeat_ns
            && self.status.link == link_state::CONNECTED
        {
            due = due.min(t + ms(self.cfg.link_timeout) + 1);
        }
        if self.setpoint.is_some() {
            let stale = self.setpoint_rx_ns + ms(self.cfg.setpoint_stale) + 1;
            if self.fresh_setpoint {
                due = self.now_ns;
            } else if self.now_ns < stale {
                due = due.min(self.next_setpoint_ns.min(stale));
            }
        }
        let timeout = ms(self.cfg.command_timeout);
        for p in &self.pending {
            due = due.min(match p.sent_ns {
                Some(t) => t + timeout,
                // OFFBOARD waits for the stream: look again when the pre-stream is done.
                None => self
                    .stream_since_ns
                    .map_or(self.now_ns + ms(0.01), |t| {
                        t + ms(self.cfg.offboard_prestream)
                    })
                    .max(self.now_ns),
            });
        }
        due
    }

    /// SET_POSITION_TARGET_LOCAL_NED messages sent so far.
    pub fn setpoints_sent(&self) -> u64 {
        self.setpoints_sent
    }

    fn connected(&self) -> bool {
        self.last_heartbeat_ns
            .is_some_and(|t| self.now_ns.saturating_sub(t) <= ms(self.cfg.link_timeout))
    }

    fn streaming(&self) -> bool {
        self.connected()
            && self.setpoint.is_some()
            && self.now_ns.saturating_sub(self.setpoint_rx_ns) <= ms(self.cfg.setpoint_stale)
    }

    fn header(&self) -> Header {
        Header {
            stamp_ns: self.now_ns,
            ..Default::default()
        }
    }

    /// A new setpoint from the mission layer.
    pub fn set_setpoint(&mut self, now_ns: u64, sp: &Setpoint) {
        self.now_ns = self.now_ns.max(now_ns);
        self.setpoint = Some(*sp);
        self.setpoint_rx_ns = now_ns;
        self.fresh_setpoint = true;
    }

    /// A command from the mission layer; its outcome arrives later as a [`VehicleCommandAck`].
    pub fn command(&mut self, now_ns: u64, req: &VehicleCommand, out: &mut LinkOutput) {
        self.now_ns = self.now_ns.max(now_ns);
        let (command, p1, p2, p3) = match req.command {
            vehicle_command::ARM => (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
            vehicle_command::DISARM => (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0, 0.0),
            vehicle_command::FORCE_DISARM => {
                (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0, 0.0)
            }
            vehicle_command::SET_MODE_OFFBOARD => (MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0),
            vehicle_command::SET_MODE_HOLD => (MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0),
            vehicle_command::LAND => (MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0),
            _ => {
                out.acks.push(self.ack(req, command_result::UNSUPPORTED, 0));
                return;
            }
        };
        if !self.connected() {
            out.acks.push(self.ack(req, command_result::LINK_LOST, 0));
            return;
        }
        let long = COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            param3: p3,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: f32::NAN,
            command,
            target_system: self.cfg.target_system,
            target_component: self.cfg.target_component,
            confirmation: 0,
        };
        // A force-disarm replaces anything queued and goes out at once.
        if req.command == vehicle_command::FORCE_DISARM {
            for p in std::mem::take(&mut self.pending) {
                out.acks
                    .push(self.ack(&p.req, command_result::FAILED, p.attempts));
            }
        }
        self.pending.push(Pending {
            req: *req,
            long,
            created_ns: now_ns,
            sent_ns: None,
            attempts: 0,
        });
        self.service_commands(out);
    }

    /// A VIO estimate to forward to EKF2.
    pub fn odometry(&mut self, now_ns: u64, o: &Odometry, out: &mut LinkOutput) {
        self.now_ns = self.now_ns.max(now_ns);
        if self.connected() {
            out.send.push(odometry_to_mavlink(o));
        }
    }

    fn ack(&self, req: &VehicleCommand, result: u8, attempts: u8) -> VehicleCommandAck {
        VehicleCommandAck {
            header: self.header(),
            command: req.command,
            result,
            attempts,
            request_id: req.request_id,
        }
    }

    fn service_commands(&mut self, out: &mut LinkOutput) {
        let now = self.now_ns;
        let timeout = ms(self.cfg.command_timeout);
        let mut keep = Vec::new();
        for mut p in std::mem::take(&mut self.pending) {
            if !self.connected() {
                out.acks
                    .push(self.ack(&p.req, command_result::LINK_LOST, p.attempts));
                continue;
            }
            let offboard = p.req.command == vehicle_command::SET_MODE_OFFBOARD;
            if offboard && p.sent_ns.is_none() {
                let ready = self.streaming()
                    && self
                        .stream_since_ns
                        .is_some_and(|t| now - t >= ms(self.cfg.offboard_prestream));
                if !ready {
                    let give_up = timeout * (u64::from(self.cfg.command_retries) + 1);
                    if now - p.created_ns > give_up {
                        out.acks
                            .push(self.ack(&p.req, command_result::NO_SETPOINT_STREAM, 0));
                    } else {
                        keep.push(p);
                    }
                    continue;
                }
            }
            let due = p.sent_ns.is_none_or(|t| now - t >= timeout);
            if due {
                if u32::from(p.attempts) > self.cfg.command_retries {
                    out.acks
                        .push(self.ack(&p.req, command_result::TIMEOUT, p.attempts));
                    continue;
                }
                p.long.confirmation = p.attempts;
                p.attempts += 1;
                p.sent_ns = Some(now);
                out.send.push(MavMessage::COMMAND_LONG(p.long.clone()));
            }
            keep.push(p);
        }
        self.pending = keep;
    }

    /// A message from the autopilot, received at `now_ns`.
    pub fn receive(
        &mut self,
        now_ns: u64,
        header: &MavHeader,
        msg: &MavMessage,
        out: &mut LinkOutput,
    ) {
        self.now_ns = self.now_ns.max(now_ns);
        let from_autopilot = header.system_id == u32::from(self.cfg.target_system)
            && header.component_id == self.cfg.target_component;
        if !from_autopilot {
            return;
        }
        let before = self.status;
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                self.last_heartbeat_ns = Some(now_ns);
                self.status.last_heartbeat_ns = now_ns;
                self.status.armed = u8::from(
                    hb.base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                );
                self.status.mode = mode_of(hb.custom_mode);
                self.status.link = link_state::CONNECTED;
            }
            MavMessage::EXTENDED_SYS_STATE(s) => {
                self.status.landed = match s.landed_state {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND => 1,
                    MavLandedState::MAV_LANDED_STATE_UNDEFINED => 255,
                    _ => 0,
                };
            }
            MavMessage::SYS_STATUS(s) => {
                self.status.battery_voltage = if s.voltage_battery == u16::MAX {
                    f32::NAN
                } else {
                    f32::from(s.voltage_battery) * 1e-3
                };
                self.status.battery_remaining = if s.battery_remaining < 0 {
                    f32::NAN
                } else {
                    f32::from(s.battery_remaining) * 0.01
                };
            }
            MavMessage::COMMAND_ACK(a) => {
                let idx = self
                    .pending
                    .iter()
                    .position(|p| p.long.command == a.command);
                if let Some(i) = idx {
                    if a.result == MavResult::MAV_RESULT_IN_PROGRESS {
                        self.pending[i].sent_ns = Some(now_ns);
                    } else {
                        let p = self.pending.remove(i);
                        out.acks.push(self.ack(&p.req, a.result as u8, p.attempts));
                    }
                }
            }
            MavMessage::LOCAL_POSITION_NED(l) => {
                let e = boundary::from_px4(&Px4State {
                    position: [l.x, l.y, l.z],
                    velocity: [l.vx, l.vy, l.vz],
                    q: [1.0, 0.0, 0.0, 0.0],
                    angular_velocity: [0.0; 3],
                });
                self.local.position = e.position;
                self.local.velocity = e.velocity;
                self.local.time_boot_ms = l.time_boot_ms;
                self.local.header = self.header();
                if self.have_attitude {
                    out.local_position.push(self.local);
                }
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                let e = boundary::from_px4(&Px4State {
                    q: [a.q1, a.q2, a.q3, a.q4],
                    angular_velocity: [a.rollspeed, a.pitchspeed, a.yawspeed],
                    ..Default::default()
                });
                self.local.orientation = e.orientation;
                self.local.angular_velocity = e.angular_velocity;
                self.have_attitude = true;
            }
            MavMessage::HIGHRES_IMU(m) if self.cfg.publish_sensors => {
                out.imu.push(Imu {
                    header: Header {
                        stamp_ns: self.companion_stamp(m.time_usec.saturating_mul(1000)),
                        ..Default::default()
                    },
                    gyro: frames::frd_to_flu([m.xgyro, m.ygyro, m.zgyro]),
                    accel: frames::frd_to_flu([m.xacc, m.yacc, m.zacc]),
                    temperature: m.temperature,
                    reserved: 0,
                });
            }
            MavMessage::DISTANCE_SENSOR(d) if self.cfg.publish_sensors => {
                out.range.push(Range {
                    header: Header {
                        stamp_ns: self.companion_stamp(u64::from(d.time_boot_ms) * 1_000_000),
                        ..Default::default()
                    },
                    distance: if d.current_distance == u16::MAX {
                        f32::NAN
                    } else {
                        f32::from(d.current_distance) * 0.01
                    },
                    min_distance: f32::from(d.min_distance) * 0.01,
                    max_distance: f32::from(d.max_distance) * 0.01,
                    sigma: if d.covariance == u8::MAX {
                        f32::NAN
                    } else {
                        f32::from(d.covariance).sqrt() * 0.01
                    },
                });
            }
            MavMessage::TIMESYNC(ts) if ts.tc1 != 0 => {
                self.timesync
                    .sample(ts.ts1.max(0) as u64, ts.tc1.max(0) as u64, now_ns);
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("<invalid UTF-8>").to_string();
                out.texts.push((t.severity as u8, text));
            }
            _ => {}
        }
        let changed = (before.armed, before.mode, before.link, before.landed)
            != (
                self.status.armed,
                self.status.mode,
                self.status.link,
                self.status.landed,
            );
        if changed {
            self.status.header = self.header();
            out.status = Some(self.status);
        }
    }

    /// Timers: heartbeat, setpoint stream, command retries, link loss, periodic status.
    pub fn poll(&mut self, now_ns: u64, out: &mut LinkOutput) {
        self.now_ns = self.now_ns.max(now_ns);
        let now = self.now_ns;
        if now >= self.next_heartbeat_ns {
            self.next_heartbeat_ns = now + ms(self.cfg.heartbeat_period);
            out.send.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        let lost = !self.connected();
        if lost && self.status.link == link_state::CONNECTED {
            self.status.link = link_state::LOST;
            self.status.header = self.header();
            out.status = Some(self.status);
            tracing::warn!(
                "MAVLink link lost: no autopilot heartbeat for {:.1} s; not commanding",
                self.cfg.link_timeout
            );
        }
        if self.cfg.timesync_period > 0.0 && now >= self.next_timesync_ns {
            self.next_timesync_ns = now + ms(self.cfg.timesync_period);
            out.send.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: now as i64,
                target_system: self.cfg.target_system,
                target_component: self.cfg.target_component,
            }));
        }
        if self.streaming() {
            // A new setpoint goes out at once; the timer only re-sends the last one when
            // nothing new came for a period (PX4 needs the stream above 2 Hz).
            if self.fresh_setpoint || now >= self.next_setpoint_ns {
                self.fresh_setpoint = false;
                self.next_setpoint_ns = now + (1e9 / self.cfg.setpoint_rate) as u64;
                self.stream_since_ns.get_or_insert(now);
                if let Some(sp) = &self.setpoint {
                    out.send.push(setpoint_to_mavlink(
                        sp,
                        (now / 1_000_000) as u32,
                        (self.cfg.target_system, self.cfg.target_component),
                    ));
                    self.setpoints_sent += 1;
                }
            }
        } else {
            self.fresh_setpoint = false;
            self.stream_since_ns = None;
        }
        self.service_commands(out);
        if now >= self.next_status_ns {
            self.next_status_ns = now + ms(self.cfg.status_period);
            self.status.header = self.header();
            out.status = Some(self.status);
        }
    }
}
