//! The loop's modes a bench run compares: what releases the controller's cycle (`tick`) and
//! how it waits for the release (`wait`), written `tick` or `tick+wait` (`locked+hybrid`).

use serde::Serialize;
use tdyn_controller::Tick;
use tdyn_rt::WaitMode;

/// One configuration of the real loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LoopMode {
    /// What releases the controller's cycle.
    pub tick: Tick,
    /// How it waits for the release.
    pub wait: WaitMode,
}

impl LoopMode {
    /// The modes of a default run: the state tick, the free timer, the phase-locked timer
    /// sleeping, and the phase-locked timer with the hybrid and the spinning tail.
    pub const DEFAULT: [LoopMode; 5] = [
        LoopMode::new(Tick::State, WaitMode::Sleep),
        LoopMode::new(Tick::Timer, WaitMode::Sleep),
        LoopMode::new(Tick::Locked, WaitMode::Sleep),
        LoopMode::new(Tick::Locked, WaitMode::Hybrid),
        LoopMode::new(Tick::Locked, WaitMode::Spin),
    ];

    /// A mode.
    pub const fn new(tick: Tick, wait: WaitMode) -> LoopMode {
        LoopMode { tick, wait }
    }

    /// `tick` for a sleeping loop, `tick+wait` otherwise.
    pub fn name(&self) -> String {
        match self.wait {
            WaitMode::Sleep => self.tick.name().to_string(),
            w => format!("{}+{}", self.tick.name(), w.name()),
        }
    }

    /// Whether the loop has a schedule of its own, so that its wake-up latency (actual minus
    /// scheduled release) means what cyclictest's does. The state tick releases when a state
    /// comes: its wake-up latency is 0 by definition.
    pub fn has_schedule(&self) -> bool {
        self.tick != Tick::State
    }
}

impl core::str::FromStr for LoopMode {
    type Err = String;
    fn from_str(s: &str) -> Result<LoopMode, String> {
        let (tick, wait) = s.split_once('+').unwrap_or((s, "sleep"));
        Ok(LoopMode {
            tick: tick
                .parse()
                .map_err(|e| format!("mode {s:?}: {e}; write tick or tick+wait"))?,
            wait: wait
                .parse()
                .map_err(|e| format!("mode {s:?}: {e}; write tick or tick+wait"))?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_parse_from_their_names_and_a_bad_one_says_how_to_write_it() {
        for m in LoopMode::DEFAULT {
            assert_eq!(m.name().parse::<LoopMode>(), Ok(m));
        }
        assert_eq!(
            "state+spin".parse::<LoopMode>(),
            Ok(LoopMode::new(Tick::State, WaitMode::Spin))
        );
        let e = "locked+busy".parse::<LoopMode>().unwrap_err();
        assert!(e.contains("tick+wait") && e.contains("\"hybrid\""), "{e}");
        assert!(
            "fast"
                .parse::<LoopMode>()
                .unwrap_err()
                .contains("\"locked\"")
        );
    }
}
