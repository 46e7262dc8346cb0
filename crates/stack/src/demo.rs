//! The demonstration flight (until the mission planner exists): arm, OFFBOARD, climb, a
//! square around the arena centre, land, disarm — through `mavlink_link`, closing the loop on
//! the autopilot's own estimate (`vehicle_local_position`), as it would on the vehicle.
//!
//! It says where to go, as the planner will: a `decision` with action `GOTO` and the goal
//! (the pad while arming, the climb point, each corner), published when the goal changes and
//! once a second. The `traj` stage plans the minimum-time trajectory to it and streams the
//! setpoints. `LAND` (once the autopilot accepted the command) stops the stream.
//!
//! [`DemoFlight`] is the pure state machine; [`DemoStage`] puts it on the bus.

use bus::{Inbox, Outbox, Stage, StageError};
use msgs::topics::*;
use msgs::{
    Decision, Header, TopicInfo, VehicleCommand, VehicleCommandAck, VehicleLocalPosition,
    VehicleStatus, action, command_result, flight_mode, link_state, vehicle_command,
};

/// The pattern's parameters (`[flight]` in `mission.toml`).
#[derive(Debug, Clone, PartialEq)]
pub struct DemoConfig {
    /// Altitude above the start position (PX4's home) `[m]`.
    pub altitude: f32,
    /// Centre of the square, world ENU `[m]`.
    pub centre: [f32; 2],
    /// Half side of the square `[m]`.
    pub half_side: f32,
    /// Distance that counts as arrived `[m]`.
    pub acceptance: f32,
    /// Hover before landing `[s]`.
    pub hover: f32,
}

/// How the flight went, for the run's summary.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DemoReport {
    /// The current (or final) phase.
    pub phase: String,
    /// Finished the pattern and landed (disarmed on the ground).
    pub completed: bool,
    /// Why the flight stopped early, if it did.
    pub aborted: Option<String>,
    /// Commands sent and their results (`ARM: ACCEPTED`, ...).
    pub commands: Vec<String>,
    /// Time the flight ended `[s]`.
    pub finished_at: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    WaitLink,
    Prestream { since: u64 },
    Arming,
    Offboard,
    Climb,
    Leg { index: usize },
    Hover { until: u64 },
    Landing,
    Done,
    Stopped,
}

/// Repeat period of an unchanged goal `[ns]`.
const GOAL_REPEAT_NS: u64 = 1_000_000_000;
/// Speed below which a goal within the acceptance radius counts as reached `[m/s]`.
const ARRIVAL_SPEED: f32 = 0.3;
const MAX_ATTEMPTS: u32 = 5;
const RETRY_DELAY_NS: u64 = 1_000_000_000;

/// The state machine.
pub struct DemoFlight {
    cfg: DemoConfig,
    phase: Phase,
    status: Option<VehicleStatus>,
    local: Option<VehicleLocalPosition>,
    start: [f32; 3],
    waiting_for: Option<(u32, u16)>,
    attempts: u32,
    next_request: u32,
    last_goal: Option<(u64, u32, [f32; 3])>,
    hold: [f32; 3],
    retry: Option<(u16, u64)>,
    seen_offboard: bool,
    report: DemoReport,
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl DemoFlight {
    /// A flight that starts when the link is up.
    pub fn new(cfg: DemoConfig) -> DemoFlight {
        DemoFlight {
            cfg,
            phase: Phase::WaitLink,
            status: None,
            local: None,
            start: [0.0; 3],
            waiting_for: None,
            attempts: 0,
            next_request: 1,
            last_goal: None,
            hold: [0.0; 3],
            retry: None,
            seen_offboard: false,
            report: DemoReport {
                phase: "wait_link".into(),
                ..Default::default()
            },
        }
    }

    /// The report so far.
    pub fn report(&self) -> &DemoReport {
        &self.report
    }

    /// The flight altitude, world ENU z: `altitude` above where the vehicle started.
    fn flight_z(&self) -> f32 {
        self.start[2] + self.cfg.altitude
    }

    /// The corners visited, in order, ending back over the centre.
    fn waypoints(&self) -> Vec<[f32; 3]> {
        let (c, h, z) = (self.cfg.centre, self.cfg.half_side, self.flight_z());
        vec![
            [c[0] - h, c[1] - h, z],
            [c[0] + h, c[1] - h, z],
            [c[0] + h, c[1] + h, z],
            [c[0] - h, c[1] + h, z],
            [c[0] - h, c[1] - h, z],
            [c[0], c[1], z],
        ]
    }

    /// The newest vehicle status.
    pub fn on_status(&mut self, s: &VehicleStatus) {
        self.status = Some(*s);
    }

    /// The newest autopilot estimate.
    pub fn on_local(&mut self, l: &VehicleLocalPosition) {
        self.local = Some(*l);
    }

    /// A command outcome.
    pub fn on_ack(&mut self, a: &VehicleCommandAck, now: u64) -> Option<VehicleCommand> {
        let (id, cmd) = self.waiting_for?;
        if a.request_id != id {
            return None;
        }
        self.waiting_for = None;
        self.report.commands.push(format!(
            "{}: {}",
            vehicle_command::name(cmd),
            command_result::name(a.result)
        ));
        if a.result != command_result::ACCEPTED {
            if self.attempts >= MAX_ATTEMPTS {
                self.stop(
                    now,
                    format!(
                        "{} failed {} times (last: {})",
                        vehicle_command::name(cmd),
                        self.attempts,
                        command_result::name(a.result)
                    ),
                );
                return None;
            }
            // Try again in a second (PX4 may not be ready yet, e.g. its estimator).
            self.retry = Some((cmd, now + RETRY_DELAY_NS));
            return None;
        }
        self.attempts = 0;
        match (cmd, &self.phase) {
            (vehicle_command::ARM, Phase::Arming) => {
                self.set_phase(Phase::Offboard);
                Some(self.request(vehicle_command::SET_MODE_OFFBOARD, now, true))
            }
            (vehicle_command::SET_MODE_OFFBOARD, Phase::Offboard) => {
                self.hold = [self.start[0], self.start[1], self.flight_z()];
                self.set_phase(Phase::Climb);
                None
            }
            _ => None,
        }
    }

    fn request(&mut self, command: u16, now: u64, fresh: bool) -> VehicleCommand {
        if fresh {
            self.attempts = 0;
        }
        self.attempts += 1;
        let id = self.next_request;
        self.next_request += 1;
        self.waiting_for = Some((id, command));
        VehicleCommand {
            header: Header {
                stamp_ns: now,
                ..Default::default()
            },
            command,
            reserved0: 0,
            request_id: id,
        }
    }

    fn set_phase(&mut self, p: Phase) {
        self.report.phase = match &p {
            Phase::WaitLink => "wait_link".into(),
            Phase::Prestream { .. } => "prestream".into(),
            Phase::Arming => "arming".into(),
            Phase::Offboard => "offboard".into(),
            Phase::Climb => "climb".into(),
            Phase::Leg { index, .. } => format!("leg_{index}"),
            Phase::Hover { .. } => "hover".into(),
            Phase::Landing => "landing".into(),
            Phase::Done => "done".into(),
            Phase::Stopped => "stopped".into(),
        };
        tracing::info!(phase = %self.report.phase, "demo flight");
        self.phase = p;
    }

    fn stop(&mut self, now: u64, why: String) {
        tracing::error!("demo flight stopped: {why}");
        self.report.aborted = Some(why);
        self.report.finished_at = Some(now as f64 * 1e-9);
        self.set_phase(Phase::Stopped);
    }

    /// Advances at `now`; returns the goal to publish (on change and once a second) and a
    /// command to send.
    pub fn tick(&mut self, now: u64) -> (Option<Decision>, Option<VehicleCommand>) {
        let (Some(status), Some(local)) = (self.status, self.local) else {
            return (None, None);
        };
        let link_up = status.link == link_state::CONNECTED;
        let flying = matches!(
            self.phase,
            Phase::Arming
                | Phase::Offboard
                | Phase::Climb
                | Phase::Leg { .. }
                | Phase::Hover { .. }
        );
        if flying && !link_up {
            self.stop(
                now,
                "MAVLink link lost: no longer commanding (PX4's failsafe decides)".into(),
            );
            return (None, None);
        }
        let in_offboard_phase = matches!(
            self.phase,
            Phase::Climb | Phase::Leg { .. } | Phase::Hover { .. }
        );
        // HEARTBEAT (and so the mode) arrives at 1 Hz: only a change after OFFBOARD was seen
        // counts as leaving it.
        if in_offboard_phase && status.mode == flight_mode::OFFBOARD {
            self.seen_offboard = true;
        }
        if in_offboard_phase && self.seen_offboard && status.mode != flight_mode::OFFBOARD {
            self.stop(
                now,
                format!("the autopilot left OFFBOARD (mode {})", status.mode),
            );
            return (None, None);
        }
        let p = local.position;
        let mut cmd = None;
        if let Some((c, at)) = self.retry
            && now >= at
            && self.phase != Phase::Stopped
        {
            self.retry = None;
            cmd = Some(self.request(c, now, false));
        }
        // The goal: (action, position).
        let mut target: Option<(u32, [f32; 3])> = None;
        let speed = {
            let v = local.velocity;
            (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
        };
        match self.phase.clone() {
            Phase::WaitLink => {
                if link_up {
                    self.start = p;
                    self.hold = p;
                    self.set_phase(Phase::Prestream { since: now });
                }
            }
            Phase::Prestream { since } => {
                target = Some((action::GOTO, self.hold));
                if now - since >= 500_000_000 {
                    self.set_phase(Phase::Arming);
                    cmd = Some(self.request(vehicle_command::ARM, now, true));
                }
            }
            Phase::Arming | Phase::Offboard => target = Some((action::GOTO, self.hold)),
            Phase::Climb => {
                target = Some((action::GOTO, self.hold));
                if dist(p, self.hold) < self.cfg.acceptance && speed < ARRIVAL_SPEED {
                    self.set_phase(Phase::Leg { index: 0 });
                }
            }
            Phase::Leg { index } => {
                let wps = self.waypoints();
                let to = wps[index];
                target = Some((action::GOTO, to));
                if dist(p, to) < self.cfg.acceptance && speed < ARRIVAL_SPEED {
                    if index + 1 < wps.len() {
                        self.set_phase(Phase::Leg { index: index + 1 });
                    } else {
                        self.hold = to;
                        self.set_phase(Phase::Hover {
                            until: now + (self.cfg.hover as f64 * 1e9) as u64,
                        });
                    }
                }
            }
            Phase::Hover { until } => {
                target = Some((action::GOTO, self.hold));
                if now >= until {
                    self.set_phase(Phase::Landing);
                    cmd = Some(self.request(vehicle_command::LAND, now, true));
                }
            }
            Phase::Landing => {
                // PX4 flies the landing itself; keep streaming until LAND is accepted.
                target = Some(if self.waiting_for.is_some() {
                    (action::GOTO, self.hold)
                } else {
                    (action::LAND, self.hold)
                });
                if status.armed == 0 && status.landed == 1 {
                    self.report.completed = true;
                    self.report.finished_at = Some(now as f64 * 1e-9);
                    self.set_phase(Phase::Done);
                }
            }
            // Stop the setpoint stream: no goal.
            Phase::Done | Phase::Stopped => target = Some((action::NONE, self.hold)),
        }
        let decision = target.and_then(|(act, pos)| {
            let due = self
                .last_goal
                .is_none_or(|(t, a, p)| a != act || p != pos || now >= t + GOAL_REPEAT_NS);
            due.then(|| {
                self.last_goal = Some((now, act, pos));
                Decision {
                    header: Header {
                        stamp_ns: now,
                        ..Default::default()
                    },
                    action: act,
                    target_id: u32::MAX,
                    goal_position: pos,
                    goal_yaw: f32::NAN,
                    goal_time_ns: 0,
                    expected_value: f32::NAN,
                    success_probability: f32::NAN,
                    goal_velocity: [f32::NAN; 3],
                    phase: msgs::mission_phase::IDLE,
                }
            })
        });
        (decision, cmd)
    }
}

/// How often the flight's clock-driven transitions are looked at when no input came `[ns]`.
const DEMO_PERIOD_NS: u64 = 20_000_000;

/// The demonstration flight on the bus. Its timer steps it every 20 ms while it flies (the
/// pre-stream wait, command retries, the hover, the goal's repeat); its report is the run
/// summary's `demo_flight`.
pub struct DemoStage {
    flight: DemoFlight,
    last_ns: u64,
}

impl DemoStage {
    /// The stage.
    pub fn new(cfg: DemoConfig) -> DemoStage {
        DemoStage {
            flight: DemoFlight::new(cfg),
            last_ns: 0,
        }
    }
}

/// A [`DemoReport`] as JSON (the run summary's `demo_flight`).
pub fn report_json(r: &DemoReport) -> serde_json::Value {
    serde_json::json!({
        "phase": r.phase,
        "completed": r.completed,
        "aborted": r.aborted,
        "commands": r.commands,
        "finished_at_s": r.finished_at,
    })
}

impl Stage for DemoStage {
    fn name(&self) -> String {
        "demo_flight".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![
            VEHICLE_STATUS.info,
            VEHICLE_LOCAL_POSITION.info,
            VEHICLE_COMMAND_ACK.info,
        ]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![DECISION.info, VEHICLE_COMMAND.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        let now = out.now_ns();
        self.last_ns = now;
        for r in inbox {
            if let Some(s) = r.get(VEHICLE_STATUS) {
                self.flight.on_status(&s);
            } else if let Some(l) = r.get(VEHICLE_LOCAL_POSITION) {
                self.flight.on_local(&l);
            } else if let Some(a) = r.get(VEHICLE_COMMAND_ACK)
                && let Some(c) = self.flight.on_ack(&a, now)
            {
                out.publish(VEHICLE_COMMAND, &c)?;
            }
        }
        let (goal, cmd) = self.flight.tick(now);
        if let Some(g) = goal {
            out.publish(DECISION, &g)?;
        }
        if let Some(c) = cmd {
            out.publish(VEHICLE_COMMAND, &c)?;
        }
        Ok(())
    }
    fn deadline_ns(&self) -> Option<u64> {
        let r = self.flight.report();
        (!r.completed && r.aborted.is_none()).then_some(self.last_ns + DEMO_PERIOD_NS)
    }
    fn report(&self) -> serde_json::Value {
        report_json(self.flight.report())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> DemoConfig {
        DemoConfig {
            altitude: 2.0,
            centre: [10.0, 10.0],
            half_side: 2.5,
            acceptance: 0.2,
            hover: 1.0,
        }
    }

    fn status(link: u8, mode: u8, armed: u8) -> VehicleStatus {
        VehicleStatus {
            link,
            mode,
            armed,
            landed: 1,
            ..Default::default()
        }
    }

    fn local(p: [f32; 3]) -> VehicleLocalPosition {
        VehicleLocalPosition {
            position: p,
            orientation: [0.0, 0.0, 0.0, 1.0],
            ..Default::default()
        }
    }

    fn ack(c: &VehicleCommand, result: u8) -> VehicleCommandAck {
        VehicleCommandAck {
            command: c.command,
            result,
            attempts: 1,
            request_id: c.request_id,
            ..Default::default()
        }
    }

    #[test]
    fn streams_first_then_arms_then_offboard_then_climbs() {
        let mut d = DemoFlight::new(cfg());
        d.on_status(&status(link_state::CONNECTED, flight_mode::HOLD, 0));
        d.on_local(&local([10.0, 10.0, 0.15]));
        let mut arm = None;
        let mut goals = vec![];
        for k in 0..200u64 {
            let (g, c) = d.tick(k * 5_000_000);
            goals.extend(g);
            if let Some(c) = c {
                arm = Some((k, c));
                break;
            }
        }
        let (k, arm) = arm.expect("asks to arm");
        assert_eq!(arm.command, vehicle_command::ARM);
        assert_eq!(k, 100, "after 0.5 s of setpoints");
        assert_eq!(goals.len(), 1, "the pad, once (repeated each second)");
        assert_eq!(goals[0].action, action::GOTO);
        assert_eq!(goals[0].goal_position, [10.0, 10.0, 0.15]);
        // Denied once: retried a second later.
        assert!(
            d.on_ack(&ack(&arm, command_result::DENIED), k * 5_000_000)
                .is_none()
        );
        let (_, c) = d.tick(k * 5_000_000 + 999_000_000);
        assert!(c.is_none());
        let (_, c) = d.tick(k * 5_000_000 + 1_000_000_000);
        let arm2 = c.expect("retried");
        let off = d
            .on_ack(&ack(&arm2, command_result::ACCEPTED), 2_000_000_000)
            .expect("then OFFBOARD");
        assert_eq!(off.command, vehicle_command::SET_MODE_OFFBOARD);
        assert!(
            d.on_ack(&ack(&off, command_result::ACCEPTED), 2_000_000_000)
                .is_none()
        );
        let (g, _) = d.tick(2_100_000_000);
        assert_eq!(
            g.unwrap().goal_position,
            [10.0, 10.0, 2.15],
            "climbs 2 m above the pad"
        );
        assert_eq!(d.report().phase, "climb");
        // Not there yet: no leg. There and still: the first corner.
        d.on_local(&local([10.0, 10.0, 1.9]));
        d.tick(2_200_000_000);
        assert_eq!(d.report().phase, "climb");
        d.on_local(&local([10.0, 10.05, 2.1]));
        d.tick(2_300_000_000);
        assert_eq!(d.report().phase, "leg_0");
        let (g, _) = d.tick(2_305_000_000);
        assert_eq!(g.unwrap().goal_position, [7.5, 7.5, 2.15]);
    }

    #[test]
    fn a_lost_link_stops_all_commanding() {
        let mut d = DemoFlight::new(cfg());
        d.on_status(&status(link_state::CONNECTED, flight_mode::HOLD, 0));
        d.on_local(&local([10.0, 10.0, 0.15]));
        for k in 0..50u64 {
            d.tick(k * 5_000_000);
        }
        let (_, c) = d.tick(500_000_000);
        assert!(c.is_some(), "arming");
        d.on_status(&status(link_state::LOST, flight_mode::HOLD, 0));
        for k in 0..100u64 {
            let (g, c) = d.tick(600_000_000 + k * 5_000_000);
            assert!(c.is_none());
            // The stream stops: the goal is withdrawn.
            assert!(g.is_none_or(|g| g.action == action::NONE));
        }
        assert!(d.report().aborted.as_deref().unwrap().contains("link lost"));
        // It does not resume when the link returns: PX4's failsafe owns the vehicle.
        d.on_status(&status(link_state::CONNECTED, flight_mode::HOLD, 0));
        let (g, c) = d.tick(2_000_000_000);
        assert!(c.is_none() && g.is_none_or(|g| g.action == action::NONE));
    }
}
