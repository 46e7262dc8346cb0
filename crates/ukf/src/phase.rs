//! The shared 20 s timer phase, estimated jointly from every target (issue 6).
//!
//! All targets start on one signal, so their reversals begin at the same instants `t₀ + 20 k`.
//! Each observed start of a 180° spin (from any track) is a noisy sample of `t₀` modulo the
//! period; spins after a bump are not aligned with the timer and must not pull the estimate.
//! [`SharedPhase`] finds the consensus of the samples on the 20 s circle (the largest set that
//! agrees with one of them within the gate, RANSAC-like over every sample) and takes its
//! weighted circular mean: bump spins fall at random phases, rarely agree with each other, and
//! cannot drag the clock whenever they arrive. A consensus is ranked first by how many distinct
//! periods its samples come from (true reversals recur every period; two robots bumping into
//! each other spin at one instant and would otherwise form a pair), then by its size, then by
//! its spread. O(n²) in the samples kept.

/// Estimate of the timer's offset `t₀` modulo the period.
#[derive(Debug, Clone, PartialEq)]
pub struct SharedPhase {
    /// Timer period `[s]` (20 for the firmware).
    pub period: f64,
    /// Two samples agree when they differ by less than this many combined σ `[-]`.
    pub gate_sigmas: f64,
    /// Observed spin starts modulo the period, with their σ `[s]`.
    samples: Vec<(f64, f64)>,
    /// The period index (`floor(t / period)`) of each sample.
    periods: Vec<i64>,
}

/// What became of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sample {
    /// Part of the consensus: a timer reversal.
    Accepted,
    /// Outside the consensus (a bump spin), or not a number.
    Rejected,
}

impl SharedPhase {
    /// An empty estimate for a timer of `period` `[s]`.
    pub fn new(period: f64) -> SharedPhase {
        SharedPhase {
            period,
            gate_sigmas: 3.0,
            samples: Vec::new(),
            periods: Vec::new(),
        }
    }

    /// Signed difference `a − b` on the period's circle `[s]`.
    fn diff(&self, a: f64, b: f64) -> f64 {
        (a - b + 0.5 * self.period).rem_euclid(self.period) - 0.5 * self.period
    }

    fn agree(&self, a: (f64, f64), b: (f64, f64)) -> bool {
        self.diff(a.0, b.0).abs() <= self.gate_sigmas * (a.1 * a.1 + b.1 * b.1).sqrt()
    }

    /// The consensus: the samples agreeing with the best-supported sample (the most
    /// agreeing, ties to the tightest), by index.
    fn inliers(&self) -> Vec<usize> {
        let mut best: Vec<usize> = Vec::new();
        let mut best_key = (0usize, 0usize, f64::NEG_INFINITY);
        for &c in &self.samples {
            let set: Vec<usize> = (0..self.samples.len())
                .filter(|&j| self.agree(c, self.samples[j]))
                .collect();
            let spread: f64 = set
                .iter()
                .map(|&j| self.diff(self.samples[j].0, c.0).powi(2))
                .sum();
            let mut ks: Vec<i64> = set.iter().map(|&j| self.periods[j]).collect();
            ks.sort_unstable();
            ks.dedup();
            let key = (ks.len(), set.len(), -spread);
            if key.0 > best_key.0
                || (key.0 == best_key.0
                    && (key.1 > best_key.1 || (key.1 == best_key.1 && key.2 > best_key.2)))
            {
                best = set;
                best_key = key;
            }
        }
        best
    }

    /// Adds the observed start time `t` `[s]` of a 180° spin with standard deviation `sigma`
    /// `[s]`; says whether it joins the consensus.
    pub fn add(&mut self, t: f64, sigma: f64) -> Sample {
        if !(t.is_finite() && sigma.is_finite() && sigma > 0.0) {
            return Sample::Rejected;
        }
        self.samples.push((t.rem_euclid(self.period), sigma));
        self.periods.push((t / self.period).floor() as i64);
        let last = self.samples.len() - 1;
        if self.inliers().contains(&last) {
            Sample::Accepted
        } else {
            Sample::Rejected
        }
    }

    /// `(t₀ mod period, its standard deviation)` `[s]`: the inverse-variance weighted
    /// circular mean of the consensus.
    pub fn estimate(&self) -> Option<(f64, f64)> {
        let set = self.inliers();
        if set.is_empty() {
            return None;
        }
        let (mut s, mut c, mut w) = (0.0, 0.0, 0.0);
        for &j in &set {
            let (t, sd) = self.samples[j];
            let a = std::f64::consts::TAU * t / self.period;
            let wj = 1.0 / (sd * sd);
            s += wj * a.sin();
            c += wj * a.cos();
            w += wj;
        }
        let mean =
            s.atan2(c).rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * self.period;
        Some((mean, (1.0 / w).sqrt()))
    }

    /// The phase of the timer at time `t` `[s]`: time since the last reversal started.
    pub fn phase_at(&self, t: f64) -> Option<f64> {
        self.estimate()
            .map(|(t0, _)| (t - t0).rem_euclid(self.period))
    }

    /// Every sample kept: `(start mod period, σ)` `[s]`.
    pub fn samples(&self) -> &[(f64, f64)] {
        &self.samples
    }

    /// Samples in the consensus and samples outside it (bump spins).
    pub fn counts(&self) -> (usize, usize) {
        let n = self.inliers().len();
        (n, self.samples.len() - n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_around_the_period() {
        // Samples either side of 0 = 20 s average to 0, not 10.
        let mut p = SharedPhase::new(20.0);
        p.add(19.9, 0.1);
        p.add(40.1, 0.1);
        let (m, sd) = p.estimate().unwrap();
        assert!(m.min(20.0 - m) < 1e-9, "{m}");
        assert!((sd - 0.1 / 2f64.sqrt()).abs() < 1e-12);
        assert!((p.phase_at(45.0).unwrap() - 5.0).abs() < 1e-9);
        assert_eq!(SharedPhase::new(20.0).estimate(), None);
        assert_eq!(p.add(f64::NAN, 0.1), Sample::Rejected);
    }
}
