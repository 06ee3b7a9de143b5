//! Which worker computes which task of an iteration: plain bookkeeping, no network. Slots (the
//! tasks' places in the meta-batch) are pending, running on a worker since some instant, or
//! done. A slot whose worker died or overran its timeout goes back to pending; the first result
//! for a slot is taken and any later one dropped, so nothing is lost or counted twice.

use std::time::{Duration, Instant};

#[derive(Debug, Clone, PartialEq)]
enum Slot {
    Pending,
    Running { worker: String, since: Instant },
    Done,
}

/// What became of a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accepted {
    /// The slot's first result: use it.
    Taken,
    /// The slot already had its result (a re-assigned task answered twice): drop it.
    Duplicate,
    /// No such slot.
    Unknown,
}

/// The slots of one iteration.
#[derive(Debug, Clone)]
pub struct Dispatch {
    slots: Vec<Slot>,
    /// `carried` Adam state: each task needs the state the previous one left, so only the
    /// first slot not yet done may run.
    sequential: bool,
}

impl Dispatch {
    /// `n` pending slots.
    pub fn new(n: usize, sequential: bool) -> Self {
        Self {
            slots: vec![Slot::Pending; n],
            sequential,
        }
    }

    /// Gives `worker` (idle) the next slot it may run, marking it running since `now`.
    pub fn assign(&mut self, worker: &str, now: Instant) -> Option<usize> {
        let slot = if self.sequential {
            let first = self.slots.iter().position(|s| *s != Slot::Done)?;
            (self.slots[first] == Slot::Pending).then_some(first)?
        } else {
            self.slots.iter().position(|s| *s == Slot::Pending)?
        };
        self.slots[slot] = Slot::Running {
            worker: worker.to_string(),
            since: now,
        };
        Some(slot)
    }

    /// Records a result for `slot`.
    pub fn accept(&mut self, slot: usize) -> Accepted {
        match self.slots.get(slot) {
            None => Accepted::Unknown,
            Some(Slot::Done) => Accepted::Duplicate,
            Some(_) => {
                self.slots[slot] = Slot::Done;
                Accepted::Taken
            }
        }
    }

    /// `worker` failed `slot` (an error reply, no reply): the slot is pending again unless it
    /// was done or has meanwhile gone to another worker.
    pub fn failed(&mut self, slot: usize, worker: &str) {
        if let Some(Slot::Running { worker: w, .. }) = self.slots.get(slot)
            && w == worker
        {
            self.slots[slot] = Slot::Pending;
        }
    }

    /// Slots running on workers that `alive` says are gone, or for longer than `timeout`, go
    /// back to pending; returns them with their workers.
    pub fn reclaim(
        &mut self,
        alive: impl Fn(&str) -> bool,
        now: Instant,
        timeout: Duration,
    ) -> Vec<(usize, String)> {
        let mut out = Vec::new();
        for (i, slot) in self.slots.iter_mut().enumerate() {
            if let Slot::Running { worker, since } = slot
                && (!alive(worker) || now.duration_since(*since) > timeout)
            {
                out.push((i, std::mem::take(worker)));
                *slot = Slot::Pending;
            }
        }
        out
    }

    /// Every slot has its result.
    pub fn is_done(&self) -> bool {
        self.slots.iter().all(|s| *s == Slot::Done)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_slots_go_to_idle_workers_once() {
        let now = Instant::now();
        let mut d = Dispatch::new(3, false);
        assert_eq!(d.assign("a", now), Some(0));
        assert_eq!(d.assign("b", now), Some(1));
        assert_eq!(d.assign("c", now), Some(2));
        assert_eq!(d.assign("d", now), None);
        assert_eq!(d.accept(1), Accepted::Taken);
        assert_eq!(d.accept(1), Accepted::Duplicate);
        assert_eq!(d.accept(9), Accepted::Unknown);
        assert!(!d.is_done());
        assert_eq!(d.accept(0), Accepted::Taken);
        assert_eq!(d.accept(2), Accepted::Taken);
        assert!(d.is_done());
    }

    #[test]
    fn a_dead_or_slow_worker_loses_its_slot_and_a_late_answer_is_dropped() {
        let t0 = Instant::now();
        let mut d = Dispatch::new(2, false);
        d.assign("a", t0);
        d.assign("b", t0);
        // `a` died.
        let back = d.reclaim(|w| w != "a", t0, Duration::from_secs(10));
        assert_eq!(back, vec![(0, "a".to_string())]);
        assert_eq!(d.assign("b2", t0), Some(0));
        // `b` is slow: past the timeout its slot is pending again.
        let later = t0 + Duration::from_secs(11);
        let back = d.reclaim(|_| true, later, Duration::from_secs(10));
        assert_eq!(back.len(), 2);
        assert_eq!(d.assign("c", later), Some(0));
        assert_eq!(d.assign("b2", later), Some(1));
        // The slow `b` answers slot 1 first: taken; b2's answer is then a duplicate.
        assert_eq!(d.accept(1), Accepted::Taken);
        assert_eq!(d.accept(1), Accepted::Duplicate);
        // A failure reported by a worker that no longer holds the slot changes nothing.
        d.failed(0, "b2");
        assert_eq!(d.assign("x", later), None);
        d.failed(0, "c");
        assert_eq!(d.assign("x", later), Some(0));
    }

    #[test]
    fn sequential_slots_run_one_at_a_time_in_order() {
        let now = Instant::now();
        let mut d = Dispatch::new(3, true);
        assert_eq!(d.assign("a", now), Some(0));
        assert_eq!(d.assign("b", now), None);
        d.accept(0);
        assert_eq!(d.assign("b", now), Some(1));
        d.failed(1, "b");
        assert_eq!(d.assign("a", now), Some(1));
        d.accept(1);
        assert_eq!(d.assign("a", now), Some(2));
        d.accept(2);
        assert!(d.is_done());
        assert_eq!(d.assign("a", now), None);
    }
}
