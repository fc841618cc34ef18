//! The two errors every tdyn command maps to its own exit code.

/// Input the user must fix (a flag, a scenario, an output folder): the commands exit with 2.
/// The message names the flag, key or file and says what to change.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// Stopped by ctrl-c (SIGINT, SIGTERM or SIGHUP) before there was a result: the commands
/// exit with 130, the shell's code for "ended by SIGINT".
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Interrupted(pub String);

/// The exit code of a command stopped by ctrl-c before it had a result (128 + SIGINT).
pub const INTERRUPTED_EXIT_CODE: u8 = 130;
