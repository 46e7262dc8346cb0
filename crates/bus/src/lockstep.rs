//! Lockstep: bulk-synchronous rounds on one thread, so a simulated run is reproducible bit
//! for bit and costs nothing when idle.
//!
//! After the source (the simulator, or a log in `m7 replay`) has published tick k at time
//! `t_k`, [`crate::Graph::settle`] runs rounds on the calling thread. At the start of a round
//! it takes a snapshot of how many messages each topic has had published ([`Tally`]). A stage
//! steps in the round when it has unread inputs up to that snapshot, or, in the round's first
//! round only, when the timer it declared ([`crate::Stage::deadline_ns`]) is due (`≤ t_k`).
//! Stages step one after another in the order they were added; each receives from every input
//! **only up to the snapshot** — nothing published during the round — sorted into the canonical
//! order (stamp, topic, sequence number). What it publishes waits for the next round. Rounds
//! repeat until no stage has unread inputs: then every input stamped ≤ `t_k` has been consumed
//! and every output published, and the world may advance.
//!
//! What a stage sees in a step and the order it sees it in depend only on earlier rounds,
//! never on threads or timing, so two runs with the same seed publish identical messages
//! whatever the machine load. This needs one publisher per topic inside the graph (enforced by
//! [`crate::Graph`]): iceoryx2 delivers one publisher's samples in order. A round with nothing
//! to do costs a scan of the stages' input counters: no thread is woken (copper-rs runs its
//! tasks on one deterministic thread the same way).

use std::sync::atomic::{AtomicU64, Ordering};

/// Publications per topic ([`msgs::TOPICS`] index), counted by every outbox of a lockstep graph.
#[derive(Debug)]
pub struct Tally {
    published: Vec<AtomicU64>,
}

impl Default for Tally {
    fn default() -> Self {
        Tally {
            published: (0..msgs::TOPICS.len()).map(|_| AtomicU64::new(0)).collect(),
        }
    }
}

impl Tally {
    /// Records one publication on topic `t`.
    pub fn published(&self, t: usize) {
        if let Some(p) = self.published.get(t) {
            p.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Publications on topic `t` so far.
    pub fn count(&self, t: usize) -> u64 {
        self.published
            .get(t)
            .map_or(0, |p| p.load(Ordering::Relaxed))
    }

    /// Writes the counts of every topic into `snapshot` (resized to the topic count).
    pub fn snapshot(&self, snapshot: &mut Vec<u64>) {
        snapshot.clear();
        snapshot.extend(self.published.iter().map(|p| p.load(Ordering::Relaxed)));
    }
}
