//! The event queue: events ordered by (virtual time, insertion sequence).
//!
//! Why the sequence: two events at the same nanosecond (a packet released exactly at a tick,
//! two nodes whose clocks agree to the nanosecond) must run in one fixed order, or a run would
//! not repeat byte for byte. Insertion order is that order: it depends only on what happened
//! before, never on a hash, an address or the host.

use std::cmp::{Ordering, Reverse};
use std::collections::BinaryHeap;

/// One queued event.
#[derive(Debug)]
struct Entry<E> {
    at: i64,
    seq: u64,
    event: E,
}

impl<E> PartialEq for Entry<E> {
    fn eq(&self, other: &Self) -> bool {
        (self.at, self.seq) == (other.at, other.seq)
    }
}
impl<E> Eq for Entry<E> {}
impl<E> PartialOrd for Entry<E> {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl<E> Ord for Entry<E> {
    fn cmp(&self, other: &Self) -> Ordering {
        (self.at, self.seq).cmp(&(other.at, other.seq))
    }
}

/// A min-queue of events keyed by `(time in ns, sequence)`.
#[derive(Debug)]
pub(crate) struct EventQueue<E> {
    heap: BinaryHeap<Reverse<Entry<E>>>,
    next_seq: u64,
    popped: u64,
}

impl<E> EventQueue<E> {
    pub(crate) fn new() -> Self {
        EventQueue {
            heap: BinaryHeap::new(),
            next_seq: 0,
            popped: 0,
        }
    }

    /// Queue `event` at time `at` (ns of true reference time), after every event already
    /// queued for the same time.
    pub(crate) fn push(&mut self, at: i64, event: E) {
        let seq = self.next_seq;
        self.next_seq += 1;
        self.heap.push(Reverse(Entry { at, seq, event }));
    }

    /// The earliest event.
    pub(crate) fn pop(&mut self) -> Option<(i64, E)> {
        let Reverse(entry) = self.heap.pop()?;
        self.popped += 1;
        Some((entry.at, entry.event))
    }

    /// Time of the earliest event.
    pub(crate) fn peek_time(&self) -> Option<i64> {
        self.heap.peek().map(|Reverse(e)| e.at)
    }

    /// Events handled so far.
    pub(crate) fn popped(&self) -> u64 {
        self.popped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_time_events_leave_in_insertion_order() {
        let mut q = EventQueue::new();
        q.push(20, "late");
        q.push(10, "first");
        q.push(10, "second");
        q.push(5, "earliest");
        let order: Vec<_> = std::iter::from_fn(|| q.pop()).collect();
        assert_eq!(
            order,
            [(5, "earliest"), (10, "first"), (10, "second"), (20, "late")]
        );
        assert_eq!(q.popped(), 4);
        assert_eq!(q.peek_time(), None);
    }
}
