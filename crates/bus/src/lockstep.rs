//! Lockstep: bulk-synchronous rounds that make a simulated run reproducible bit for bit.
//!
//! After the source (the simulator) has published tick k, [`crate::Graph::settle`] runs rounds:
//!
//! 1. **receive**: every stage moves everything waiting in its subscribers into its inbox. No
//!    stage publishes during this phase, so each inbox holds exactly what was published before
//!    the round started.
//! 2. **process**: every stage with a non-empty inbox sorts it into the canonical order
//!    (stamp, topic, sequence number) and runs one step; what it publishes waits for the next
//!    round.
//!
//! Rounds repeat until a receive phase finds nothing anywhere: then every input stamped ≤ k has
//! been consumed and every output published, and the world may advance. Since what a stage sees
//! in a step and the order it sees it in depend only on earlier rounds, never on thread timing,
//! two runs with the same seed publish identical messages whatever the machine load. Stages
//! sleep on a condition variable between phases (no spinning).

use std::sync::{Condvar, Mutex, MutexGuard};

/// What the stages are asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Nothing yet.
    Idle,
    /// Drain subscribers into the inbox.
    Receive,
    /// Step on the inbox.
    Process,
    /// Finish and exit.
    Stop,
}

#[derive(Debug)]
struct State {
    generation: u64,
    phase: Phase,
    pending: usize,
    received: usize,
    error: Option<(String, String)>,
}

/// The shared barrier between the graph (coordinator) and its lockstep stages.
#[derive(Debug)]
pub struct Control {
    state: Mutex<State>,
    work: Condvar,
    done: Condvar,
    workers: Mutex<usize>,
}

impl Default for Control {
    fn default() -> Self {
        Control {
            state: Mutex::new(State {
                generation: 0,
                phase: Phase::Idle,
                pending: 0,
                received: 0,
                error: None,
            }),
            work: Condvar::new(),
            done: Condvar::new(),
            workers: Mutex::new(0),
        }
    }
}

impl Control {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A poisoned lock means a stage panicked while holding it; the state is still usable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Registers one more stage taking part in the rounds.
    pub fn add_worker(&self) {
        *self.workers.lock().unwrap_or_else(|p| p.into_inner()) += 1;
    }

    /// Removes a stage (it exited).
    pub fn remove_worker(&self) {
        *self.workers.lock().unwrap_or_else(|p| p.into_inner()) -= 1;
    }

    /// Worker side: blocks until a phase newer than `seen` starts; returns it.
    pub fn wait_phase(&self, seen: &mut u64) -> Phase {
        let mut s = self.lock();
        while s.generation == *seen {
            s = self.work.wait(s).unwrap_or_else(|p| p.into_inner());
        }
        *seen = s.generation;
        s.phase
    }

    /// Worker side: the phase is done; `received` inputs were drained; `error` if the step failed.
    pub fn finish_phase(&self, received: usize, error: Option<(String, String)>) {
        let mut s = self.lock();
        s.received += received;
        if s.error.is_none() {
            s.error = error;
        }
        s.pending -= 1;
        if s.pending == 0 {
            self.done.notify_all();
        }
    }

    /// Coordinator side: runs one phase on every worker and waits for all of them. Returns the
    /// number of inputs drained (receive phase) or the first error (stage name, message).
    pub fn run_phase(&self, phase: Phase) -> Result<usize, (String, String)> {
        let workers = *self.workers.lock().unwrap_or_else(|p| p.into_inner());
        let mut s = self.lock();
        s.phase = phase;
        s.generation += 1;
        s.pending = workers;
        s.received = 0;
        self.work.notify_all();
        while s.pending > 0 {
            s = self.done.wait(s).unwrap_or_else(|p| p.into_inner());
        }
        match s.error.take() {
            Some(e) => Err(e),
            None => Ok(s.received),
        }
    }

    /// Coordinator side: rounds until quiescent; returns the number of rounds that did work.
    pub fn settle(&self) -> Result<usize, (String, String)> {
        let mut rounds = 0;
        loop {
            if self.run_phase(Phase::Receive)? == 0 {
                return Ok(rounds);
            }
            self.run_phase(Phase::Process)?;
            rounds += 1;
        }
    }
}
