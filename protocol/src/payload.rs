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
    /// Too many torques missed, or the controller stopped: the plant applies its safe torque
    /// (zero plus joint damping).
    pub const SAFE_TORQUE: u32 = 1 << 2;
    /// The simulation produced a non-finite state and froze at the last finite one.
    pub const DIVERGED: u32 = 1 << 3;
    /// The simulated tool touches the environment (simulator only; real drives do not know).
    pub const IN_CONTACT: u32 = 1 << 4;
    /// The plant runs in lockstep: it waits for the torque answering each state.
    pub const LOCKSTEP: u32 = 1 << 5;
    /// No controller has commanded the arm yet: it holds its pose on its brakes and applies
    /// no torque.
    pub const BRAKED: u32 = 1 << 6;
    /// The plant clamped the last command to its own torque or rate limits.
    pub const LIMITED: u32 = 1 << 7;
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
    /// The last command of this controller instance: it stops (mode is `Stopped`) and
    /// releases the plant, which then applies its safe torque and may accept another
    /// controller.
    pub const FINAL: u32 = 1 << 5;
    /// The rate limit started again from the torque the plant reports it applied (a
    /// resumption: start, stall, recovery from safe mode).
    pub const RESEEDED: u32 = 1 << 6;
    /// The cycle ran on the same joint state as the cycle before (no new state was accepted
    /// for its release): a repeated row of the record, at a later task time.
    pub const REPEATED_STATE: u32 = 1 << 7;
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

/// Joint state, plant -> controller. Published once per plant cycle, just after the
/// [`ForceSensor`] reading of the same cycle.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v2.JointState")]
#[repr(C)]
pub struct JointState {
    /// Plant cycle number, starting at 0 and increasing by one per cycle.
    pub seq: u64,
    /// Plant time of the sample [ns] (CLOCK_MONOTONIC in real time, `seq * period` in lockstep).
    pub stamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// Number of joints in use.
    pub dof: u32,
    /// Joint positions [rad] (or [m] for a prismatic joint), base to tool.
    pub q_rad: [f64; MAX_DOF],
    /// Joint velocities [rad/s].
    pub qd_rad_s: [f64; MAX_DOF],
    /// Torque the plant applied over the last period [N m] (a controller starts its rate
    /// limit from it whenever it resumes, so taking over never makes the torque jump).
    pub tau_applied_nm: [f64; MAX_DOF],
    /// [`plant_flags`] bits.
    pub status: u32,
    /// Keeps the layout explicit (no implicit padding); zero.
    pub reserved: u32,
    /// Instance id of the plant (random, non-zero, fixed for the life of the process): a
    /// controller tells a restarted plant from a second one by it.
    pub plant_id: u64,
    /// Instance id of the controller whose torques the plant applies, 0 when none: how a
    /// controller sees that the plant is bound to it (or to another one).
    pub controller_id: u64,
}

/// Force sensor reading, plant -> controller: the wrench the tool exerts on the environment
/// at the tool frame's origin, in world axes (SPEC section 6; pressing down on a table gives
/// `force_n[2] < 0`). Published just before the joint state of the same cycle (same `seq`).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v2.ForceSensor")]
#[repr(C)]
pub struct ForceSensor {
    /// Plant cycle number of the reading (equal to the joint state's).
    pub seq: u64,
    /// Time of the reading [ns], same clock as [`JointState::stamp_ns`].
    pub stamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// Components measured: 3 (force only) or 6 (force and moment).
    pub components: u32,
    /// Force [N], world axes x, y, z.
    pub force_n: [f64; 3],
    /// Moment about the tool origin [N m], world axes (zero when `components` is 3).
    pub moment_nm: [f64; 3],
    /// [`sensor_flags`] bits.
    pub status: u32,
    /// Keeps the layout explicit; zero.
    pub reserved: u32,
    /// Instance id of the plant that measured it (as in [`JointState::plant_id`]).
    pub plant_id: u64,
}

/// Joint torque command, controller -> plant.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v2.JointTorque")]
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
    /// Instance id of the controller (random, non-zero, fixed for the life of the process):
    /// the plant applies the torques of the one controller it is bound to.
    pub controller_id: u64,
}

/// Latency figures of one measured quantity, in nanoseconds.
#[derive(
    Debug, Clone, Copy, Default, ZeroCopySend, PartialEq, serde::Serialize, serde::Deserialize,
)]
#[type_name("tdyn.v2.Figures")]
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

impl Figures {
    /// From `[count, min, p50, p99, p99.9, max]` (what `tdyn_rt::Percentiles::as_array` gives).
    pub fn from_array(v: [u64; 6]) -> Figures {
        let [count, min_ns, p50_ns, p99_ns, p999_ns, max_ns] = v;
        Figures {
            count,
            min_ns,
            p50_ns,
            p99_ns,
            p999_ns,
            max_ns,
        }
    }
}

/// Controller status, controller -> anyone, at a low rate (10 Hz by default).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v2.ControllerStatus")]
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
    /// Instance id of the controller (as in [`JointTorque::controller_id`]).
    pub controller_id: u64,
    /// Process id of the controller.
    pub pid: u32,
    /// What releases its cycles: 0 timer, 1 state, 2 phase-locked timer.
    pub tick: u32,
    /// Task time [ns] (0 at the task's first cycle).
    pub task_time_ns: u64,
    /// Length of the task [ns] (`u64::MAX` when it runs until stopped).
    pub task_duration_ns: u64,
    /// Cycles run since start.
    pub cycles: u64,
    /// Cycles whose work ended after their deadline, plus releases skipped.
    pub deadline_misses: u64,
    /// Longest run of consecutive deadline misses.
    pub max_consecutive_misses: u64,
    /// Cycles released without a new joint state (stale input).
    pub stale_cycles: u64,
    /// Joint states that arrived but were never used (overwritten by a newer one).
    pub skipped_states: u64,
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
    /// Publishes that failed (torque, trace or status), and listener waits that failed.
    pub bus_errors: u64,
    /// Times contact was lost while a force was commanded.
    pub contact_losses: u64,
    /// Offset of the release from the expected state arrival [ns] (phase-locked tick; 0
    /// otherwise).
    pub phase_offset_ns: i64,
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
#[type_name("tdyn.v2.PlantStatus")]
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
    /// Instance id of the plant.
    pub plant_id: u64,
    /// Instance id of the controller the plant is bound to, 0 when none.
    pub controller_id: u64,
    /// Process id of the plant.
    pub pid: u32,
    /// Keeps the layout explicit; zero.
    pub reserved: u32,
    /// Plant cycles since start.
    pub cycles: u64,
    /// Cycles on which no fresh torque arrived while a controller was bound.
    pub missed_torques: u64,
    /// Longest run of consecutive missed torques.
    pub max_consecutive_missed: u64,
    /// Cycles spent applying the safe torque.
    pub safe_cycles: u64,
    /// Torques rejected as invalid (non-finite, wrong dof, wrong version).
    pub rejected_torques: u64,
    /// Torques rejected because they came from another controller than the bound one.
    pub foreign_torques: u64,
    /// Commands clamped to the plant's own torque limit.
    pub saturated_torques: u64,
    /// Commands clamped to the plant's own rate limit.
    pub rate_limited_torques: u64,
    /// Publishes that failed (state, force or status), and listener waits that failed.
    pub bus_errors: u64,
    /// Cycles on which the plant's clock woke up later than its deadline.
    pub deadline_misses: u64,
    /// End to end: plant stamp of state k to the plant holding the torque answering k.
    pub end_to_end: Figures,
    /// Plant wake-up latency (real-time clock only).
    pub wake_latency: Figures,
}

/// What the controller did in one cycle, in task space, controller -> recorders: the
/// set-points it tracked and what it saw. Published every cycle after the torque (outside
/// the torque's timing budget), so that a recording holds the controller's intent.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v2.ControllerTrace")]
#[repr(C)]
pub struct ControllerTrace {
    /// Controller cycle number (the `seq` of the torque published in the same cycle).
    pub seq: u64,
    /// CLOCK_MONOTONIC when published [ns].
    pub stamp_ns: u64,
    /// `seq` of the joint state the cycle used.
    pub state_seq: u64,
    /// `stamp_ns` of that joint state.
    pub state_stamp_ns: u64,
    /// Task time [ns].
    pub task_time_ns: u64,
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// [`ControllerMode`] as `u32`.
    pub mode: u32,
    /// Number of task axes in use (the first entries of the task-space arrays).
    pub axes: u32,
    /// [`command_flags`] bits of the cycle's torque.
    pub flags: u32,
    /// Task-space position of the tool, per task axis [m or rad].
    pub x: [f64; 6],
    /// Desired task-space position, per task axis [m or rad].
    pub x_d: [f64; 6],
    /// Sensed force per task axis, as the law used it [N or N m].
    pub f: [f64; 6],
    /// Desired force per task axis [N or N m].
    pub f_d: [f64; 6],
    /// Compensator output `H * fc` per task axis [m/s^2 or rad/s^2].
    pub h_out: [f64; 6],
    /// Tool position in world coordinates [m].
    pub tool_position_m: [f64; 3],
    /// Orientation error `log(R_d R^T)` in world axes [rad] (zero for a planar task).
    pub rot_err_rad: [f64; 3],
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
    PlantStatus,
    ControllerTrace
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
        // Every field's size summed by hand: equal to size_of only if there is no padding.
        assert_eq!(
            core::mem::size_of::<JointState>(),
            8 + 8 + 4 + 4 + 64 + 64 + 64 + 4 + 4 + 8 + 8
        );
        assert_eq!(
            core::mem::size_of::<JointTorque>(),
            4 * 8 + 4 + 4 + 64 + 4 + 4 + 8
        );
        assert_eq!(
            core::mem::size_of::<ForceSensor>(),
            8 + 8 + 4 + 4 + 24 + 24 + 4 + 4 + 8
        );
        assert_eq!(
            core::mem::size_of::<ControllerTrace>(),
            5 * 8 + 4 * 4 + 5 * 48 + 2 * 24
        );
        assert_eq!(core::mem::size_of::<Figures>(), 48);
        assert_eq!(
            core::mem::size_of::<ControllerStatus>(),
            8 + 8 + 4 + 4 + 8 + 4 + 4 + 9 * 8 + 4 + 4 + 4 * 8 + 4 * 48
        );
        assert_eq!(
            core::mem::size_of::<PlantStatus>(),
            8 + 8 + 4 + 4 + 8 + 8 + 4 + 4 + 8 * 10 + 48 * 2
        );
    }
}
