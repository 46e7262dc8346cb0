//! The `mavlink_link` stage: [`Link`] between the bus and a [`Transport`].
//!
//! Its timer is the link's next deadline ([`Link::next_due_ns`]). Inputs: `setpoint`, `vehicle_command`, `odometry`, and with the
//! in-process pipe `mavlink/from_autopilot`. Outputs: `vehicle_status`,
//! `vehicle_local_position`, `vehicle_command_ack`, `log_text` (STATUSTEXT), `imu` and `range` when the link
//! publishes the autopilot's sensors, and `mavlink/to_autopilot`; over UDP or serial (`m7 fly`)
//! also `mavlink/from_autopilot`: every message received, re-encoded as MAVLink 2 with its own
//! header, so the log holds the link's input and `m7 replay` can feed a real flight's log
//! through the in-process pipe.

use crate::link::{Link, LinkConfig, LinkOutput};
use crate::transport::Transport;
use bus::{Inbox, Outbox, Stage, StageError};
use msgs::topics::*;
use msgs::{LogText, MavlinkFrame, TopicInfo};

/// The stage.
pub struct LinkStage {
    link: Link,
    transport: Transport,
}

impl LinkStage {
    /// A stage running `link` over `transport`.
    pub fn new(cfg: LinkConfig, transport: Transport) -> LinkStage {
        LinkStage {
            link: Link::new(cfg),
            transport,
        }
    }

    fn is_pipe(&self) -> bool {
        matches!(self.transport, Transport::Pipe(..))
    }

    fn flush(&mut self, o: LinkOutput, out: &mut Outbox) -> Result<(), StageError> {
        let (sys, comp) = (
            self.link.config().system_id,
            self.link.config().component_id,
        );
        for m in &o.send {
            self.transport
                .send(sys, comp, m)
                .map_err(|e| StageError::Failed(e.to_string()))?;
        }
        let now = out.now_ns();
        if let Some(p) = self.transport.as_pipe() {
            for bytes in p.take_outgoing() {
                out.publish(MAVLINK_TO_AUTOPILOT, &MavlinkFrame::new(now, &bytes))?;
            }
        } else {
            // What went out over UDP or serial, for the log (rust-mavlink numbers the frames
            // itself: sequence 0 here).
            let header = mavlink::MavHeader {
                system_id: u32::from(sys),
                component_id: comp,
                sequence: 0,
            };
            let mut buf = Vec::with_capacity(64);
            for m in &o.send {
                buf.clear();
                crate::codec::encode(header, m, &mut buf);
                out.publish(MAVLINK_TO_AUTOPILOT, &MavlinkFrame::new(now, &buf))?;
            }
        }
        if let Some(s) = &o.status {
            out.publish(VEHICLE_STATUS, s)?;
        }
        for l in &o.local_position {
            out.publish(VEHICLE_LOCAL_POSITION, l)?;
        }
        for a in &o.acks {
            out.publish(VEHICLE_COMMAND_ACK, a)?;
        }
        if self.link.config().publish_sensors {
            for i in &o.imu {
                out.publish(IMU, i)?;
            }
            for r in &o.range {
                out.publish(RANGE, r)?;
            }
        }
        for (sev, text) in o.texts {
            if sev <= 3 {
                tracing::warn!(target: "px4", "{text}");
            } else {
                tracing::info!(target: "px4", "{text}");
            }
            out.publish(LOG_TEXT, &LogText::new(out.now_ns(), sev, 0, &text))?;
        }
        Ok(())
    }
}

impl Stage for LinkStage {
    fn name(&self) -> String {
        "mavlink_link".into()
    }

    fn inputs(&self) -> Vec<&'static TopicInfo> {
        let mut v = vec![SETPOINT.info, VEHICLE_COMMAND.info, ODOMETRY.info];
        if self.is_pipe() {
            v.push(MAVLINK_FROM_AUTOPILOT.info);
        }
        v
    }

    fn outputs(&self) -> Vec<&'static TopicInfo> {
        let mut v = vec![
            VEHICLE_STATUS.info,
            VEHICLE_LOCAL_POSITION.info,
            VEHICLE_COMMAND_ACK.info,
            LOG_TEXT.info,
        ];
        if self.link.config().publish_sensors {
            v.extend([IMU.info, RANGE.info]);
        }
        v.push(MAVLINK_TO_AUTOPILOT.info);
        if !self.is_pipe() {
            v.push(MAVLINK_FROM_AUTOPILOT.info);
        }
        v
    }

    fn step(&mut self, inbox: &Inbox, out: &mut Outbox) -> Result<(), StageError> {
        let now = out.now_ns();
        let mut o = LinkOutput::default();
        for r in inbox {
            if let Some(f) = r.get(MAVLINK_FROM_AUTOPILOT) {
                if let Some(p) = self.transport.as_pipe() {
                    p.push(f.data());
                }
            } else if let Some(sp) = r.get(SETPOINT) {
                self.link.set_setpoint(now, &sp);
            } else if let Some(c) = r.get(VEHICLE_COMMAND) {
                self.link.command(now, &c, &mut o);
            } else if let Some(od) = r.get(ODOMETRY) {
                self.link.odometry(now, &od, &mut o);
            }
        }
        while let Some((h, m)) = self
            .transport
            .try_recv()
            .map_err(|e| StageError::Failed(e.to_string()))?
        {
            if !self.is_pipe() {
                let mut buf = Vec::with_capacity(64);
                crate::codec::encode(h, &m, &mut buf);
                out.publish(MAVLINK_FROM_AUTOPILOT, &MavlinkFrame::new(now, &buf))?;
            }
            self.link.receive(now, &h, &m, &mut o);
        }
        self.link.poll(now, &mut o);
        self.flush(o, out)
    }

    fn deadline_ns(&self) -> Option<u64> {
        Some(self.link.next_due_ns())
    }

    fn report(&self) -> serde_json::Value {
        let ts = self.link.timesync();
        serde_json::json!({
            "setpoints_sent": self.link.setpoints_sent(),
            "link": self.link.status().link,
            "timesync_offset_ns": ts.offset_ns(self.link.status().header.stamp_ns),
            "timesync_skew": ts.skew(),
            "timesync_rtt_ns": ts.rtt_ns(),
            "timesync_rejected": ts.rejected(),
        })
    }
}
