//! The `mission` stage (issue 17): `mission::Mission` on the bus. Reads the autopilot's status,
//! estimate and acknowledgements, the `tracks`, the rangefinder and the IMU; publishes the goals
//! (`decision`) for `traj`, the commands for `mavlink_link` and the sensed touches and blocks
//! (`maneuver`) for the tracker. Its timer steps it every 20 ms while it runs; its report is
//! the run summary's `mission`.

use crate::config::Config;
use bus::{Inbox, Outbox, Stage, StageError};
use mission::{Field, Mission, MissionReport};
use msgs::TopicInfo;
use msgs::topics::*;

const PERIOD_NS: u64 = 20_000_000;

/// The stage.
pub struct MissionStage {
    mission: Mission,
    last_ns: u64,
}

impl MissionStage {
    /// The mission of the configuration (`mission.toml [herding]`, the arena's size, the
    /// game's length).
    pub fn new(cfg: &Config) -> MissionStage {
        MissionStage {
            mission: Mission::new(
                cfg.mission.herding.clone(),
                Field {
                    size: cfg.arena.size,
                    game_length: cfg.mission.duration,
                    obstacle_circle_radius: cfg.arena.obstacle_circle_radius,
                },
            ),
            last_ns: 0,
        }
    }
}

/// A [`MissionReport`] as JSON (the run summary's `mission`).
pub fn report_json(r: &MissionReport) -> serde_json::Value {
    serde_json::json!({
        "phase": r.phase,
        "completed": r.completed,
        "aborted": r.aborted,
        "commands": r.commands,
        "decisions": r.decisions,
        "touches_sensed": r.touches,
        "blocks_sensed": r.blocks,
        "touch_misses": r.touch_misses,
        "block_misses": r.block_misses,
        "rearms": r.rearms,
        "choices": {
            "touch": r.choices[0], "block": r.choices[1], "revisit": r.choices[2],
            "search": r.choices[3], "wait": r.choices[4],
        },
        "touch_holds": mission::TOUCH_HOLDS
            .iter()
            .zip(r.touch_holds)
            .map(|(k, n)| ((*k).to_string(), serde_json::Value::from(n)))
            .collect::<serde_json::Map<_, _>>(),
        "touch_ends": mission::TOUCH_ENDS
            .iter()
            .zip(r.touch_ends)
            .map(|(k, n)| ((*k).to_string(), serde_json::Value::from(n)))
            .collect::<serde_json::Map<_, _>>(),
        "finished_at_s": r.finished_at,
    })
}

impl Stage for MissionStage {
    fn name(&self) -> String {
        "mission".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        vec![
            VEHICLE_STATUS.info,
            VEHICLE_LOCAL_POSITION.info,
            VEHICLE_COMMAND_ACK.info,
            TRACKS.info,
            RANGE.info,
            IMU.info,
        ]
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        vec![DECISION.info, VEHICLE_COMMAND.info, MANEUVER.info]
    }
    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        let now = out.now_ns();
        self.last_ns = now;
        let m = &mut self.mission;
        for r in inbox {
            if let Some(s) = r.get(VEHICLE_STATUS) {
                m.on_status(&s);
            } else if let Some(l) = r.get(VEHICLE_LOCAL_POSITION) {
                m.on_local(&l);
            } else if let Some(t) = r.get(TRACKS) {
                m.on_tracks(&t);
            } else if let Some(x) = r.get(RANGE) {
                m.on_range(&x);
            } else if let Some(i) = r.get(IMU) {
                m.on_imu(&i);
            } else if let Some(a) = r.get(VEHICLE_COMMAND_ACK)
                && let Some(c) = m.on_ack(&a, now)
            {
                out.publish(VEHICLE_COMMAND, &c)?;
            }
        }
        let o = m.tick(now);
        if let Some(d) = o.decision {
            out.publish(DECISION, &d)?;
        }
        if let Some(c) = o.command {
            out.publish(VEHICLE_COMMAND, &c)?;
        }
        if let Some(x) = o.maneuver {
            out.publish(MANEUVER, &x)?;
        }
        Ok(())
    }
    fn deadline_ns(&self) -> Option<u64> {
        self.mission.active().then_some(self.last_ns + PERIOD_NS)
    }
    fn report(&self) -> serde_json::Value {
        report_json(self.mission.report())
    }
}
