//! A lock-free single-producer single-consumer ring of small events, so that the real-time
//! loop can report what happened (entered safe mode, resumed, ...) without logging: a
//! low-priority thread drains it and logs. Fixed capacity; a full ring drops the event and
//! counts it rather than block.

use core::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

/// One event: a kind and a code chosen by the producer, and the cycle it happened in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    /// What happened (producer-defined).
    pub kind: u8,
    /// Detail, e.g. a reason code (producer-defined).
    pub code: u8,
    /// Cycle number (48 bits kept).
    pub cycle: u64,
}

impl Event {
    fn pack(self) -> u64 {
        (u64::from(self.kind) << 56) | (u64::from(self.code) << 48) | (self.cycle & ((1 << 48) - 1))
    }
    fn unpack(v: u64) -> Event {
        Event {
            kind: (v >> 56) as u8,
            code: (v >> 48) as u8,
            cycle: v & ((1 << 48) - 1),
        }
    }
}

/// SPSC ring of [`Event`]s with capacity `CAP` (a power of two).
#[derive(Debug)]
pub struct EventRing<const CAP: usize> {
    slots: [AtomicU64; CAP],
    head: AtomicUsize,
    tail: AtomicUsize,
    dropped: AtomicU64,
}

impl<const CAP: usize> Default for EventRing<CAP> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const CAP: usize> EventRing<CAP> {
    /// An empty ring.
    pub fn new() -> Self {
        const { assert!(CAP.is_power_of_two()) };
        EventRing {
            slots: core::array::from_fn(|_| AtomicU64::new(0)),
            head: AtomicUsize::new(0),
            tail: AtomicUsize::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    /// Producer side (the loop): never blocks, never allocates. Returns `false` when full.
    pub fn push(&self, e: Event) -> bool {
        let head = self.head.load(Ordering::Relaxed);
        let tail = self.tail.load(Ordering::Acquire);
        if head.wrapping_sub(tail) >= CAP {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        self.slots[head % CAP].store(e.pack(), Ordering::Relaxed);
        self.head.store(head.wrapping_add(1), Ordering::Release);
        true
    }

    /// Consumer side (the logger thread).
    pub fn pop(&self) -> Option<Event> {
        let tail = self.tail.load(Ordering::Relaxed);
        let head = self.head.load(Ordering::Acquire);
        if tail == head {
            return None;
        }
        let v = self.slots[tail % CAP].load(Ordering::Relaxed);
        self.tail.store(tail.wrapping_add(1), Ordering::Release);
        Some(Event::unpack(v))
    }

    /// Events dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_come_out_in_order_and_overflow_is_counted() {
        let ring = EventRing::<4>::new();
        for c in 0..6 {
            ring.push(Event {
                kind: 1,
                code: c as u8,
                cycle: c,
            });
        }
        assert_eq!(ring.dropped(), 2);
        let got: Vec<u64> = core::iter::from_fn(|| ring.pop())
            .map(|e| e.cycle)
            .collect();
        assert_eq!(got, vec![0, 1, 2, 3]);
        assert!(ring.push(Event {
            kind: 2,
            code: 9,
            cycle: (1 << 47) + 5
        }));
        assert_eq!(
            ring.pop(),
            Some(Event {
                kind: 2,
                code: 9,
                cycle: (1 << 47) + 5
            })
        );
    }

    #[test]
    fn producer_and_consumer_threads_agree() {
        let ring = std::sync::Arc::new(EventRing::<64>::new());
        let r = ring.clone();
        let producer = std::thread::Builder::new()
            .name("producer".into())
            .spawn(move || {
                let mut sent = 0u64;
                while sent < 10_000 {
                    if r.push(Event {
                        kind: 0,
                        code: 0,
                        cycle: sent,
                    }) {
                        sent += 1;
                    }
                }
            })
            .unwrap();
        let mut expect = 0;
        while expect < 10_000 {
            if let Some(e) = ring.pop() {
                assert_eq!(e.cycle, expect);
                expect += 1;
            }
        }
        producer.join().unwrap();
    }
}
