//! Monotonic time and absolute-deadline periodic release.

use crate::wait::Wait;

/// CLOCK_MONOTONIC now, in nanoseconds.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns`. Returns `false` if a signal cut the
/// sleep short (the caller checks its stop flag and may call again).
pub fn sleep_until_ns(deadline_ns: u64) -> bool {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
    let rc = unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            core::ptr::null_mut(),
        )
    };
    rc == 0
}

/// One release of a periodic loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Release {
    /// When the cycle was scheduled to start [ns, CLOCK_MONOTONIC].
    pub scheduled_ns: u64,
    /// When it actually started.
    pub actual_ns: u64,
    /// Deadline of this cycle (the next scheduled release).
    pub deadline_ns: u64,
    /// Whole periods skipped because the loop woke up later than one full period.
    pub skipped: u64,
}

impl Release {
    /// Wake-up latency: actual minus scheduled release [ns].
    pub fn latency_ns(&self) -> u64 {
        self.actual_ns.saturating_sub(self.scheduled_ns)
    }
}

/// Periodic release on absolute deadlines: `next += period`, so jitter never accumulates
/// into drift. When the loop falls behind by whole periods, those releases are skipped (and
/// counted) instead of being run back to back.
#[derive(Debug, Clone)]
pub struct Periodic {
    period_ns: u64,
    next_ns: u64,
}

impl Periodic {
    /// A clock whose first release is one period from now.
    pub fn new(period_ns: u64) -> Periodic {
        Periodic {
            period_ns,
            next_ns: monotonic_ns() + period_ns,
        }
    }

    /// A clock whose first release is at `first_ns` (a phase-locked clock starts at the
    /// phase it locks to).
    pub fn starting_at(first_ns: u64, period_ns: u64) -> Periodic {
        Periodic {
            period_ns,
            next_ns: first_ns,
        }
    }

    /// Moves the next release by `delta_ns` (a phase lock's correction). The caller bounds
    /// `delta_ns` well below a period, so that no release is skipped or doubled by it.
    pub fn shift_next(&mut self, delta_ns: i64) {
        self.next_ns = self.next_ns.saturating_add_signed(delta_ns);
    }

    /// The next scheduled release [ns, CLOCK_MONOTONIC].
    pub fn next_ns(&self) -> u64 {
        self.next_ns
    }

    /// Period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Sleeps until the next release. Returns `None` if a signal interrupted the sleep
    /// (check the stop flag, then call again).
    pub fn wait(&mut self) -> Option<Release> {
        self.wait_with(&Wait::SLEEP)
    }

    /// Waits for the next release as `wait` says (sleep, sleep then spin, or spin). Returns
    /// `None` if a signal interrupted a sleep (check the stop flag, then call again).
    pub fn wait_with(&mut self, wait: &Wait) -> Option<Release> {
        self.wait_ahead_with(wait, 0)
    }

    /// Waits as `wait` says until `ahead_ns` before the next release (a locked tick wakes
    /// ahead of the state it releases on). The release returned is scheduled at that wake
    /// target, so that its latency is the wait's own lateness; its deadline is the release
    /// after, and a wake a whole period or more past the release itself skips. Returns `None`
    /// if a signal interrupted a sleep.
    pub fn wait_ahead_with(&mut self, wait: &Wait, ahead_ns: u64) -> Option<Release> {
        if !wait.until(self.next_ns.saturating_sub(ahead_ns)) {
            return None;
        }
        let actual_ns = monotonic_ns();
        let mut scheduled_ns = self.next_ns;
        let mut skipped = 0;
        // Woke up more than a period late: the releases in between are gone.
        while actual_ns >= scheduled_ns + self.period_ns {
            scheduled_ns += self.period_ns;
            skipped += 1;
        }
        self.next_ns = scheduled_ns + self.period_ns;
        Some(Release {
            scheduled_ns: scheduled_ns.saturating_sub(ahead_ns),
            actual_ns,
            deadline_ns: self.next_ns,
            skipped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periodic_releases_are_spaced_by_the_period_on_average() {
        // Counts releases, not timing: 20 releases at 1 ms must cover at least 19 periods of
        // scheduled time and every release must be at or after its schedule.
        let mut clock = Periodic::new(1_000_000);
        let mut first = None;
        let mut last = 0;
        let mut skipped = 0;
        for _ in 0..20 {
            let r = loop {
                if let Some(r) = clock.wait() {
                    break r;
                }
            };
            assert!(r.actual_ns >= r.scheduled_ns);
            assert_eq!(r.deadline_ns, r.scheduled_ns + 1_000_000);
            // The first release's skips lie before it (a loaded machine woke it late).
            if first.is_some() {
                skipped += r.skipped;
            }
            first.get_or_insert(r.scheduled_ns);
            last = r.scheduled_ns;
        }
        assert_eq!(last - first.unwrap(), (19 + skipped) * 1_000_000);
    }

    #[test]
    fn a_shift_moves_only_the_next_release_and_the_period_stays() {
        let t0 = monotonic_ns() + 1_000_000;
        let mut clock = Periodic::starting_at(t0, 1_000_000);
        assert_eq!(clock.next_ns(), t0);
        clock.shift_next(-30_000);
        let r = loop {
            if let Some(r) = clock.wait() {
                break r;
            }
        };
        // Woken late (a loaded machine), the clock releases the newest due period and counts
        // the ones it skipped: the shifted release is `skipped` periods before.
        assert_eq!(r.scheduled_ns - r.skipped * 1_000_000, t0 - 30_000);
        assert_eq!(r.deadline_ns, r.scheduled_ns + 1_000_000);
        assert_eq!(clock.next_ns(), r.deadline_ns);
    }

    #[test]
    fn a_wait_ahead_wakes_before_the_release_and_keeps_the_period() {
        let t0 = monotonic_ns() + 2_000_000;
        let mut clock = Periodic::starting_at(t0, 1_000_000);
        let r = loop {
            if let Some(r) = clock.wait_ahead_with(&Wait::SLEEP, 300_000) {
                break r;
            }
        };
        // Scheduled at the wake target, `skipped` periods on when woken late; the deadline
        // and the next release are the clock's own.
        assert_eq!(r.scheduled_ns, t0 + r.skipped * 1_000_000 - 300_000);
        assert!(r.actual_ns >= r.scheduled_ns);
        assert_eq!(r.deadline_ns, t0 + (r.skipped + 1) * 1_000_000);
        assert_eq!(clock.next_ns(), r.deadline_ns);
    }
}
