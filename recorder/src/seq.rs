//! Completeness of one topic's stream: every sample carries `seq`, so what a recorder missed
//! is counted, not guessed. Pure.

use serde::{Deserialize, Serialize};

/// What one sample is, next to the one before it from the same publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// The first sample of a publisher instance (the recording's first, or a restart).
    First,
    /// The next one (`seq` one up), after `missing` samples that never reached the recorder.
    Next {
        /// Samples skipped before this one (0: none).
        missing: u64,
    },
    /// The same `seq` again (a lockstep plant re-publishes the state it waits on): not
    /// written twice.
    Repeat,
}

/// Counts of one topic over a recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicCounts {
    /// Samples written.
    pub written: u64,
    /// Samples lost by the recorder: seqs missing where its subscriber's buffer was full
    /// (the only way a safe-overflow queue drops a sample), between the first and the last
    /// sample of each publisher instance.
    pub gaps: u64,
    /// Seqs the publisher itself never sent: missing where the buffer was not full. A plant
    /// whose clock woke whole periods late catches up and skips their seqs (counted in its
    /// plant_status `deadline_misses`); a controller record skips states it never used.
    pub skipped: u64,
    /// Samples seen again with the same `seq` and not written again.
    pub repeats: u64,
    /// Times a new publisher instance started (a restarted plant or controller), after the
    /// first.
    pub restarts: u64,
    /// `seq` of the first sample written.
    pub first_seq: Option<u64>,
    /// `seq` of the last sample written.
    pub last_seq: Option<u64>,
}

/// Follows one topic's `seq` per publisher instance.
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqTracker {
    last: Option<(u64, u64)>,
    counts: TopicCounts,
}

impl SeqTracker {
    /// A tracker that has seen nothing.
    pub fn new() -> SeqTracker {
        SeqTracker::default()
    }

    /// Judges the sample `seq` of publisher `instance` (its instance id; 0 when the topic
    /// has none) and counts it. `buffer_was_full`: the sample came in a drain that found the
    /// subscriber's buffer full, so the seqs missing before it were lost by the recorder;
    /// otherwise the publisher skipped them.
    pub fn observe(&mut self, instance: u64, seq: u64, buffer_was_full: bool) -> Seen {
        let seen = match self.last {
            None => Seen::First,
            Some((inst, last)) if inst == instance && seq == last => Seen::Repeat,
            Some((inst, last)) if inst == instance && seq > last => Seen::Next {
                missing: seq - last - 1,
            },
            // Another instance, or the same one running backwards (a restart that kept its
            // id cannot happen, but a bridge without ids could): a new stream.
            Some(_) => {
                self.counts.restarts += 1;
                Seen::First
            }
        };
        match seen {
            Seen::Repeat => self.counts.repeats += 1,
            Seen::Next { missing } => {
                if buffer_was_full {
                    self.counts.gaps += missing;
                } else {
                    self.counts.skipped += missing;
                }
                self.written(instance, seq);
            }
            Seen::First => self.written(instance, seq),
        }
        seen
    }

    fn written(&mut self, instance: u64, seq: u64) {
        self.last = Some((instance, seq));
        self.counts.written += 1;
        self.counts.first_seq.get_or_insert(seq);
        self.counts.last_seq = Some(seq);
    }

    /// The counts so far.
    pub fn counts(&self) -> TopicCounts {
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_the_seqs_between_two_samples_and_repeats_are_not_written() {
        let mut t = SeqTracker::new();
        assert_eq!(t.observe(9, 5, false), Seen::First);
        assert_eq!(t.observe(9, 5, false), Seen::Repeat);
        assert_eq!(t.observe(9, 6, false), Seen::Next { missing: 0 });
        assert_eq!(t.observe(9, 10, true), Seen::Next { missing: 3 });
        // A jump while the buffer had room: the publisher skipped (a plant catching up).
        assert_eq!(t.observe(9, 13, false), Seen::Next { missing: 2 });
        let c = t.counts();
        assert_eq!(
            (c.written, c.gaps, c.skipped, c.repeats, c.restarts),
            (4, 3, 2, 1, 0)
        );
        assert_eq!((c.first_seq, c.last_seq), (Some(5), Some(13)));
    }

    #[test]
    fn a_new_instance_or_a_seq_running_backwards_starts_a_new_stream() {
        let mut t = SeqTracker::new();
        t.observe(1, 100, true);
        // A restarted plant: new id, seq from 0. Nothing before it is a gap.
        assert_eq!(t.observe(2, 0, true), Seen::First);
        assert_eq!(t.observe(2, 1, true), Seen::Next { missing: 0 });
        assert_eq!(t.observe(2, 0, true), Seen::First);
        let c = t.counts();
        assert_eq!((c.written, c.gaps, c.restarts), (4, 0, 2));
    }
}
