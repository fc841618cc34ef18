//! The tdyn protocol: everything two tdyn processes must agree on to talk over iceoryx2.
//!
//! - [`payload`]: the fixed-size `#[repr(C)]` zero-copy payloads of the four topics of SPEC
//!   section 4 (plus the plant's status), each with `seq` and `stamp_ns`.
//! - [`names`]: service names under a configurable prefix, and the iceoryx2 configuration
//!   that keeps several robots (or parallel tests) apart.
//! - [`bus`]: the one place that opens iceoryx2 nodes, services and ports. No other crate
//!   calls iceoryx2 builders.
//! - [`claim`]: one controller and one plant per robot: a role is claimed (an `flock`ed file)
//!   before any port opens, and a second claimant is refused naming the first.
//!
//! The protocol version is part of every payload's type name (`tdyn.v2.JointState`), so a
//! peer built against another version fails to open the service, and [`bus`] turns that
//! into a message that says so; the version is also carried in each sample.
#![warn(missing_docs)]

pub mod bus;
pub mod claim;
pub mod names;
pub mod payload;

pub use bus::{Bus, BusError, Listener, Pub, Sub};
pub use claim::{Claim, ClaimError, Role};
pub use names::{BusConfig, Topic};
pub use payload::*;

/// Version of the wire protocol. Bump it on any change of a payload layout or meaning.
pub const PROTOCOL_VERSION: u32 = 2;

/// Largest number of joints (and task axes) a payload carries. Arms with fewer joints use
/// the first `dof` entries; the rest stay zero.
pub const MAX_DOF: usize = 8;
