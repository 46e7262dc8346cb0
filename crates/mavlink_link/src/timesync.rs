//! The autopilot's clock on the companion's: TIMESYNC round trips (as PX4's `Timesync` and
//! MAVROS's `sys_time` plugin run them) fitted to `autopilot = offset + (1 + skew) · companion`.
//!
//! The companion sends `TIMESYNC { tc1: 0, ts1: t_send }` (its own clock `[ns]`); the
//! autopilot answers `{ tc1: its clock [ns], ts1: t_send }`. At receipt `t_recv` the autopilot's
//! stamp belongs to the round trip's midpoint `(t_send + t_recv) / 2`. Samples whose round trip
//! exceeds `max_rtt` are dropped (a queued reply says little about when it was stamped). The
//! newest `window` samples are fitted by least squares (offset and skew, in `f64` about the
//! window's mean so the nanosecond magnitudes cancel); with fewer than 2 samples, or a span too
//! short to see a drift, the skew is 0.

use std::collections::VecDeque;

/// Settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TimesyncConfig {
    /// Samples fitted `[-]`.
    pub window: usize,
    /// Longest round trip kept `[ns]`.
    pub max_rtt_ns: u64,
    /// Shortest span of samples the skew is fitted over `[ns]`.
    pub min_skew_span_ns: u64,
    /// Samples needed before stamps are mapped `[-]`.
    pub min_samples: usize,
}

impl Default for TimesyncConfig {
    fn default() -> Self {
        TimesyncConfig {
            window: 32,
            max_rtt_ns: 10_000_000,
            min_skew_span_ns: 2_000_000_000,
            min_samples: 3,
        }
    }
}

/// The estimator.
#[derive(Debug, Clone)]
pub struct Timesync {
    cfg: TimesyncConfig,
    /// `(companion midpoint, autopilot stamp)` `[ns]`.
    samples: VecDeque<(u64, u64)>,
    /// `(companion reference, autopilot at that reference, skew)`.
    fit: Option<(f64, f64, f64)>,
    rtt_ns: Option<u64>,
    rejected: u64,
}

impl Timesync {
    /// No samples yet.
    pub fn new(cfg: TimesyncConfig) -> Timesync {
        Timesync {
            cfg,
            samples: VecDeque::new(),
            fit: None,
            rtt_ns: None,
            rejected: 0,
        }
    }

    /// A reply: our send time `sent_ns` (its `ts1`), the autopilot's stamp `remote_ns` (its
    /// `tc1`) and our receive time `received_ns`, all `[ns]`. Returns whether it was kept.
    pub fn sample(&mut self, sent_ns: u64, remote_ns: u64, received_ns: u64) -> bool {
        let Some(rtt) = received_ns.checked_sub(sent_ns) else {
            self.rejected += 1;
            return false;
        };
        if rtt > self.cfg.max_rtt_ns || remote_ns == 0 {
            self.rejected += 1;
            return false;
        }
        self.rtt_ns = Some(rtt);
        self.samples.push_back((sent_ns + rtt / 2, remote_ns));
        while self.samples.len() > self.cfg.window.max(2) {
            self.samples.pop_front();
        }
        self.refit();
        true
    }

    fn refit(&mut self) {
        let n = self.samples.len() as f64;
        let c0 = self.samples[0].0 as f64;
        let a0 = self.samples[0].1 as f64;
        // About the first sample (exact in f64 for spans below 2^53 ns), then about the mean.
        let (mut sc, mut sa) = (0.0, 0.0);
        for &(c, a) in &self.samples {
            sc += c as f64 - c0;
            sa += a as f64 - a0;
        }
        let (mc, ma) = (sc / n, sa / n);
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for &(c, a) in &self.samples {
            let (x, y) = (c as f64 - c0 - mc, a as f64 - a0 - ma);
            sxx += x * x;
            sxy += x * y;
        }
        let span = self.samples.back().map_or(0, |s| s.0) - self.samples[0].0;
        let skew = if self.samples.len() >= 2 && span >= self.cfg.min_skew_span_ns && sxx > 0.0 {
            sxy / sxx - 1.0
        } else {
            0.0
        };
        self.fit = Some((c0 + mc, a0 + ma, skew));
    }

    /// Whether stamps can be mapped.
    pub fn converged(&self) -> bool {
        self.samples.len() >= self.cfg.min_samples
    }

    /// The autopilot's clock minus ours at our time `companion_ns` `[ns]`.
    pub fn offset_ns(&self, companion_ns: u64) -> Option<f64> {
        let (c, a, skew) = self.fit?;
        let x = companion_ns as f64 - c;
        Some(a + (1.0 + skew) * x - companion_ns as f64)
    }

    /// The fitted drift of the autopilot's clock against ours `[-]` (1e-6 = 1 ppm).
    pub fn skew(&self) -> Option<f64> {
        self.fit.map(|f| f.2)
    }

    /// The newest round trip `[ns]`.
    pub fn rtt_ns(&self) -> Option<u64> {
        self.rtt_ns
    }

    /// Replies dropped (too slow, or answering a request from the future).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// An autopilot stamp `[ns]` on our clock `[ns]`, once converged.
    pub fn to_companion(&self, autopilot_ns: u64) -> Option<u64> {
        if !self.converged() {
            return None;
        }
        let (c, a, skew) = self.fit?;
        let t = c + (autopilot_ns as f64 - a) / (1.0 + skew);
        (t.is_finite() && t >= 0.0).then(|| t.round() as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An autopilot clock `offset + (1 + drift) t` answering after `delay_up` and returning
    /// after `delay_down` (ns).
    fn exchange(ts: &mut Timesync, t: u64, offset: f64, drift: f64, up: u64, down: u64) -> bool {
        let remote = (offset + (1.0 + drift) * (t + up) as f64) as u64;
        ts.sample(t, remote, t + up + down)
    }

    #[test]
    fn recovers_offset_and_drift_and_maps_stamps_to_within_the_asymmetry() {
        // The autopilot booted 83 s after us (offset -83 s) and its clock runs 40 ppm fast.
        let (offset, drift) = (-83.0e9, 40e-6);
        let mut ts = Timesync::new(TimesyncConfig::default());
        // One exchange every 100 ms starting at t = 100 s, 1 ms each way.
        for k in 0..200u64 {
            let t = 100_000_000_000 + k * 100_000_000;
            assert!(exchange(&mut ts, t, offset, drift, 1_000_000, 1_000_000));
        }
        let skew = ts.skew().unwrap();
        assert!((skew - drift).abs() < 1e-7, "skew {skew}");
        // A stamp the autopilot made at our t = 125 s maps back to 125 s (±1 µs: rounding).
        let t = 125_000_000_000u64;
        let remote = (offset + (1.0 + drift) * t as f64) as u64;
        let back = ts.to_companion(remote).unwrap();
        assert!(back.abs_diff(t) < 1_000, "{back} vs {t}");
        // And 60 s later the drift (2.4 ms by then) is still accounted for.
        let t = 185_000_000_000u64;
        let remote = (offset + (1.0 + drift) * t as f64) as u64;
        assert!(ts.to_companion(remote).unwrap().abs_diff(t) < 20_000);
        assert_eq!(ts.rtt_ns(), Some(2_000_000));
    }

    #[test]
    fn an_asymmetric_path_biases_by_half_the_difference_and_slow_replies_are_dropped() {
        let mut ts = Timesync::new(TimesyncConfig::default());
        for k in 0..10u64 {
            let t = 1_000_000_000 + k * 100_000_000;
            exchange(&mut ts, t, 5.0e9, 0.0, 3_000_000, 1_000_000);
        }
        // 3 ms up, 1 ms down: the midpoint is 1 ms early of the true stamp time.
        let off = ts.offset_ns(1_500_000_000).unwrap();
        assert!((off - (5.0e9 + 1.0e6)).abs() < 10.0, "{off}");
        assert!(!exchange(
            &mut ts,
            3_000_000_000,
            5.0e9,
            0.0,
            30_000_000,
            1_000_000
        ));
        assert!(!ts.sample(10, 5, 5));
        assert_eq!(ts.rejected(), 2);
    }

    #[test]
    fn nothing_is_mapped_before_enough_samples() {
        let mut ts = Timesync::new(TimesyncConfig::default());
        assert_eq!(ts.to_companion(1), None);
        exchange(&mut ts, 1_000_000, 1e9, 0.0, 100, 100);
        assert_eq!(ts.to_companion(2_000_000_000), None);
        assert_eq!(ts.skew(), Some(0.0));
    }
}
