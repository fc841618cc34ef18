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
    /// The modes of a default run: the state tick sleeping (the reference of the ratios),
    /// the phase-locked timer sleeping and with the hybrid tail, the state tick spinning on
    /// its subscriber (isolated cores), and the free timer.
    pub const DEFAULT: [LoopMode; 5] = [
        LoopMode::new(Tick::State, WaitMode::Sleep),
        LoopMode::new(Tick::Locked, WaitMode::Sleep),
        LoopMode::new(Tick::Locked, WaitMode::Hybrid),
        LoopMode::new(Tick::State, WaitMode::Spin),
        LoopMode::new(Tick::Timer, WaitMode::Sleep),
    ];

    /// The mode the README's main command runs: the tick and wait of the built-in paper
    /// scenario (`tdyn run` with no `--scenario`).
    pub fn shipped() -> Option<LoopMode> {
        let c =
            tdyn_controller::Validated::from_text("paper", tdyn_controller::config::PAPER_SCENARIO)
                .ok()?;
        Some(LoopMode::new(c.raw.tick, c.raw.wait))
    }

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
