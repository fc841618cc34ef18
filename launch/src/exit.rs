//! What the exit status of a controller or a plant means, so that no caller loses it.
//!
//! The codes are the ones the binaries document (`controller --help`, `plant-sim --help`).

use std::os::unix::process::ExitStatusExt;
use std::process::ExitStatus;

use serde::Serialize;

/// Exit codes of the `controller` binary.
pub mod controller_code {
    /// The task ran to its end (or was stopped by SIGINT/SIGTERM).
    pub const DONE: i32 = 0;
    /// The configuration was refused.
    pub const BAD_CONFIGURATION: i32 = 2;
    /// No plant answered within `controller.wait_for_plant_s`.
    pub const NO_PLANT: i32 = 3;
    /// iceoryx2 failed, or the peer speaks another protocol version or dof.
    pub const BUS_OR_PEER: i32 = 4;
    /// The task did not complete in run mode: it ended in safe mode, or never ran.
    pub const TASK_INCOMPLETE: i32 = 5;
}

/// Exit codes of the `plant-sim` binary.
pub mod plant_code {
    /// Stopped by request, or after `--cycles`.
    pub const DONE: i32 = 0;
    /// The configuration was refused.
    pub const BAD_CONFIGURATION: i32 = 2;
    /// iceoryx2 failed.
    pub const BUS: i32 = 4;
}

/// How a child process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcessEnd {
    /// It exited with this code.
    Exited(i32),
    /// A signal ended it.
    Signalled(i32),
}

impl ProcessEnd {
    /// From a wait status.
    pub fn from_status(status: ExitStatus) -> ProcessEnd {
        match (status.code(), status.signal()) {
            (Some(code), _) => ProcessEnd::Exited(code),
            (None, Some(sig)) => ProcessEnd::Signalled(sig),
            // Neither code nor signal: a stopped/continued status, which wait never returns
            // for a reaped child; report it as a failure rather than as success.
            (None, None) => ProcessEnd::Exited(-1),
        }
    }

    /// The exit code, if it exited.
    pub fn code(self) -> Option<i32> {
        match self {
            ProcessEnd::Exited(c) => Some(c),
            ProcessEnd::Signalled(_) => None,
        }
    }

    /// Exited with 0.
    pub fn success(self) -> bool {
        self == ProcessEnd::Exited(0)
    }
}

/// The controller's end, read by its documented exit codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerExit {
    /// 0: the task ran to its end, or it was stopped by request.
    Done,
    /// 2: its configuration was refused.
    BadConfiguration,
    /// 3: no plant answered.
    NoPlant,
    /// 4: a bus or peer error.
    BusOrPeer,
    /// 5: the task did not complete in run mode (it ended in safe mode, or never ran).
    TaskIncomplete,
    /// Another exit code.
    Failed(i32),
    /// Ended by a signal.
    Killed(i32),
}

impl ControllerExit {
    /// Reads a process end.
    pub fn from_end(end: ProcessEnd) -> ControllerExit {
        use controller_code as c;
        match end {
            ProcessEnd::Exited(c::DONE) => ControllerExit::Done,
            ProcessEnd::Exited(c::BAD_CONFIGURATION) => ControllerExit::BadConfiguration,
            ProcessEnd::Exited(c::NO_PLANT) => ControllerExit::NoPlant,
            ProcessEnd::Exited(c::BUS_OR_PEER) => ControllerExit::BusOrPeer,
            ProcessEnd::Exited(c::TASK_INCOMPLETE) => ControllerExit::TaskIncomplete,
            ProcessEnd::Exited(code) => ControllerExit::Failed(code),
            ProcessEnd::Signalled(sig) => ControllerExit::Killed(sig),
        }
    }

    /// The exit code, if it exited.
    pub fn code(self) -> Option<i32> {
        use controller_code as c;
        match self {
            ControllerExit::Done => Some(c::DONE),
            ControllerExit::BadConfiguration => Some(c::BAD_CONFIGURATION),
            ControllerExit::NoPlant => Some(c::NO_PLANT),
            ControllerExit::BusOrPeer => Some(c::BUS_OR_PEER),
            ControllerExit::TaskIncomplete => Some(c::TASK_INCOMPLETE),
            ControllerExit::Failed(code) => Some(code),
            ControllerExit::Killed(_) => None,
        }
    }

    /// One phrase for messages: what the exit means.
    pub fn describe(self) -> String {
        match self {
            ControllerExit::Done => "exit 0: done".to_string(),
            ControllerExit::BadConfiguration => {
                "exit 2: its configuration was refused (its message is above)".to_string()
            }
            ControllerExit::NoPlant => {
                "exit 3: no plant answered (did plant-sim start? its messages are above)"
                    .to_string()
            }
            ControllerExit::BusOrPeer => {
                "exit 4: an iceoryx2 or peer error (its message is above)".to_string()
            }
            ControllerExit::TaskIncomplete => {
                "exit 5: the task did not complete in run mode (it ended in safe mode, or never ran)"
                    .to_string()
            }
            ControllerExit::Failed(code) => format!("exit {code}: an unexpected failure"),
            ControllerExit::Killed(sig) => format!("killed by signal {sig}"),
        }
    }
}

/// One phrase for messages: what a plant-sim end means.
pub fn describe_plant(end: ProcessEnd) -> String {
    use plant_code as p;
    match end {
        ProcessEnd::Exited(p::DONE) => "exit 0: done".to_string(),
        ProcessEnd::Exited(p::BAD_CONFIGURATION) => {
            "exit 2: its configuration was refused (its message is above)".to_string()
        }
        ProcessEnd::Exited(p::BUS) => {
            "exit 4: an iceoryx2 error (its message is above)".to_string()
        }
        ProcessEnd::Exited(code) => format!("exit {code}: an unexpected failure"),
        ProcessEnd::Signalled(sig) => format!("killed by signal {sig}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status_of(script: &str) -> ExitStatus {
        std::process::Command::new("sh")
            .args(["-c", script])
            .status()
            .unwrap()
    }

    #[test]
    fn controller_exit_codes_keep_their_documented_meaning() {
        for (code, want) in [
            (0, ControllerExit::Done),
            (2, ControllerExit::BadConfiguration),
            (3, ControllerExit::NoPlant),
            (4, ControllerExit::BusOrPeer),
            (5, ControllerExit::TaskIncomplete),
            (7, ControllerExit::Failed(7)),
        ] {
            let end = ProcessEnd::from_status(status_of(&format!("exit {code}")));
            let got = ControllerExit::from_end(end);
            assert_eq!(got, want);
            assert_eq!(got.code(), Some(code));
        }
        assert!(
            ControllerExit::TaskIncomplete
                .describe()
                .contains("safe mode")
        );
    }

    #[test]
    fn a_signal_is_not_mistaken_for_an_exit_code() {
        let end = ProcessEnd::from_status(status_of("kill -9 $$"));
        assert_eq!(end, ProcessEnd::Signalled(9));
        assert!(!end.success());
        assert_eq!(ControllerExit::from_end(end), ControllerExit::Killed(9));
        assert_eq!(ControllerExit::from_end(end).code(), None);
        assert!(describe_plant(end).contains("signal 9"));
    }
}
