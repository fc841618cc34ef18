//! Arms whose number of joints is known only at run time (an arm loaded from a URDF file), in
//! fixed-capacity types: every vector has [`MAX_JOINTS`] entries and a matrix is
//! `MAX_JOINTS x MAX_JOINTS`, of which the first [`Arm::dof`] are in use. Nothing here
//! allocates after an arm is built, so the control law and the plant can call it every cycle.
//!
//! Conventions (SPEC section 6):
//! - World frame: z up; gravity is part of the arm (a URDF arm: `(0, 0, -9.81)` m/s^2).
//! - The tool frame is the frame the task is written in; its pose is `world_from_tool`.
//! - The Jacobian is the 6 x n frame Jacobian of the tool frame's origin in world axes
//!   (Pinocchio's `LOCAL_WORLD_ALIGNED`): rows 0..3 the linear velocity, rows 3..6 the angular
//!   velocity, `[v; w] = J qd`. Columns `>= dof` are zero.
//! - `jdot_qd` is `Jdot qd`, the classical acceleration of the tool origin (linear, then
//!   angular) when `qdd = 0`, in world axes: `[a; wdot] = J qdd + Jdot qd`.
//! - Dynamics: `M(q) qdd + bias(q, qd) = tau - J^T w`, with `w` the wrench the tool exerts on
//!   the environment (force, then moment about the tool origin, world axes) and `bias` the
//!   Coriolis, centrifugal, gravity and viscous friction torques. Rows and columns of `mass`
//!   beyond `dof` are those of the identity (so a fixed-size factorization works); entries of
//!   every vector beyond `dof` are zero.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Largest number of joints an [`Arm`] may have (the wire payloads carry 8 joints too).
pub const MAX_JOINTS: usize = 8;

/// Joint-space vector (rad, rad/s, N m, ...); entries `>= dof` are zero.
pub type Joints = SVector<f64, MAX_JOINTS>;
/// Joint-space matrix (mass matrix); beyond `dof` it is the identity.
pub type JointMatrix = SMatrix<f64, MAX_JOINTS, MAX_JOINTS>;
/// Linear then angular part, world axes: a twist `[v; w]`, an acceleration, or a wrench
/// `[f; m]`.
pub type Vec6 = SVector<f64, 6>;
/// Frame Jacobian, 6 x [`MAX_JOINTS`]; columns `>= dof` are zero.
pub type Jacobian = SMatrix<f64, 6, MAX_JOINTS>;

/// Pose of the tool frame in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolPose {
    /// Position of the tool frame's origin in world coordinates \[m\].
    pub position_m: Vector3<f64>,
    /// Rotation `world_from_tool`: its columns are the tool's axes in world coordinates.
    pub rotation: Matrix3<f64>,
}

impl ToolPose {
    /// The world frame itself.
    pub fn identity() -> ToolPose {
        ToolPose {
            position_m: Vector3::zeros(),
            rotation: Matrix3::identity(),
        }
    }
}

/// Everything the control law needs at one state, computed in one pass (the kinematic tree is
/// walked once for pose, Jacobian and `Jdot qd`, and shared with the dynamics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmTerms {
    /// Tool pose.
    pub tool: ToolPose,
    /// Frame Jacobian of the tool (LOCAL_WORLD_ALIGNED).
    pub jacobian: Jacobian,
    /// `Jdot qd` of the tool origin (classical acceleration at `qdd = 0`).
    pub jdot_qd: Vec6,
    /// Mass matrix `M(q)` (armature included) [kg m^2].
    pub mass: JointMatrix,
    /// `bias(q, qd)` = Coriolis + centrifugal + gravity + viscous friction \[N m\].
    pub bias: Joints,
    /// Gravity torques alone, `g(q)` \[N m\].
    pub gravity: Joints,
}

impl ArmTerms {
    /// All zero, the mass matrix the identity (a starting value to compute into).
    pub fn zeroed() -> ArmTerms {
        ArmTerms {
            tool: ToolPose::identity(),
            jacobian: Jacobian::zeros(),
            jdot_qd: Vec6::zeros(),
            mass: JointMatrix::identity(),
            bias: Joints::zeros(),
            gravity: Joints::zeros(),
        }
    }
}

/// Limits of each joint, as a URDF gives them (`f64::INFINITY` where it gives none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lowest position [rad or m].
    pub lower: Joints,
    /// Highest position [rad or m].
    pub upper: Joints,
    /// Largest speed [rad/s or m/s].
    pub velocity: Joints,
    /// Largest effort [N m or N].
    pub effort: Joints,
}

impl JointLimits {
    /// No limits at all.
    pub fn unlimited() -> JointLimits {
        let inf = Joints::repeat(f64::INFINITY);
        JointLimits {
            lower: -inf,
            upper: inf,
            velocity: inf,
            effort: inf,
        }
    }
}

/// Kinematics and rigid-body dynamics of a serial arm with a run-time number of joints.
///
/// Implementations are pure and allocation-free after construction; every method returns in
/// bounded time.
pub trait Arm: core::fmt::Debug + Send + Sync {
    /// Number of joints in use, `1..=MAX_JOINTS`.
    fn dof(&self) -> usize;
    /// Joint names, base to tool (the order of every joint vector).
    fn joint_names(&self) -> &[String];
    /// Joint limits.
    fn limits(&self) -> JointLimits;
    /// Everything at state `(q, qd)`.
    fn terms(&self, q: &Joints, qd: &Joints) -> ArmTerms;
    /// Tool pose alone.
    fn tool_pose(&self, q: &Joints) -> ToolPose;
    /// Gravity torques alone, `g(q)` \[N m\] (the safe law's gravity compensation).
    fn gravity_torques(&self, q: &Joints) -> Joints;
    /// Potential energy of the moving links in gravity \[J\] (zero reference: the world origin).
    /// With the kinetic energy `qd^T M qd / 2` it gives the energy a plant without friction
    /// conserves; `gravity_torques` is its gradient.
    fn potential_energy_j(&self, q: &Joints) -> f64;
    /// Names of the frames of [`Arm::link_poses`], base to tool (a URDF arm: the link each
    /// joint moves), for viewers (`/tf`).
    fn link_names(&self) -> &[String];
    /// World pose of each link a joint moves, base to tool: `out[i]` is `world_from_link_i`,
    /// the frame of joint `i` moved by `q[i]` (a URDF arm: its child link's frame). Fills the
    /// first `dof` entries. Not for the 1 kHz loop's needs: for recording and viewing.
    fn link_poses(&self, q: &Joints, out: &mut [ToolPose; MAX_JOINTS]);
}

/// A boxed arm is an arm (so a plant or law can pick its arm at run time: `Box<dyn Arm>`).
impl<A: Arm + ?Sized> Arm for Box<A> {
    fn dof(&self) -> usize {
        (**self).dof()
    }
    fn joint_names(&self) -> &[String] {
        (**self).joint_names()
    }
    fn limits(&self) -> JointLimits {
        (**self).limits()
    }
    fn terms(&self, q: &Joints, qd: &Joints) -> ArmTerms {
        (**self).terms(q, qd)
    }
    fn tool_pose(&self, q: &Joints) -> ToolPose {
        (**self).tool_pose(q)
    }
    fn gravity_torques(&self, q: &Joints) -> Joints {
        (**self).gravity_torques(q)
    }
    fn potential_energy_j(&self, q: &Joints) -> f64 {
        (**self).potential_energy_j(q)
    }
    fn link_names(&self) -> &[String] {
        (**self).link_names()
    }
    fn link_poses(&self, q: &Joints, out: &mut [ToolPose; MAX_JOINTS]) {
        (**self).link_poses(q, out)
    }
}
