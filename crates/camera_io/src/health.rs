//! A camera stream's health: frames, frames lost (gaps in the device's frame counter), frames
//! skipped incomplete, stalls, reconnections, and the state a `camera_status` reports.

use msgs::{CameraStatus, Header, camera_state};

/// How a device's frame counter wraps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdWrap {
    /// GigE Vision 1.x block ids: 16 bits, 1 ..= 65535 (0 is never used).
    Gev16,
    /// A 32-bit counter from 0 (V4L2's `sequence`).
    U32,
    /// A 64-bit counter (GigE Vision 2 extended ids, USB3 Vision).
    U64,
}

impl IdWrap {
    /// Frames from `a` to `b` going forward (1: `b` follows `a`).
    fn distance(self, a: u64, b: u64) -> u64 {
        match self {
            IdWrap::Gev16 => {
                let (a, b) = (a.clamp(1, 65535), b.clamp(1, 65535));
                (b + 65535 - a) % 65535
            }
            IdWrap::U32 => (b.wrapping_sub(a)) & 0xffff_ffff,
            IdWrap::U64 => b.wrapping_sub(a),
        }
    }
}

/// A gap this long or longer is a restarted counter, not lost frames `[frames]`.
const RESTART_GAP: u64 = 10_000;

/// What [`Health::poll`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Watch {
    /// Nothing to do.
    Fine,
    /// The stream just stalled (counted once per stall).
    Stalled,
    /// No frame for ten stall timeouts: reopen the device.
    Lost,
}

/// Counters and state of one stream.
#[derive(Debug, Clone)]
pub struct Health {
    camera_id: u32,
    backend: u8,
    wrap: IdWrap,
    stall_ns: u64,
    state: u8,
    frames: u64,
    dropped: u64,
    incomplete: u64,
    stalls: u32,
    reconnects: u32,
    last_id: Option<u64>,
    /// Arrival of the last frame, or the stream's (re)start `[ns]`.
    last_activity_ns: u64,
    last_stamp_ns: u64,
    period_frames: u64,
    period_latency_ns: f64,
    last_status_ns: Option<u64>,
    reported_state: Option<u8>,
}

impl Health {
    /// A stream of camera `camera_id` on `backend` (`msgs::camera_backend`), started at `now_ns`,
    /// stalled after `stall_ns` without a frame.
    pub fn new(camera_id: u32, backend: u8, wrap: IdWrap, stall_ns: u64, now_ns: u64) -> Self {
        Health {
            camera_id,
            backend,
            wrap,
            stall_ns,
            state: camera_state::STARTING,
            frames: 0,
            dropped: 0,
            incomplete: 0,
            stalls: 0,
            reconnects: 0,
            last_id: None,
            last_activity_ns: now_ns,
            last_stamp_ns: 0,
            period_frames: 0,
            period_latency_ns: 0.0,
            last_status_ns: None,
            reported_state: None,
        }
    }

    /// Counts the gap between the last frame id and `id`; returns the frames lost.
    fn advance(&mut self, id: Option<u64>) -> u64 {
        let Some(id) = id else { return 0 };
        let lost = match self.last_id {
            Some(last) => {
                let d = self.wrap.distance(last, id);
                if d == 0 || d >= RESTART_GAP { 0 } else { d - 1 }
            }
            None => 0,
        };
        self.last_id = Some(id);
        self.dropped += lost;
        lost
    }

    /// A frame was published: its device id, arrival and stamp `[ns]`. Returns the frames lost
    /// before it.
    pub fn on_frame(&mut self, id: Option<u64>, arrival_ns: u64, stamp_ns: u64) -> u64 {
        let lost = self.advance(id);
        self.frames += 1;
        self.state = camera_state::STREAMING;
        self.last_activity_ns = arrival_ns;
        self.last_stamp_ns = stamp_ns;
        self.period_frames += 1;
        self.period_latency_ns += arrival_ns.saturating_sub(stamp_ns) as f64;
        lost
    }

    /// A frame arrived incomplete or malformed and was skipped.
    pub fn on_incomplete(&mut self, id: Option<u64>, arrival_ns: u64) {
        self.advance(id);
        self.incomplete += 1;
        self.last_activity_ns = arrival_ns;
    }

    /// Checks for a stall at `now_ns`.
    pub fn poll(&mut self, now_ns: u64) -> Watch {
        let quiet = now_ns.saturating_sub(self.last_activity_ns);
        if self.state == camera_state::DISCONNECTED {
            return Watch::Fine;
        }
        if quiet > 10 * self.stall_ns {
            return Watch::Lost;
        }
        // A stream that never starts stalls too, after a grace of four stall timeouts for the
        // device's start of acquisition.
        let stalled = match self.state {
            camera_state::STREAMING => quiet > self.stall_ns,
            camera_state::STARTING => quiet > 4 * self.stall_ns,
            _ => false,
        };
        if stalled {
            self.state = camera_state::STALLED;
            self.stalls += 1;
            return Watch::Stalled;
        }
        Watch::Fine
    }

    /// The device is gone (unplugged, control lost, or [`Watch::Lost`]).
    pub fn on_lost(&mut self) {
        if self.state == camera_state::STREAMING {
            self.stalls += 1;
        }
        self.state = camera_state::DISCONNECTED;
    }

    /// The device was opened again at `now_ns`; its frame counter may start over.
    pub fn on_reopened(&mut self, now_ns: u64) {
        self.reconnects += 1;
        self.state = camera_state::STARTING;
        self.last_id = None;
        self.last_activity_ns = now_ns;
    }

    /// The device id of the last frame (published or skipped).
    pub fn last_id(&self) -> Option<u64> {
        self.last_id
    }

    /// The state now ([`camera_state`]).
    pub fn state(&self) -> u8 {
        self.state
    }

    /// Frames published, lost, incomplete; stalls; reconnections.
    pub fn counts(&self) -> (u64, u64, u64, u32, u32) {
        (
            self.frames,
            self.dropped,
            self.incomplete,
            self.stalls,
            self.reconnects,
        )
    }

    /// A `camera_status` when one is due at `now_ns`: every `period_ns` and on a change of
    /// state. Rate and latency are over the frames since the previous status.
    pub fn status(&mut self, now_ns: u64, period_ns: u64) -> Option<CameraStatus> {
        let due = match self.last_status_ns {
            None => true,
            Some(t) => now_ns >= t + period_ns || self.reported_state != Some(self.state),
        };
        if !due {
            return None;
        }
        Some(self.report(now_ns))
    }

    /// A `camera_status` at `now_ns` whether or not one is due (the last one of a run, with the
    /// final counts). Rate and latency are over the frames since the previous status.
    pub fn final_status(&mut self, now_ns: u64) -> CameraStatus {
        self.report(now_ns)
    }

    fn report(&mut self, now_ns: u64) -> CameraStatus {
        let span = self.last_status_ns.map_or(0, |t| now_ns.saturating_sub(t));
        let rate = if span > 0 {
            self.period_frames as f64 / (span as f64 * 1e-9)
        } else {
            0.0
        };
        let latency = if self.period_frames > 0 {
            self.period_latency_ns / self.period_frames as f64 * 1e-9
        } else {
            f64::NAN
        };
        self.period_frames = 0;
        self.period_latency_ns = 0.0;
        self.last_status_ns = Some(now_ns);
        self.reported_state = Some(self.state);
        CameraStatus {
            header: Header {
                stamp_ns: now_ns,
                ..Default::default()
            },
            camera_id: self.camera_id,
            state: self.state,
            backend: self.backend,
            reserved: 0,
            frames: self.frames,
            dropped: self.dropped,
            incomplete: self.incomplete,
            stalls: self.stalls,
            reconnects: self.reconnects,
            last_frame_ns: self.last_stamp_ns,
            rate: rate as f32,
            latency: latency as f32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn gaps_in_a_wrapping_gige_counter_are_lost_frames() {
        let mut h = Health::new(0, 1, IdWrap::Gev16, 500 * MS, 0);
        let mut t = 0;
        // 65000 .. 65535, then 1 .. : the fake camera starts at 65000 to exercise the wrap.
        let mut ids: Vec<u64> = (65000..=65535).chain(1..200).collect();
        ids.retain(|&i| i != 65534 && i != 3 && i != 4);
        for id in ids {
            t += 7 * MS;
            h.on_frame(Some(id), t, t - MS);
        }
        assert_eq!(h.counts().1, 3);
        // A counter that starts over (camera restarted) is not a flood of losses.
        h.on_frame(Some(65000), t + 7 * MS, t);
        assert_eq!(h.counts().1, 3);
        let mut v = Health::new(0, 2, IdWrap::U32, 500 * MS, 0);
        for id in [u32::MAX as u64 - 1, u32::MAX as u64, 0, 2] {
            v.on_frame(Some(id), 0, 0);
        }
        assert_eq!(v.counts().1, 1);
    }

    #[test]
    fn a_stream_that_never_starts_stalls() {
        let mut h = Health::new(0, 1, IdWrap::Gev16, 500 * MS, 0);
        assert_eq!(
            h.poll(1_900 * MS),
            Watch::Fine,
            "a grace for the start of acquisition"
        );
        assert_eq!(h.poll(2_100 * MS), Watch::Stalled);
        assert_eq!(h.state(), camera_state::STALLED);
        assert_eq!(h.poll(5_100 * MS), Watch::Lost);
    }

    #[test]
    fn incomplete_frames_are_counted_apart_from_lost_ones() {
        let mut h = Health::new(0, 1, IdWrap::U64, 500 * MS, 0);
        h.on_frame(Some(10), MS, 0);
        h.on_incomplete(Some(11), 2 * MS);
        h.on_frame(Some(12), 3 * MS, 0);
        assert_eq!(h.counts(), (2, 0, 1, 0, 0));
    }

    #[test]
    fn a_stall_a_loss_and_a_reconnection() {
        let mut h = Health::new(3, 1, IdWrap::U64, 500 * MS, 0);
        assert_eq!(h.poll(100 * MS), Watch::Fine);
        h.on_frame(Some(1), 100 * MS, 99 * MS);
        assert_eq!(h.poll(550 * MS), Watch::Fine);
        assert_eq!(h.poll(700 * MS), Watch::Stalled);
        assert_eq!(h.poll(800 * MS), Watch::Fine, "one stall is counted once");
        assert_eq!(h.state(), camera_state::STALLED);
        h.on_frame(Some(2), 900 * MS, 899 * MS);
        assert_eq!(h.state(), camera_state::STREAMING);
        assert_eq!(h.poll(6_000 * MS), Watch::Lost);
        h.on_lost();
        assert_eq!(h.poll(9_000 * MS), Watch::Fine);
        h.on_reopened(9_500 * MS);
        h.on_frame(Some(1), 9_600 * MS, 9_590 * MS);
        assert_eq!(h.counts(), (3, 0, 0, 2, 1));
    }

    #[test]
    fn status_reports_rate_latency_and_changes() {
        let mut h = Health::new(2, 2, IdWrap::U32, 500 * MS, 0);
        let s = h.status(0, 1000 * MS).unwrap();
        assert_eq!(
            (s.camera_id, s.backend, s.state, s.frames),
            (2, 2, camera_state::STARTING, 0)
        );
        assert!(s.latency.is_nan());
        for k in 0..30u64 {
            h.on_frame(Some(k), k * 33 * MS + 3 * MS, k * 33 * MS);
            if k == 0 {
                // STARTING -> STREAMING is a change: reported at once.
                assert_eq!(
                    h.status(3 * MS, 1000 * MS).unwrap().state,
                    camera_state::STREAMING
                );
            }
        }
        assert!(h.status(500 * MS, 1000 * MS).is_none());
        let s = h.status(1003 * MS, 1000 * MS).unwrap();
        assert_eq!(s.frames, 30);
        assert!((s.rate - 29.0).abs() < 0.1, "{}", s.rate);
        assert!((s.latency - 0.003).abs() < 1e-6, "{}", s.latency);
        // The run's last status, not due: its rate is over the time since the one before (it
        // was over a second more, half the true rate, when it was forced by a later clock).
        for k in 30..45u64 {
            h.on_frame(Some(k), k * 33 * MS + 3 * MS, k * 33 * MS);
        }
        assert!(h.status(1503 * MS, 1000 * MS).is_none());
        let s = h.final_status(1503 * MS);
        assert_eq!((s.frames, s.header.stamp_ns), (45, 1503 * MS));
        assert!((s.rate - 30.0).abs() < 0.1, "{}", s.rate);
    }
}
