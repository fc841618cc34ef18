//! Manipulator models for tdyn.
//!
//! - [`Manipulator`]: the trait the control law and the plant are written against, with the
//!   number of joints `N` as a const generic (task space has `N` axes too, as in the paper).
//! - [`TwoLinkPlanar`] ([`planar2`]): the paper's planar two-link arm in the y-z plane.
//! - [`arm::Arm`]: arms with a run-time number of joints (URDF), in fixed-capacity types;
//!   [`TwoLinkPlanar`] implements it too (as the 3-D arm it is, in the world's y-z plane).
//! - [`urdf_arm`]: [`UrdfArm`], a serial arm loaded from a URDF file ([`UrdfArmConfig`]),
//!   its kinematics and dynamics computed by `chain` (world-frame CRBA and RNEA, one pass).
//! - [`surface::SurfaceConfig`]: the surface profile `z_s(y)` (Eq. 17): the plant's truth,
//!   and the controller's geometry feedforward when the surface is roughly known.
//!
//! Everything here is pure: no allocation, no I/O, no failure on the hot path. The controller
//! uses a model as its estimate (`M_hat`, `v_hat`) and the plant as its truth, each built from
//! its own [`TwoLinkParams`], so a model mismatch is one config change.
#![warn(missing_docs)]

pub mod arm;
mod chain;
pub mod planar2;
pub mod surface;
pub mod urdf_arm;

pub use arm::{
    Arm, ArmTerms, Jacobian, JointLimits, JointMatrix, Joints, MAX_JOINTS, ToolPose, Vec6,
};
pub use planar2::{Elbow, IkError, ParamsError, TwoLinkParams, TwoLinkPlanar};
pub use urdf_arm::{UrdfArm, UrdfArmConfig, UrdfError};

use nalgebra::{SMatrix, SVector};

/// Joint-space vector of an `N`-joint arm (rad, rad/s, N m, ...).
pub type JointVec<const N: usize> = SVector<f64, N>;
/// Task-space vector (m, N, ...), `N` axes.
pub type TaskVec<const N: usize> = SVector<f64, N>;
/// `N x N` matrix (Jacobian, mass matrix).
pub type Mat<const N: usize> = SMatrix<f64, N, N>;

/// Kinematics and rigid-body dynamics of an `N`-joint manipulator whose task space has `N`
/// axes (the paper's square case).
///
/// Dynamics convention: `M(q) qdd + v(q, qd) = tau_applied`, where `v` holds Coriolis,
/// centrifugal and gravity terms. Contact forces enter as `- J^T f` (see SPEC section 1).
pub trait Manipulator<const N: usize> {
    /// Tip position in task coordinates, `x = fk(q)` \[m\].
    fn forward_kinematics(&self, q_rad: &JointVec<N>) -> TaskVec<N>;
    /// Jacobian `J = dx/dq` [m/rad].
    fn jacobian(&self, q_rad: &JointVec<N>) -> Mat<N>;
    /// `Jdot(q, qd) * qd` [m/s^2]: the velocity-product term of the tip acceleration.
    fn jacobian_dot_qd(&self, q_rad: &JointVec<N>, qd_rad_s: &JointVec<N>) -> TaskVec<N>;
    /// Generalized mass matrix `M(q)` [kg m^2], symmetric positive definite.
    fn mass_matrix(&self, q_rad: &JointVec<N>) -> Mat<N>;
    /// Bias forces `v(q, qd)` [N m]: Coriolis, centrifugal and gravity.
    fn bias_forces(&self, q_rad: &JointVec<N>, qd_rad_s: &JointVec<N>) -> JointVec<N>;
    /// Gravity torques alone, `v(q, 0)` [N m] (used by safe laws: gravity compensation).
    fn gravity_torques(&self, q_rad: &JointVec<N>) -> JointVec<N> {
        self.bias_forces(q_rad, &JointVec::<N>::zeros())
    }
    /// Total mechanical energy (kinetic + potential) \[J\]; for checks and tests.
    fn energy(&self, q_rad: &JointVec<N>, qd_rad_s: &JointVec<N>) -> f64;
}
