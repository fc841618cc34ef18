//! The core's own input and output types. The shell converts the wire payloads into these and
//! back; nothing in the core knows a payload, a protocol flag or a clock.
//!
//! Sizes are fixed capacities ([`MAX_JOINTS`] joints, [`MAX_AXES`] task axes), of which an
//! arm uses its `dof` and its task its `axes`: decided once from the model, never per call.

use tdyn_model::arm::MAX_JOINTS as MODEL_MAX_JOINTS;

/// Most joints an arm may have.
pub const MAX_JOINTS: usize = MODEL_MAX_JOINTS;
/// Most task axes (x, y, z, rx, ry, rz).
pub const MAX_AXES: usize = 6;

/// One value per joint; entries `>= dof` are zero.
pub type JointArray = [f64; MAX_JOINTS];
/// One value per task axis; entries `>= axes` are zero.
pub type AxisArray = [f64; MAX_AXES];

/// What the plant says about itself with each state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlantReport {
    /// The plant runs in lockstep (it waits for each torque).
    pub lockstep: bool,
    /// It missed our torque and holds the last one.
    pub holding: bool,
    /// It applies its safe torque (missed too many, or released).
    pub safe_torque: bool,
    /// It holds the arm on its brakes: no controller has commanded it yet.
    pub braked: bool,
}

/// One joint state as the core sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    /// The plant's sequence number.
    pub seq: u64,
    /// The plant's stamp [ns].
    pub stamp_ns: u64,
    /// Whether the sample speaks this controller's protocol version.
    pub version_ok: bool,
    /// Joints the sample carries.
    pub dof: usize,
    /// Joint positions [rad].
    pub q_rad: JointArray,
    /// Joint velocities [rad/s].
    pub qd_rad_s: JointArray,
    /// Torque the plant applied over the last period [N m].
    pub tau_applied_nm: JointArray,
    /// The plant's flags.
    pub plant: PlantReport,
    /// The plant instance that sent it.
    pub plant_id: u64,
    /// The controller instance the plant is bound to (0: none).
    pub bound_controller: u64,
}

impl StateSample {
    /// An all-zero sample of `dof` joints (a starting value).
    pub fn zero(dof: usize) -> StateSample {
        StateSample {
            seq: 0,
            stamp_ns: 0,
            version_ok: true,
            dof,
            q_rad: [0.0; MAX_JOINTS],
            qd_rad_s: [0.0; MAX_JOINTS],
            tau_applied_nm: [0.0; MAX_JOINTS],
            plant: PlantReport::default(),
            plant_id: 0,
            bound_controller: 0,
        }
    }
}

/// One force sensor reading: the wrench the tool exerts on the environment, world axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WrenchSample {
    /// The plant's sequence number (that of the joint state measured with it).
    pub seq: u64,
    /// The plant's stamp (that of the joint state) [ns].
    pub stamp_ns: u64,
    /// Whether the sample speaks this controller's protocol version.
    pub version_ok: bool,
    /// Components measured: 3 (force) or 6 (force and moment).
    pub components: usize,
    /// Force [N].
    pub force_n: [f64; 3],
    /// Moment about the tool origin [N m].
    pub moment_nm: [f64; 3],
    /// The sensor says the reading is valid.
    pub valid: bool,
    /// The plant instance that sent it.
    pub plant_id: u64,
}

impl WrenchSample {
    /// A zero reading (a starting value).
    pub fn zero() -> WrenchSample {
        WrenchSample {
            seq: 0,
            stamp_ns: 0,
            version_ok: true,
            components: 6,
            force_n: [0.0; 3],
            moment_nm: [0.0; 3],
            valid: true,
            plant_id: 0,
        }
    }
}

/// The law the core runs in a cycle (the wire's controller mode, without `waiting`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The control law.
    Run,
    /// The safe law: gravity compensation plus joint damping.
    Safe,
    /// Stopped: the last command, gravity compensation, the plant then brakes.
    Stopped,
}

/// Bits of what happened to a command, the core's own (the shell maps each to the wire).
pub mod flags {
    /// The Jacobian was near singular; a damped inverse was used.
    pub const NEAR_SINGULAR: u32 = 1 << 0;
    /// A joint torque was clipped to its saturation.
    pub const SATURATED: u32 = 1 << 1;
    /// A joint torque change was clipped to the rate limit.
    pub const RATE_LIMITED: u32 = 1 << 2;
    /// The force sample used is older than the joint state.
    pub const FORCE_STALE: u32 = 1 << 3;
    /// The rate limit started again from the plant's applied torque.
    pub const RESEEDED: u32 = 1 << 4;
    /// The cycle ran on the same joint state as the cycle before: no new state was accepted
    /// for its release (a late or missing state, a refused one, a repeat).
    pub const REPEATED_STATE: u32 = 1 << 5;
}
