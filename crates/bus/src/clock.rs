//! Clocks: where `now` comes from.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A source of the run's time `[ns]`.
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Time since the start of the run `[ns]`.
    fn now_ns(&self) -> u64;
}

/// Real time: monotonic nanoseconds since the clock was created.
#[derive(Debug)]
pub struct MonotonicClock {
    start: Instant,
}

impl MonotonicClock {
    /// Starts counting now.
    pub fn new() -> Self {
        MonotonicClock {
            start: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        self.start.elapsed().as_nanos() as u64
    }
}

/// Simulated time, advanced only by the simulation (the graph's [`crate::Source`]).
#[derive(Debug, Default)]
pub struct SimClock {
    ns: AtomicU64,
}

impl SimClock {
    /// Starts at 0.
    pub fn new() -> Self {
        Self::default()
    }
    /// Sets the simulated time `[ns]`; time never runs backwards (a smaller value is ignored).
    pub fn set_ns(&self, ns: u64) {
        self.ns.fetch_max(ns, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.ns.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_is_monotonic_and_set_by_hand() {
        let c = SimClock::new();
        assert_eq!(c.now_ns(), 0);
        c.set_ns(5_000);
        c.set_ns(4_000);
        assert_eq!(c.now_ns(), 5_000);
    }

    #[test]
    fn monotonic_clock_advances() {
        let c = MonotonicClock::new();
        let a = c.now_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        assert!(c.now_ns() >= a + 2_000_000);
    }
}
