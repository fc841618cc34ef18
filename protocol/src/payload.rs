//! Zero-copy payloads. Plain `f64`/`u64` arrays, `#[repr(C)]`, no heap (a `String` or `Vec`
//! in shared memory is undefined behaviour), and a stable type name that carries the
//! protocol version.
//!
//! Units are in the field names. Task axes follow SPEC section 1: `f_n` is the force the tool
//! exerts ON the environment, so pushing down on a floor gives `f_n[z] < 0`.

use iceoryx2::prelude::ZeroCopySend;

use crate::{MAX_DOF, PROTOCOL_VERSION};

/// Bit flags of [`JointState::status`] and [`PlantStatus::flags`].
pub mod plant_flags {
    /// The plant is a simulator, not real drives.
    pub const SIMULATED: u32 = 1 << 0;
    /// No fresh torque arrived this cycle: the plant holds the last one.
    pub const HOLDING_TORQUE: u32 = 1 << 1;
    /// Too many torques missed: the plant applies its safe torque (zero plus damping).
    pub const SAFE_TORQUE: u32 = 1 << 2;
    /// The simulation produced a non-finite state and froze at the last finite one.
    pub const DIVERGED: u32 = 1 << 3;
    /// The simulated tip touches the environment (simulator only; real drives do not know).
    pub const IN_CONTACT: u32 = 1 << 4;
    /// The plant runs in lockstep: it waits for the torque answering each state.
    pub const LOCKSTEP: u32 = 1 << 5;
}

/// Bit flags of [`ForceSensor::status`].
pub mod sensor_flags {
    /// The reading is valid.
    pub const VALID: u32 = 1 << 0;
    /// The sensor reports saturation.
    pub const SATURATED: u32 = 1 << 1;
}

/// Bit flags of [`JointTorque::flags`] and [`ControllerStatus::flags`].
pub mod command_flags {
    /// The Jacobian was near singular; a damped least-squares inverse was used.
    pub const NEAR_SINGULAR: u32 = 1 << 0;
    /// At least one joint torque was clipped by saturation.
    pub const SATURATED: u32 = 1 << 1;
    /// At least one joint torque was limited by the rate limit.
    pub const RATE_LIMITED: u32 = 1 << 2;
    /// The torque answers an older state than the newest seen (a late cycle).
    pub const LATE: u32 = 1 << 3;
    /// The force sample used is older than the joint state it was paired with.
    pub const FORCE_STALE: u32 = 1 << 4;
}

/// Mode of the controller, carried in every torque command and status sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControllerMode {
    /// Starting up: waiting for the first samples; torques are not meant to be applied.
    Waiting = 0,
    /// Running the control law.
    Run = 1,
    /// Safe law (gravity compensation plus damping): inputs stale or invalid.
    Safe = 2,
    /// Stopped for good (end of task or shutdown); the plant should go to its safe torque.
    Stopped = 3,
}

impl ControllerMode {
    /// Decodes the wire value; unknown values read as `Stopped` (the safe interpretation).
    pub fn from_wire(v: u32) -> ControllerMode {
        match v {
            0 => ControllerMode::Waiting,
            1 => ControllerMode::Run,
            2 => ControllerMode::Safe,
            _ => ControllerMode::Stopped,
        }
    }
    /// Lower-case name for logs and reports.
    pub fn name(self) -> &'static str {
        match self {
            ControllerMode::Waiting => "waiting",
            ControllerMode::Run => "run",
            ControllerMode::Safe => "safe",
            ControllerMode::Stopped => "stopped",
        }
    }
}

/// Joint state, plant -> controller. Published once per plant cycle.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v1.JointState")]
#[repr(C)]
pub struct JointState {
    /// Plant cycle number, starting at 0 and increasing by one per cycle.
    pub seq: u64,
    /// Plant time of the sample [ns] (CLOCK_MONOTONIC in real time, simulated time in lockstep).
    pub stamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// Number of joints in use.
    pub dof: u32,
    /// Joint positions [rad].
    pub q_rad: [f64; MAX_DOF],
    /// Joint velocities [rad/s].
    pub qd_rad_s: [f64; MAX_DOF],
    /// Torque the plant applied over the last period [N m] (a new controller starts its
    /// rate limit from it, so taking over never makes the torque jump).
    pub tau_applied_nm: [f64; MAX_DOF],
    /// [`plant_flags`] bits.
    pub status: u32,
    /// Keeps the layout explicit (no implicit padding).
    pub reserved: u32,
}

/// Force sensor reading in task axes, plant -> controller. Published with the joint state
/// of the same cycle (same `seq`), just before it.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v1.ForceSensor")]
#[repr(C)]
pub struct ForceSensor {
    /// Plant cycle number of the reading (equal to the joint state's).
    pub seq: u64,
    /// Time of the reading [ns], same clock as [`JointState::stamp_ns`].
    pub stamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// Number of task axes in use.
    pub axes: u32,
    /// Force the tool exerts on the environment, task axes [N].
    pub f_n: [f64; MAX_DOF],
    /// [`sensor_flags`] bits.
    pub status: u32,
    /// Keeps the layout explicit.
    pub reserved: u32,
}

/// Joint torque command, controller -> plant.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v1.JointTorque")]
#[repr(C)]
pub struct JointTorque {
    /// Controller cycle number.
    pub seq: u64,
    /// Controller time when the command was published [ns] (CLOCK_MONOTONIC).
    pub stamp_ns: u64,
    /// `seq` of the joint state this command answers.
    pub answers_seq: u64,
    /// `stamp_ns` of that joint state (lets the plant measure end-to-end latency).
    pub answers_stamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// Number of joints in use.
    pub dof: u32,
    /// Joint torques [N m].
    pub tau_nm: [f64; MAX_DOF],
    /// [`ControllerMode`] as `u32`.
    pub mode: u32,
    /// [`command_flags`] bits.
    pub flags: u32,
}

/// Latency figures of one measured quantity, in nanoseconds.
#[derive(
    Debug, Clone, Copy, Default, ZeroCopySend, PartialEq, serde::Serialize, serde::Deserialize,
)]
#[type_name("tdyn.v1.Figures")]
#[repr(C)]
pub struct Figures {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample [ns].
    pub min_ns: u64,
    /// Median [ns].
    pub p50_ns: u64,
    /// 99th percentile [ns].
    pub p99_ns: u64,
    /// 99.9th percentile [ns].
    pub p999_ns: u64,
    /// Largest sample [ns].
    pub max_ns: u64,
}

/// Controller status, controller -> anyone, at a low rate (10 Hz by default).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v1.ControllerStatus")]
#[repr(C)]
pub struct ControllerStatus {
    /// Status sample number.
    pub seq: u64,
    /// CLOCK_MONOTONIC when published [ns].
    pub stamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// [`ControllerMode`] as `u32`.
    pub mode: u32,
    /// Cycles run since start.
    pub cycles: u64,
    /// Cycles whose work ended after their deadline.
    pub deadline_misses: u64,
    /// Longest run of consecutive deadline misses.
    pub max_consecutive_misses: u64,
    /// Cycles released without a new joint state (stale input).
    pub stale_cycles: u64,
    /// Cycles spent in safe mode.
    pub safe_cycles: u64,
    /// Times the controller entered safe mode.
    pub safe_entries: u64,
    /// Reason of the last safe-mode entry (see the controller's `SafeReason`), 0 if none.
    pub safe_reason: u32,
    /// [`command_flags`] bits seen since start (OR-ed).
    pub flags: u32,
    /// Cycles on which a torque was saturated or rate limited.
    pub torque_interventions: u64,
    /// Wake-up latency: actual release minus scheduled release.
    pub wake_latency: Figures,
    /// Compute time: release to torque published.
    pub compute: Figures,
    /// Slack: deadline minus end of work (0 when missed).
    pub slack: Figures,
    /// Age of the newest joint state at use (controller clock minus its stamp; real time only).
    pub sample_age: Figures,
}

/// Plant (or bridge) status, plant -> anyone, at a low rate.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v1.PlantStatus")]
#[repr(C)]
pub struct PlantStatus {
    /// Status sample number.
    pub seq: u64,
    /// Plant clock when published [ns].
    pub stamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// [`plant_flags`] bits of the current cycle.
    pub flags: u32,
    /// Plant cycles since start.
    pub cycles: u64,
    /// Cycles on which no fresh torque arrived.
    pub missed_torques: u64,
    /// Longest run of consecutive missed torques.
    pub max_consecutive_missed: u64,
    /// Cycles spent applying the safe torque.
    pub safe_cycles: u64,
    /// Torques rejected as invalid (non-finite, wrong dof, wrong version).
    pub rejected_torques: u64,
    /// End to end: plant stamp of state k to the plant holding the torque answering k.
    pub end_to_end: Figures,
    /// Plant wake-up latency (real-time clock only).
    pub wake_latency: Figures,
}

macro_rules! zeroed_default {
    ($($t:ty),*) => {$(
        impl Default for $t {
            fn default() -> Self {
                // SAFETY: every field is an integer, a float or an array/struct of them, for
                // which all-zero bytes are a valid value.
                let mut v: Self = unsafe { core::mem::zeroed() };
                v.version = PROTOCOL_VERSION;
                v
            }
        }
    )*};
}
zeroed_default!(
    JointState,
    ForceSensor,
    JointTorque,
    ControllerStatus,
    PlantStatus
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_default_to_current_version_and_zero() {
        let s = JointState::default();
        assert_eq!(s.version, PROTOCOL_VERSION);
        assert_eq!(s.q_rad, [0.0; MAX_DOF]);
        let t = JointTorque::default();
        assert_eq!(ControllerMode::from_wire(t.mode), ControllerMode::Waiting);
    }

    #[test]
    fn unknown_mode_reads_as_stopped() {
        assert_eq!(ControllerMode::from_wire(77), ControllerMode::Stopped);
        for m in [
            ControllerMode::Waiting,
            ControllerMode::Run,
            ControllerMode::Safe,
            ControllerMode::Stopped,
        ] {
            assert_eq!(ControllerMode::from_wire(m as u32), m);
        }
    }

    #[test]
    fn payload_sizes_have_no_hidden_padding() {
        assert_eq!(
            core::mem::size_of::<JointState>(),
            8 + 8 + 4 + 4 + 64 + 64 + 64 + 4 + 4
        );
        assert_eq!(
            core::mem::size_of::<JointTorque>(),
            4 * 8 + 4 + 4 + 64 + 4 + 4
        );
        assert_eq!(
            core::mem::size_of::<ForceSensor>(),
            8 + 8 + 4 + 4 + 64 + 4 + 4
        );
    }
}
