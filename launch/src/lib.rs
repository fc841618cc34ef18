//! Launching the controller/plant pair, shared by `tdyn run` and `tdyn bench`.
//!
//! - [`pair`]: [`Pair`] starts plant-sim, then the controller; follows controller_status;
//!   stops both on request (SIGINT, then SIGKILL after a grace period); returns both ends.
//! - [`child`]: [`ChildGuard`], a child process that dies with its parent (even by SIGKILL:
//!   `PR_SET_PDEATHSIG`) and is killed when the guard drops.
//! - [`exit`]: the documented exit codes of `controller` and `plant-sim`, read back.
//! - [`binaries`]: where `controller` and `plant-sim` are (`$TDYN_BIN_DIR` or next to the
//!   running executable).
//! - [`staging`]: an output folder written aside and swapped in whole, locked against a
//!   second run.
//! - [`error`]: the errors the commands map to exit codes 2 (bad input) and 130 (ctrl-c).
#![warn(missing_docs)]

pub mod binaries;
pub mod child;
pub mod error;
pub mod exit;
pub mod pair;
pub mod staging;

pub use binaries::Binaries;
pub use child::ChildGuard;
pub use error::{BadInput, INTERRUPTED_EXIT_CODE, Interrupted};
pub use exit::{ControllerExit, ProcessEnd};
pub use pair::{ChildOutput, LineSink, Pair, PairExit, PairSpec};
pub use staging::Staging;
