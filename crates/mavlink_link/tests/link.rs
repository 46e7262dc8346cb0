//! The companion link's protocol, driven with a scripted autopilot: heartbeat, link loss
//! within 1 s, the offboard setpoint stream (rate, type mask, frames), OFFBOARD only after
//! the stream has started, COMMAND_ACK handling with retries and timeouts.

use mavlink_link::mavlink::MavHeader;
use mavlink_link::mavlink::dialects::common::*;
use mavlink_link::{Link, LinkConfig, LinkOutput, MavMessage};
use msgs::{Setpoint, VehicleCommand, command_result, flight_mode, link_state, vehicle_command};

const AUTOPILOT: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};
const MS: u64 = 1_000_000;

fn heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: if armed {
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
        } else {
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        },
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn connected(t: u64) -> (Link, LinkOutput) {
    let mut l = Link::new(LinkConfig::default());
    let mut o = LinkOutput::default();
    l.receive(t, &AUTOPILOT, &heartbeat(4 << 16 | 3 << 24, false), &mut o);
    (l, o)
}

fn setpoint(t: u64) -> Setpoint {
    let mut sp = Setpoint::unset(t);
    sp.position = [1.0, 2.0, 3.0];
    sp
}

fn cmd(command: u16, id: u32) -> VehicleCommand {
    VehicleCommand {
        command,
        request_id: id,
        ..Default::default()
    }
}

#[test]
fn heartbeat_status_and_link_loss_within_one_second() {
    let (mut l, o) = connected(0);
    let s = o.status.expect("status on connect");
    assert_eq!(s.link, link_state::CONNECTED);
    assert_eq!(s.mode, flight_mode::HOLD);
    assert_eq!(s.armed, 0);
    let mut hb_sent = 0;
    let mut lost_at = None;
    // Heartbeats at 1 Hz until t = 3 s, then silence.
    for k in 1..=1000u64 {
        let t = k * 5 * MS;
        let mut o = LinkOutput::default();
        if t <= 3000 * MS && t.is_multiple_of(1000 * MS) {
            l.receive(t, &AUTOPILOT, &heartbeat(6 << 16, true), &mut o);
        }
        l.poll(t, &mut o);
        hb_sent += o
            .send
            .iter()
            .filter(|m| matches!(m, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER))
            .count();
        if let Some(s) = o.status
            && s.link == link_state::LOST
            && lost_at.is_none()
        {
            lost_at = Some(t);
        }
    }
    assert_eq!(hb_sent, 5, "one heartbeat a second over 5 s");
    let lost = lost_at.expect("link loss reported") - 3000 * MS;
    assert!(
        lost > 1000 * MS && lost <= 1005 * MS,
        "reported {lost} ns after the last heartbeat"
    );
    assert_eq!(l.status().armed, 1);
    assert_eq!(l.status().mode, flight_mode::OFFBOARD);
}

#[test]
fn setpoint_stream_rate_mask_and_frame() {
    let (mut l, _) = connected(0);
    let mut sent = Vec::new();
    let mut given = Vec::new();
    // New setpoints every 20 ms (5 ms after each 20 ms mark) for 0.6 s, then none.
    for k in 0..300u64 {
        let t = k * 5 * MS;
        let mut o = LinkOutput::default();
        if t.is_multiple_of(1000 * MS) {
            l.receive(t, &AUTOPILOT, &heartbeat(0, false), &mut o);
        }
        if k % 4 == 1 && t < 600 * MS {
            l.set_setpoint(t, &setpoint(t));
            given.push(t);
        }
        l.poll(t, &mut o);
        for m in o.send {
            if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = m {
                sent.push((t, sp));
            }
        }
    }
    // Each new setpoint went out in the same call it came in (no wait for the timer), and no
    // re-send came between two new ones.
    let while_new: Vec<u64> = sent.iter().map(|s| s.0).filter(|&t| t < 600 * MS).collect();
    assert_eq!(while_new, given);
    // Then the last one is re-sent at 50 Hz until it is 0.5 s old.
    let resent: Vec<u64> = sent
        .iter()
        .map(|s| s.0)
        .filter(|&t| t >= 600 * MS)
        .collect();
    let last = *given.last().unwrap();
    assert!(!resent.is_empty());
    assert!(
        resent.windows(2).all(|w| w[1] - w[0] == 20 * MS),
        "{resent:?}"
    );
    assert_eq!(resent[0], last + 20 * MS);
    assert!(*resent.last().unwrap() <= last + 500 * MS);
    assert!(*resent.last().unwrap() > last + 480 * MS);
    let sp = &sent[0].1;
    // ENU (1, 2, 3) → NED (2, 1, −3); only the position is used.
    assert_eq!((sp.x, sp.y, sp.z), (2.0, 1.0, -3.0));
    assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
    assert_eq!(
        sp.type_mask.bits(),
        0b1101_1111_1000,
        "ignore all but x, y, z (bit 9, force, clear)"
    );
    assert_eq!((sp.target_system, sp.target_component), (1, 1));
}

#[test]
fn next_due_is_when_the_link_next_acts() {
    // Polling only at the link's own deadlines gives the same messages as polling every 1 ms.
    let run = |dense: bool| {
        let (mut l, _) = connected(0);
        l.set_setpoint(3 * MS, &setpoint(3 * MS));
        let mut sent = Vec::new();
        let mut t = 0u64;
        while t < 2000 * MS {
            let mut o = LinkOutput::default();
            if t.is_multiple_of(1000 * MS) {
                l.receive(t, &AUTOPILOT, &heartbeat(0, false), &mut o);
            }
            l.poll(t, &mut o);
            for m in o.send {
                sent.push((t, format!("{m:?}")));
            }
            let next = if dense { t + MS } else { l.next_due_ns() };
            assert!(next > t, "deadline {next} not after {t}");
            // Heartbeats come at whole seconds: wake for them too.
            t = next.min((t / (1000 * MS) + 1) * 1000 * MS);
        }
        sent
    };
    assert_eq!(run(false), run(true));
}

#[test]
fn stale_setpoints_stop_the_stream() {
    let (mut l, _) = connected(0);
    l.set_setpoint(0, &setpoint(0));
    let mut last = 0;
    for k in 0..200u64 {
        let t = k * 5 * MS;
        let mut o = LinkOutput::default();
        l.poll(t, &mut o);
        if o.send
            .iter()
            .any(|m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
        {
            last = t;
        }
    }
    // setpoint_stale = 0.5 s.
    assert!(
        (480 * MS..=500 * MS).contains(&last),
        "last setpoint at {last}"
    );
}

#[test]
fn offboard_is_requested_only_after_the_stream_started() {
    let (mut l, _) = connected(0);
    let mut o = LinkOutput::default();
    l.command(0, &cmd(vehicle_command::SET_MODE_OFFBOARD, 7), &mut o);
    assert!(
        o.send.is_empty(),
        "no DO_SET_MODE without a setpoint stream"
    );
    let mut first_setpoint = None;
    let mut mode_sent = None;
    for k in 1..200u64 {
        let t = k * 5 * MS;
        let mut o = LinkOutput::default();
        if k >= 20 {
            l.set_setpoint(t, &setpoint(t));
        }
        l.poll(t, &mut o);
        for m in &o.send {
            match m {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => {
                    first_setpoint.get_or_insert(t);
                }
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                    assert_eq!(
                        (c.param1, c.param2),
                        (1.0, 6.0),
                        "custom mode, PX4 OFFBOARD"
                    );
                    mode_sent.get_or_insert(t);
                }
                _ => {}
            }
        }
    }
    let (s, m) = (first_setpoint.unwrap(), mode_sent.unwrap());
    assert!(
        m >= s + 300 * MS && m <= s + 310 * MS,
        "stream from {s}, mode at {m}"
    );
    // Without any stream the request fails after timeout × (retries + 1).
    let (mut l, _) = connected(0);
    let mut o = LinkOutput::default();
    l.command(0, &cmd(vehicle_command::SET_MODE_OFFBOARD, 8), &mut o);
    let mut failed = None;
    for k in 1..600u64 {
        let t = k * 5 * MS;
        let mut o = LinkOutput::default();
        if t.is_multiple_of(1000 * MS) {
            l.receive(t, &AUTOPILOT, &heartbeat(0, false), &mut o);
        }
        l.poll(t, &mut o);
        if let Some(a) = o.acks.first() {
            failed.get_or_insert((t, *a));
        }
    }
    let (t, a) = failed.unwrap();
    assert_eq!(a.result, command_result::NO_SETPOINT_STREAM);
    assert_eq!(a.request_id, 8);
    assert!(t > 2000 * MS && t <= 2010 * MS, "{t}");
}

#[test]
fn commands_retry_then_time_out_and_acks_are_matched() {
    let (mut l, _) = connected(0);
    let mut o = LinkOutput::default();
    l.command(0, &cmd(vehicle_command::ARM, 1), &mut o);
    let mut sends = vec![];
    let mut result = None;
    let mut collect = |t: u64, o: &LinkOutput| {
        for m in &o.send {
            if let MavMessage::COMMAND_LONG(c) = m {
                sends.push((t, c.confirmation, c.param1));
            }
        }
        if let Some(a) = o.acks.first() {
            result.get_or_insert(*a);
        }
    };
    collect(0, &o);
    for k in 1..500u64 {
        let t = k * 5 * MS;
        let mut o = LinkOutput::default();
        if t.is_multiple_of(500 * MS) {
            l.receive(t, &AUTOPILOT, &heartbeat(0, false), &mut o);
        }
        l.poll(t, &mut o);
        collect(t, &o);
    }
    let times: Vec<u64> = sends.iter().map(|s| s.0 / MS).collect();
    assert_eq!(times, vec![0, 500, 1000, 1500], "1 + 3 retries every 0.5 s");
    assert_eq!(
        sends.iter().map(|s| s.1).collect::<Vec<_>>(),
        vec![0, 1, 2, 3]
    );
    let a = result.unwrap();
    assert_eq!(
        (a.result, a.attempts, a.request_id),
        (command_result::TIMEOUT, 4, 1)
    );

    // Accepted on the second try; IN_PROGRESS extends the wait.
    let (mut l, _) = connected(0);
    let mut o = LinkOutput::default();
    l.command(0, &cmd(vehicle_command::LAND, 2), &mut o);
    let ack = |r| {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_NAV_LAND,
            result: r,
            ..Default::default()
        })
    };
    let mut o = LinkOutput::default();
    l.receive(
        400 * MS,
        &AUTOPILOT,
        &ack(MavResult::MAV_RESULT_IN_PROGRESS),
        &mut o,
    );
    l.poll(800 * MS, &mut o);
    assert!(
        o.send
            .iter()
            .all(|m| !matches!(m, MavMessage::COMMAND_LONG(_))),
        "in progress: no re-send"
    );
    l.receive(
        850 * MS,
        &AUTOPILOT,
        &ack(MavResult::MAV_RESULT_ACCEPTED),
        &mut o,
    );
    let a = o.acks[0];
    assert_eq!(
        (a.result, a.attempts, a.command),
        (command_result::ACCEPTED, 1, vehicle_command::LAND)
    );
    // An ACK for a command nobody sent is ignored.
    let mut o = LinkOutput::default();
    l.receive(
        900 * MS,
        &AUTOPILOT,
        &ack(MavResult::MAV_RESULT_ACCEPTED),
        &mut o,
    );
    assert!(o.acks.is_empty());
}

#[test]
fn a_lost_link_commands_nothing() {
    let (mut l, _) = connected(0);
    let mut o = LinkOutput::default();
    l.poll(1200 * MS, &mut o);
    assert_eq!(o.status.unwrap().link, link_state::LOST);
    let mut o = LinkOutput::default();
    l.set_setpoint(1200 * MS, &setpoint(1200 * MS));
    l.command(1200 * MS, &cmd(vehicle_command::ARM, 3), &mut o);
    l.poll(1210 * MS, &mut o);
    assert_eq!(o.acks[0].result, command_result::LINK_LOST);
    assert!(
        o.send.iter().all(|m| matches!(m, MavMessage::HEARTBEAT(_))),
        "{:?}",
        o.send
    );
}

#[test]
fn messages_from_other_components_are_ignored() {
    let mut l = Link::new(LinkConfig::default());
    let mut o = LinkOutput::default();
    let gcs = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    l.receive(0, &gcs, &heartbeat(6 << 16, true), &mut o);
    assert!(o.status.is_none());
    assert_eq!(l.status().link, link_state::LOST);
}
