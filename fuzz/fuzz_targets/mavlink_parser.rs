//! Arbitrary bytes into the MAVLink decoder, in arbitrary chunks, and every decoded message
//! into both ends of the link: the companion's `Link` and the simulated autopilot.
//! Run: `cargo +nightly fuzz run mavlink_parser` (from the repository root).
#![no_main]

use arena_sim::autopilot::Sensors;
use arena_sim::{Autopilot, AutopilotParams, LinkKind};
use libfuzzer_sys::fuzz_target;
use mavlink_link::{Decoder, Link, LinkConfig, LinkOutput};

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, bytes)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk).max(1);
    let vehicle = arena_sim::vehicle::VehicleParams::default_m7();
    let mut ap = Autopilot::new(
        AutopilotParams::default_m7(),
        &vehicle,
        20.0,
        &[LinkKind::Onboard, LinkKind::Gcs],
    );
    let mut link = Link::new(LinkConfig::default());
    let mut dec = Decoder::new();
    let mut out = LinkOutput::default();
    let mut sensors = Sensors::default();
    sensors.state.orientation = [0.0, 0.0, 0.0, 1.0];
    sensors.state.position = [10.0, 10.0, 0.15];
    let mut t = 0u64;
    for c in bytes.chunks(chunk) {
        dec.push(c);
        while let Some((h, m)) = dec.next_message() {
            link.receive(t, &h, &m, &mut out);
            ap.handle_message(0, &h, &m);
        }
        t += 5_000_000;
        link.poll(t, &mut out);
        ap.step(t, &sensors);
        ap.take_outgoing(0);
        ap.take_outgoing(1);
    }
});
