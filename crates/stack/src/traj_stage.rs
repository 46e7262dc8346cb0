//! The `traj` stage on the bus (issue 7): `decision` goals and `vehicle_local_position` into
//! `traj::stream::Streamer`; publishes `trajectory` on every replan and `setpoint` at the
//! configured rate (50 Hz) for `mavlink_link`, on its own timer (no `clock` subscription).

use crate::config::{Config, Vehicle};
use bus::{Inbox, Outbox, Stage, StageError};
use msgs::TopicInfo;
use msgs::topics::*;
use traj::stream::{StreamConfig, StreamReport, Streamer};

/// The planner's vehicle: `vehicle.toml [airframe]`, the simulator's own definition.
pub fn planner_vehicle(v: &Vehicle) -> traj::Vehicle {
    v.airframe.clone()
}

/// The stage's settings from `mission.toml [traj]`.
pub fn stream_config(cfg: &Config) -> StreamConfig {
    let t = &cfg.mission.traj;
    StreamConfig {
        setpoint_rate: t.setpoint_rate,
        replan_distance: t.replan_distance,
        force_limits: t.force_limits,
        max_horizontal_accel: Some(t.max_accel_xy),
        altitude: Some(t.altitude_limits),
        area: Some([0.0, 0.0, cfg.arena.size, cfg.arena.size]),
    }
}

/// The stage. Its timer is the streamer's next setpoint; its report is the run summary's `traj`.
pub struct TrajStage {
    streamer: Streamer,
}

impl TrajStage {
    /// The stage; an error when the vehicle cannot fly.
    pub fn new(cfg: &Config) -> anyhow::Result<TrajStage> {
        let model = traj::Model::new(&planner_vehicle(&cfg.vehicle))
            .map_err(|e| anyhow::anyhow!("vehicle.toml: {e}"))?;
        Ok(TrajStage {
            streamer: Streamer::new(model, stream_config(cfg)),
        })
    }
}

impl Stage for TrajStage {
    fn name(&self) -> String {
        "traj".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![DECISION.info, VEHICLE_LOCAL_POSITION.info]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![TRAJECTORY.info, SETPOINT.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        let now = out.now_ns();
        for r in inbox {
            if let Some(d) = r.get(DECISION) {
                self.streamer.on_decision(&d);
            } else if let Some(l) = r.get(VEHICLE_LOCAL_POSITION) {
                self.streamer.on_local(&l);
            }
        }
        let (sp, plan) = self.streamer.tick(now);
        if let Some(p) = plan {
            out.publish(TRAJECTORY, &p)?;
        }
        if let Some(sp) = sp {
            out.publish(SETPOINT, &sp)?;
        }
        Ok(())
    }
    fn deadline_ns(&self) -> Option<u64> {
        self.streamer.next_setpoint_ns()
    }
    fn report(&self) -> serde_json::Value {
        report_json(self.streamer.report())
    }
}

/// A [`StreamReport`] as the run summary's `traj` object.
pub fn report_json(r: &StreamReport) -> serde_json::Value {
    serde_json::json!({
        "plans": r.plans,
        "plan_failures": r.plan_failures,
        "braking_plans": r.braking_plans,
        "detours_avoided": r.detours_avoided,
        "vertical_boxed": r.vertical_boxed,
        "area_boxed": r.area_boxed,
        "retried_plans": r.retried_plans,
        "last_error": r.last_error,
        "planned_seconds": r.planned_seconds,
        "tracking_samples": r.tracking_samples,
        "tracking_rms_m": r.tracking_rms_m,
        "tracking_max_m": r.tracking_max_m,
    })
}
