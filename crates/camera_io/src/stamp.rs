//! Frame stamps on the companion clock: the middle of the exposure, from the camera's own
//! timestamp or from the frame's arrival.
//!
//! With a device timestamp `d` (the camera's clock, marking the exposure's start) a frame
//! arrives at `a = d + θ + δ` on the companion clock, where `θ` is the clocks' offset and
//! `δ ≥ δ_min` the delay (exposure, readout, transfer, scheduling). The least `a − d` over a
//! sliding window estimates `θ + δ_min` (the least-delay estimator of network time sync, which
//! jitter cannot bias late); the stated least delay `latency` = `δ_min` removes the rest:
//! `stamp = d + min(a − d) − latency + exposure / 2`. A window of 10 s bounds the error a
//! drifting camera clock adds (50 ppm: 0.5 ms). A device clock that goes backwards or jumps
//! by more than 1 s against the estimate (the camera restarted) starts the window afresh.
//!
//! Without a device timestamp: `stamp = a − latency`, with `latency` the delay from the
//! exposure's middle to the arrival.

use std::collections::VecDeque;

/// Where stamps come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampMode {
    /// The camera's timestamp of the exposure's start.
    Device,
    /// The arrival on the companion.
    Arrival,
}

impl StampMode {
    /// Parses `cameras.toml`'s `timestamps` (`"device"` or `"arrival"`).
    pub fn parse(s: &str) -> Option<StampMode> {
        match s {
            "device" => Some(StampMode::Device),
            "arrival" => Some(StampMode::Arrival),
            _ => None,
        }
    }
}

/// Maps frames' device timestamps and arrivals onto the companion clock.
#[derive(Debug, Clone)]
pub struct StampMapper {
    mode: StampMode,
    latency_ns: i64,
    half_exposure_ns: i64,
    window_ns: u64,
    /// (arrival, a − d), increasing in both: the window's minimum is at the front.
    offsets: VecDeque<(u64, i64)>,
    last_device: Option<u64>,
    resets: u32,
}

/// A jump of the device clock against the estimate beyond this restarts the estimate `[ns]`.
const JUMP_NS: i64 = 1_000_000_000;

impl StampMapper {
    /// A mapper for frames of `exposure_ns` with the stated `latency_ns` (see the module), the
    /// least-delay window `window_ns`.
    pub fn new(mode: StampMode, latency_ns: u64, exposure_ns: u64, window_ns: u64) -> Self {
        StampMapper {
            mode,
            latency_ns: latency_ns as i64,
            half_exposure_ns: (exposure_ns / 2) as i64,
            window_ns,
            offsets: VecDeque::new(),
            last_device: None,
            resets: 0,
        }
    }

    /// The stamp `[ns]` (companion clock) of a frame that arrived at `arrival_ns` (companion
    /// clock) with the camera's timestamp `device_ns` (its own clock; `None`: it has none, or
    /// the mode is [`StampMode::Arrival`]). Never later than the arrival.
    pub fn stamp(&mut self, device_ns: Option<u64>, arrival_ns: u64) -> u64 {
        let d = match (self.mode, device_ns) {
            (StampMode::Device, Some(d)) if d > 0 => d,
            (StampMode::Arrival, _) => {
                return arrival_ns.saturating_sub(self.latency_ns.max(0) as u64);
            }
            // A frame without the camera's stamp: the latency is counted from the exposure's
            // start here.
            _ => {
                let s = arrival_ns as i64 - self.latency_ns + self.half_exposure_ns;
                return s.clamp(0, arrival_ns as i64) as u64;
            }
        };
        let off = arrival_ns as i64 - d as i64;
        let restarted = self.last_device.is_some_and(|last| d <= last)
            || self
                .offsets
                .front()
                .is_some_and(|&(_, m)| (off - m).abs() > JUMP_NS);
        if restarted {
            self.offsets.clear();
            self.resets += 1;
        }
        self.last_device = Some(d);
        while self.offsets.back().is_some_and(|&(_, o)| o >= off) {
            self.offsets.pop_back();
        }
        self.offsets.push_back((arrival_ns, off));
        while self
            .offsets
            .front()
            .is_some_and(|&(a, _)| a + self.window_ns < arrival_ns)
        {
            self.offsets.pop_front();
        }
        let min = self.offsets.front().map_or(off, |&(_, m)| m);
        let s = d as i64 + min - self.latency_ns + self.half_exposure_ns;
        s.clamp(0, arrival_ns as i64) as u64
    }

    /// Times the device clock restarted (went backwards or jumped) `[-]`.
    pub fn resets(&self) -> u32 {
        self.resets
    }

    /// The current estimate of the offset companion − device plus the least delay `[ns]`.
    pub fn offset_ns(&self) -> Option<i64> {
        self.offsets.front().map(|&(_, m)| m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera whose clock runs `ppm` fast from `d0`, frames every `period` with delays
    /// `floor + jitter(k)`.
    #[test]
    fn device_stamps_recover_the_exposure_time_despite_jitter() {
        let period = 6_666_667u64; // 150 Hz
        let exposure = 2_000_000u64;
        let floor = 1_200_000u64; // least delay from the exposure's start to arrival
        let theta = -5_000_000_000i64; // companion − device
        let mut m = StampMapper::new(StampMode::Device, floor, exposure, 10_000_000_000);
        let mut worst_late = 0i64;
        for k in 0..3000u64 {
            let start = 1_000_000_000 + k * period; // exposure start, companion clock
            let d = (start as i64 - theta) as u64;
            // Jitter up to 4 ms, pseudo-random; one frame in 50 arrives with the least delay.
            let jitter = if k % 50 == 7 {
                0
            } else {
                (k * 7919 % 4000) * 1000
            };
            let a = start + floor + jitter;
            let s = m.stamp(Some(d), a);
            let truth = start + exposure / 2;
            let err = s as i64 - truth as i64;
            if k > 60 {
                assert_eq!(err, 0, "frame {k}");
            }
            worst_late = worst_late.max(err);
            assert!(s <= a);
        }
        // Before the first least-delay frame the estimate is late by at most the jitter.
        assert!(worst_late <= 4_000_000, "{worst_late}");
        assert_eq!(m.resets(), 0);
    }

    #[test]
    fn a_drifting_clock_is_followed_within_the_window() {
        let period = 33_333_333u64; // 30 Hz
        let mut m = StampMapper::new(StampMode::Device, 0, 0, 10_000_000_000);
        let ppm = 50.0;
        for k in 0..30 * 120u64 {
            let t = 1_000_000_000 + k * period;
            let d = (t as f64 * (1.0 + ppm * 1e-6)) as u64 + 777;
            let jitter = (k % 3) * 300_000;
            let s = m.stamp(Some(d), t + jitter);
            // 50 ppm over a 10 s window: at most 0.5 ms, plus the 0.3 ms jitter's spacing.
            assert!(
                (s as i64 - t as i64).abs() < 600_000 + 300_000,
                "frame {k}: {}",
                s as i64 - t as i64
            );
        }
    }

    #[test]
    fn a_restarted_camera_restarts_the_estimate() {
        let mut m = StampMapper::new(StampMode::Device, 0, 0, 10_000_000_000);
        for k in 0..100u64 {
            m.stamp(
                Some(10_000_000_000 + k * 1_000_000),
                50_000_000_000 + k * 1_000_000,
            );
        }
        // The camera reboots: its clock starts near zero.
        let s = m.stamp(Some(1_000), 50_200_000_000);
        assert_eq!(s, 50_200_000_000);
        assert_eq!(m.resets(), 1);
        let s = m.stamp(Some(1_001_000), 50_201_000_000 + 500_000);
        assert_eq!(s, 50_201_000_000);
    }

    #[test]
    fn arrival_stamps_subtract_the_latency() {
        let mut m = StampMapper::new(StampMode::Arrival, 3_000_000, 2_000_000, 10_000_000_000);
        assert_eq!(m.stamp(Some(123), 10_000_000), 7_000_000);
        assert_eq!(m.stamp(None, 1_000_000), 0);
        let mut d = StampMapper::new(StampMode::Device, 3_000_000, 0, 10_000_000_000);
        assert_eq!(
            d.stamp(None, 10_000_000),
            7_000_000,
            "no device stamp: arrival"
        );
        assert_eq!(StampMode::parse("device"), Some(StampMode::Device));
        assert_eq!(StampMode::parse("exposure"), None);
    }
}
