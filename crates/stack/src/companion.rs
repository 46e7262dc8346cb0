//! The companion graph: every stage that runs on the vehicle, built by one function from the
//! configuration for `m7 sim`, `m7 fly` and `m7 replay`, which differ only in the link's
//! transport and in what feeds the graph (the simulator, the autopilot and cameras, a log).
//!
//! | stage | reads | publishes |
//! |---|---|---|
//! | `mavlink_link` | `setpoint`, `vehicle_command`, `odometry`, `mavlink/from_autopilot` (pipe) | `vehicle_status`, `vehicle_local_position`, `vehicle_command_ack`, `log_text`, `mavlink/to_autopilot` (pipe), `imu`, `range` (`m7 fly`) |
//! | `mission` | `vehicle_status`, `vehicle_local_position`, `vehicle_command_ack`, `tracks`, `range`, `imu` | `decision`, `vehicle_command`, `maneuver` |
//! | `demo_flight` (`flight.mode = "square"`, instead of `mission`) | `vehicle_status`, `vehicle_local_position`, `vehicle_command_ack` | `decision`, `vehicle_command` |
//! | `traj` | `decision`, `vehicle_local_position` | `trajectory`, `setpoint` |
//! | `vision` (`vision.detections = "vision"`, not with `tracking.perfect_info`) | `vehicle_local_position`, `camera/front`, `camera/left`, `camera/right`, `camera/back`, `camera/stereo_left`, `camera/stereo_right` (as `vision.toml` names them) | `targets`, `obstacles` |
//! | `grid_loc` (`grid_loc.enabled`, when rendering) | `vehicle_local_position`, `range`, `camera/down` | `grid_fix` |
//! | `vio` (`vio.enabled`, when rendering) | `imu`, `range`, `camera/down`, `grid_fix` | `odometry` |
//! | `ukf` (not with `tracking.perfect_info`: the simulator publishes `tracks`) | `targets`, `obstacles`, `vehicle_local_position`, `maneuver` | `tracks` |
//!
//! No companion stage reads the simulator's `truth` or `events` (a test checks it). The
//! graph's **boundary** ([`boundary_inputs`]) is what the stages read that none of them
//! publishes: the topics a source must feed and `m7 replay` re-publishes from a log.

use crate::config::Config;
use crate::demo::{DemoConfig, DemoStage};
use crate::grid_stage::GridStage;
use crate::mission_stage::MissionStage;
use crate::tracking::UkfStage;
use crate::traj_stage::TrajStage;
use crate::vio_stage::VioStage;
use crate::vision_stage::VisionStage;
use anyhow::Result;
use bus::Stage;
use mavlink_link::{LinkConfig, LinkStage, Transport};
use msgs::TopicInfo;

/// How the companion reaches the autopilot.
pub enum AutopilotLink {
    /// In process over the bus (`mavlink/to_autopilot`, `mavlink/from_autopilot`): `m7 sim`
    /// and `m7 replay`. The simulator publishes the sensors itself.
    Bus,
    /// A real transport (UDP, serial): `m7 fly`. The link publishes the autopilot's sensors.
    Transport(Transport),
}

/// The link's settings from `mavlink.toml` (and `mission.toml`'s status rate).
pub fn link_config(cfg: &Config, publish_sensors: bool) -> LinkConfig {
    let l = &cfg.mavlink;
    LinkConfig {
        system_id: l.system_id,
        component_id: l.component_id,
        target_system: l.target_system,
        target_component: l.target_component,
        heartbeat_period: l.heartbeat_period,
        setpoint_rate: l.setpoint_rate,
        setpoint_stale: l.setpoint_stale,
        offboard_prestream: l.offboard_prestream,
        link_timeout: l.link_timeout,
        command_timeout: l.command_timeout,
        command_retries: l.command_retries,
        publish_sensors,
        status_period: 1.0 / cfg.mission.status_rate,
        timesync_period: l.timesync_period,
    }
}

/// The demonstration flight's pattern from `mission.toml [flight]`, centred on the arena.
pub fn demo_config(cfg: &Config) -> DemoConfig {
    let f = &cfg.mission.flight;
    let c = (cfg.arena.size / 2.0) as f32;
    DemoConfig {
        altitude: f.altitude as f32,
        centre: [c, c],
        half_side: f.half_side as f32,
        acceptance: f.acceptance_radius as f32,
        hover: f.hover as f32,
    }
}

/// The companion's stages, in the order they step in a lockstep round.
pub fn companion(cfg: &Config, link: AutopilotLink) -> Result<Vec<Box<dyn Stage>>> {
    let (transport, sensors) = match link {
        AutopilotLink::Bus => (
            Transport::pipe(cfg.mavlink.system_id, cfg.mavlink.component_id),
            false,
        ),
        AutopilotLink::Transport(t) => (t, true),
    };
    let mut stages: Vec<Box<dyn Stage>> = vec![Box::new(LinkStage::new(
        link_config(cfg, sensors),
        transport,
    ))];
    match cfg.mission.flight.mode.as_str() {
        "mission" => {
            stages.push(Box::new(MissionStage::new(cfg)));
            stages.push(Box::new(TrajStage::new(cfg)?));
        }
        "square" => {
            stages.push(Box::new(DemoStage::new(demo_config(cfg))));
            stages.push(Box::new(TrajStage::new(cfg)?));
        }
        _ => tracing::warn!("mission.flight.mode = \"off\": the drone does not fly"),
    }
    if cfg.grid_loc.enabled {
        stages.push(Box::new(GridStage::new(cfg)?));
    }
    if cfg.vio.enabled {
        stages.push(Box::new(VioStage::new(cfg)?));
    }
    if !cfg.mission.tracking.perfect_info {
        if cfg.vision.runs() {
            stages.push(Box::new(VisionStage::new(cfg)?));
        }
        stages.push(Box::new(UkfStage::new(cfg)));
    }
    Ok(stages)
}

/// The topics `stages` read that none of them publishes (in [`msgs::TOPICS`] order).
pub fn boundary_inputs(stages: &[Box<dyn Stage>]) -> Vec<&'static TopicInfo> {
    let outputs: Vec<&str> = stages
        .iter()
        .flat_map(|s| s.outputs())
        .map(|t| t.name)
        .collect();
    msgs::TOPICS
        .iter()
        .filter(|t| {
            !outputs.contains(&t.name)
                && stages
                    .iter()
                    .any(|s| s.inputs().iter().any(|i| i.name == t.name))
        })
        .collect()
}

/// The topics `stages` publish (in [`msgs::TOPICS`] order): what `m7 replay` re-computes.
pub fn outputs(stages: &[Box<dyn Stage>]) -> Vec<&'static TopicInfo> {
    msgs::TOPICS
        .iter()
        .filter(|t| {
            stages
                .iter()
                .any(|s| s.outputs().iter().any(|o| o.name == t.name))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        Config::load(&crate::config::default_dir(), &[]).unwrap()
    }

    #[test]
    fn no_companion_stage_reads_simulator_truth() {
        let stages = companion(&cfg(), AutopilotLink::Bus).unwrap();
        for s in &stages {
            for t in s.inputs() {
                assert!(
                    t.name != "truth" && t.name != "events",
                    "stage `{}` reads `{}`",
                    s.name(),
                    t.name
                );
            }
        }
    }

    #[test]
    fn the_boundary_is_the_sensors_the_cameras_and_the_autopilot() {
        // `odometry` is the vio stage's (it runs when rendering).
        let stages = companion(&cfg(), AutopilotLink::Bus).unwrap();
        let b: Vec<_> = boundary_inputs(&stages).iter().map(|t| t.name).collect();
        assert_eq!(
            b,
            [
                "imu",
                "range",
                "mavlink/from_autopilot",
                "camera/down",
                "camera/front",
                "camera/left",
                "camera/right",
                "camera/back",
                "camera/stereo_left",
                "camera/stereo_right",
            ]
        );
        let o: Vec<_> = outputs(&stages).iter().map(|t| t.name).collect();
        for t in [
            "targets",
            "obstacles",
            "tracks",
            "decision",
            "trajectory",
            "setpoint",
            "vehicle_status",
            "mavlink/to_autopilot",
            "grid_fix",
            "odometry",
        ] {
            assert!(o.contains(&t), "{t} not among {o:?}");
        }
        // Without rendering (the stand-in detector, grid_loc off, as `m7 sim --no-render`
        // sets them), the detections are the boundary.
        let mut c = cfg();
        c.vision.detections = "model".into();
        c.grid_loc.enabled = false;
        c.vio.enabled = false;
        let stages = companion(&c, AutopilotLink::Bus).unwrap();
        let b: Vec<_> = boundary_inputs(&stages).iter().map(|t| t.name).collect();
        assert_eq!(
            b,
            [
                "imu",
                "range",
                "odometry",
                "targets",
                "obstacles",
                "mavlink/from_autopilot"
            ]
        );
    }

    #[test]
    fn each_topic_has_one_writer_in_the_companion() {
        let stages = companion(&cfg(), AutopilotLink::Bus).unwrap();
        let mut seen = Vec::new();
        for s in &stages {
            for t in s.outputs() {
                assert!(!seen.contains(&t.name), "{} written twice", t.name);
                seen.push(t.name);
            }
        }
    }
}
