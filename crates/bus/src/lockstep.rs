//! Lockstep: bulk-synchronous rounds that make a simulated run reproducible bit for bit.
//!
//! After the source (the simulator) has published tick k, [`crate::Graph::settle`] runs rounds.
//! At the start of a round the graph takes a snapshot of how many messages each topic has had
//! published so far, and wakes exactly the stages that have unread inputs (a publication marks
//! the topic's subscribing stages). Each woken stage receives from every input **only up to the
//! snapshot** — nothing published during the round — sorts that into the canonical order
//! (stamp, topic, sequence number) and steps on it; what it publishes waits for the next round.
//! Rounds repeat until no stage has unread inputs: then every input stamped ≤ k has been
//! consumed and every output published, and the world may advance.
//!
//! What a stage sees in a step and the order it sees it in therefore depend only on earlier
//! rounds, never on thread timing, so two runs with the same seed publish identical messages
//! whatever the machine load. This needs one publisher per topic inside the graph (enforced by
//! [`crate::Graph`]): iceoryx2 delivers one publisher's samples in order. Stages sleep on a
//! condition variable of their own between rounds; idle stages are not woken.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};

#[derive(Debug)]
struct State {
    /// Per worker: the last round it was asked to run, and whether it must stop.
    go: Vec<u64>,
    stop: bool,
    round: u64,
    pending: usize,
    /// Published counts per topic at the start of the current round.
    snapshot: Vec<u64>,
    error: Option<(String, String)>,
}

/// What a woken worker is asked to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Work {
    /// Run one round: receive each input up to `snapshot[topic]` messages in total, then step.
    Round {
        /// Published counts per topic ([`msgs::TOPICS`] index) at the round's start.
        snapshot: Vec<u64>,
    },
    /// Finish and exit.
    Stop,
}

/// The shared state of a lockstep graph: publication counts, who reads what, the barrier.
#[derive(Debug)]
pub struct Control {
    published: Vec<AtomicU64>,
    readers: Mutex<Vec<Vec<usize>>>,
    dirty: Mutex<Vec<AtomicBool>>,
    wake: Mutex<Vec<std::sync::Arc<Condvar>>>,
    state: Mutex<State>,
    done: Condvar,
}

impl Default for Control {
    fn default() -> Self {
        Control {
            published: (0..msgs::TOPICS.len()).map(|_| AtomicU64::new(0)).collect(),
            readers: Mutex::new(vec![Vec::new(); msgs::TOPICS.len()]),
            dirty: Mutex::new(Vec::new()),
            wake: Mutex::new(Vec::new()),
            state: Mutex::new(State {
                go: Vec::new(),
                stop: false,
                round: 0,
                pending: 0,
                snapshot: Vec::new(),
                error: None,
            }),
            done: Condvar::new(),
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A poisoned lock means a thread panicked while holding it; the data is still usable.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Control {
    /// Registers a worker reading the topics at `inputs` ([`msgs::TOPICS`] indexes); returns its
    /// index and the published counts to start its per-input consumption counters from.
    pub fn add_worker(&self, inputs: &[usize]) -> (usize, Vec<u64>) {
        let mut st = lock(&self.state);
        let id = st.go.len();
        let round = st.round;
        st.go.push(round);
        lock(&self.dirty).push(AtomicBool::new(false));
        lock(&self.wake).push(std::sync::Arc::new(Condvar::new()));
        let mut readers = lock(&self.readers);
        for &t in inputs {
            if let Some(r) = readers.get_mut(t) {
                r.push(id);
            }
        }
        let start = inputs
            .iter()
            .map(|&t| {
                self.published
                    .get(t)
                    .map_or(0, |p| p.load(Ordering::SeqCst))
            })
            .collect();
        (id, start)
    }

    /// Records one publication on topic `t`: counts it and marks its readers for the next round.
    pub fn published(&self, t: usize) {
        if let Some(p) = self.published.get(t) {
            p.fetch_add(1, Ordering::SeqCst);
            let readers = lock(&self.readers);
            let dirty = lock(&self.dirty);
            for &w in &readers[t] {
                dirty[w].store(true, Ordering::SeqCst);
            }
        }
    }

    /// Worker side: blocks until asked to run a round after `seen` (updated) or to stop.
    pub fn wait(&self, worker: usize, seen: &mut u64) -> Work {
        let cv = lock(&self.wake)[worker].clone();
        let mut st = lock(&self.state);
        loop {
            if st.stop {
                return Work::Stop;
            }
            if st.go[worker] > *seen {
                *seen = st.go[worker];
                return Work::Round {
                    snapshot: st.snapshot.clone(),
                };
            }
            st = cv.wait(st).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// Worker side: the round (or the stop) is done; `error` if the step failed.
    pub fn finish(&self, error: Option<(String, String)>) {
        let mut st = lock(&self.state);
        if st.error.is_none() {
            st.error = error;
        }
        st.pending = st.pending.saturating_sub(1);
        if st.pending == 0 {
            self.done.notify_all();
        }
    }

    fn wait_done<'a>(&self, mut st: MutexGuard<'a, State>) -> MutexGuard<'a, State> {
        while st.pending > 0 {
            st = self.done.wait(st).unwrap_or_else(|p| p.into_inner());
        }
        st
    }

    /// Coordinator side: runs rounds until no worker has unread inputs; returns the number of
    /// rounds, or the first error (stage name, message).
    pub fn settle(&self) -> Result<usize, (String, String)> {
        let mut rounds = 0;
        loop {
            let ready: Vec<usize> = {
                let dirty = lock(&self.dirty);
                (0..dirty.len())
                    .filter(|&w| dirty[w].swap(false, Ordering::SeqCst))
                    .collect()
            };
            if ready.is_empty() {
                return Ok(rounds);
            }
            let wake = lock(&self.wake).clone();
            let mut st = lock(&self.state);
            st.round += 1;
            st.snapshot = self
                .published
                .iter()
                .map(|p| p.load(Ordering::SeqCst))
                .collect();
            st.pending = ready.len();
            for &w in &ready {
                st.go[w] = st.round;
                wake[w].notify_one();
            }
            let mut st = self.wait_done(st);
            if let Some(e) = st.error.take() {
                return Err(e);
            }
            rounds += 1;
        }
    }

    /// Coordinator side: asks every worker to finish and waits for them.
    pub fn stop(&self) -> Result<(), (String, String)> {
        let wake = lock(&self.wake).clone();
        let mut st = lock(&self.state);
        st.stop = true;
        st.pending = st.go.len();
        for cv in &wake {
            cv.notify_one();
        }
        let mut st = self.wait_done(st);
        match st.error.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}
