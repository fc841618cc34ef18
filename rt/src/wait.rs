//! How a loop waits for its release: sleep on the clock, sleep then spin the last stretch, or
//! spin all the way.
//!
//! A thread that sleeps in `clock_nanosleep` wakes as late as the kernel lets it (the
//! wake-up latency cyclictest measures: tens of microseconds on a tuned PREEMPT_RT machine,
//! more elsewhere). Spinning on the clock instead releases within the time of one
//! `clock_gettime` (tens of nanoseconds, through the vDSO), at the price of the CPU: a
//! spinning thread at SCHED_FIFO owns its CPU for as long as it spins. Hence the modes:
//!
//! - `sleep`: `clock_nanosleep(TIMER_ABSTIME)` to the release. No CPU while waiting.
//! - `hybrid`: sleep to the release minus `spin_ns`, then spin. Costs about
//!   `spin_ns / period` of a CPU; exact whenever the sleep's own lateness stays below
//!   `spin_ns`.
//! - `spin`: spin all the way. Costs the whole CPU: only for an isolated core
//!   (`isolcpus=`), where nothing else would run anyway. On a shared CPU the kernel's
//!   fair-share protection of normal tasks (RT throttling, the fair server of Linux 6.12+)
//!   takes the CPU away from a thread that never sleeps, for tens of milliseconds at a time.

use serde::{Deserialize, Serialize};

use crate::clock::{monotonic_ns, sleep_until_ns};

/// How to wait for a release (`controller.wait`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WaitMode {
    /// Sleep to the release.
    #[default]
    Sleep,
    /// Sleep to the release minus the spin time, then spin.
    Hybrid,
    /// Spin all the way (isolated cores only).
    Spin,
}

impl WaitMode {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            WaitMode::Sleep => "sleep",
            WaitMode::Hybrid => "hybrid",
            WaitMode::Spin => "spin",
        }
    }
}

impl core::str::FromStr for WaitMode {
    type Err = String;
    fn from_str(s: &str) -> Result<WaitMode, String> {
        match s {
            "sleep" => Ok(WaitMode::Sleep),
            "hybrid" => Ok(WaitMode::Hybrid),
            "spin" => Ok(WaitMode::Spin),
            other => Err(format!(
                "unknown wait {other:?}: use \"sleep\" (no CPU while waiting), \"hybrid\" (sleep, then spin the last stretch) or \"spin\" (isolated cores only)"
            )),
        }
    }
}

/// A wait mode with its spin time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wait {
    /// The mode.
    pub mode: WaitMode,
    /// `hybrid`: how long before the release the sleep ends and the spin begins [ns].
    pub spin_ns: u64,
}

impl Wait {
    /// Plain sleeping.
    pub const SLEEP: Wait = Wait {
        mode: WaitMode::Sleep,
        spin_ns: 0,
    };

    /// When the sleep of a wait for `release_ns` ends (`release_ns` itself for `sleep`,
    /// `now` for `spin`: no sleep at all).
    pub fn sleep_end_ns(&self, release_ns: u64) -> u64 {
        match self.mode {
            WaitMode::Sleep => release_ns,
            WaitMode::Hybrid => release_ns.saturating_sub(self.spin_ns),
            WaitMode::Spin => 0,
        }
    }

    /// Waits until CLOCK_MONOTONIC reaches `release_ns`. Returns `false` if a signal cut a
    /// sleep short (the caller checks its stop flag and may call again); a spin is never
    /// cut short, it lasts at most until the release.
    pub fn until(&self, release_ns: u64) -> bool {
        let sleep_end = self.sleep_end_ns(release_ns);
        if monotonic_ns() < sleep_end && !sleep_until_ns(sleep_end) && monotonic_ns() < sleep_end {
            return false;
        }
        spin_until_ns(release_ns);
        true
    }
}

/// Spins until CLOCK_MONOTONIC reaches `deadline_ns`.
pub fn spin_until_ns(deadline_ns: u64) {
    while monotonic_ns() < deadline_ns {
        core::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_mode_returns_at_or_after_the_release() {
        for mode in [WaitMode::Sleep, WaitMode::Hybrid, WaitMode::Spin] {
            let w = Wait {
                mode,
                spin_ns: 200_000,
            };
            for _ in 0..5 {
                let release = monotonic_ns() + 300_000;
                while !w.until(release) {}
                assert!(monotonic_ns() >= release, "{mode:?}");
            }
        }
    }

    #[test]
    fn the_sleep_of_each_mode_ends_where_its_spin_begins() {
        let hybrid = Wait {
            mode: WaitMode::Hybrid,
            spin_ns: 100,
        };
        assert_eq!(hybrid.sleep_end_ns(1_000), 900);
        assert_eq!(
            hybrid.sleep_end_ns(50),
            0,
            "a release closer than the spin: spin at once"
        );
        assert_eq!(Wait::SLEEP.sleep_end_ns(1_000), 1_000);
        let spin = Wait {
            mode: WaitMode::Spin,
            spin_ns: 100,
        };
        assert_eq!(spin.sleep_end_ns(1_000), 0);
    }

    #[test]
    fn wait_names_parse_back_and_a_bad_one_says_what_to_use() {
        for m in [WaitMode::Sleep, WaitMode::Hybrid, WaitMode::Spin] {
            assert_eq!(m.name().parse::<WaitMode>(), Ok(m));
        }
        let e = "busy".parse::<WaitMode>().unwrap_err();
        assert!(e.contains("\"hybrid\"") && e.contains("isolated"), "{e}");
    }
}
