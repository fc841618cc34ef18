//! The simulated plant: the paper's two-link arm pressing on a stiff, stepped surface, or any
//! arm from a URDF file against a stiff table, served over iceoryx2 by a generic bridge runner.
//!
//! - [`physics`]: the pure core. Configuration ([`physics::SimConfig`] and its tables), the
//!   surface and contact model, the force-sensor model, and [`physics::Sim`], whose `step`
//!   advances the arm and environment by one publish period with fixed-step RK4. No clocks,
//!   threads, IPC or files.
//! - [`bridge`]: the runner that serves any [`bridge::Backend`] on the robot's topics (clock,
//!   publishing, hold and safe torque, status). A hardware bridge is this runner with another
//!   backend.
//! - [`sim_backend`]: the planar simulator as a backend; [`arm_backend`]: a URDF arm's.
//! - [`config`]: the scenario's `[plant]` table, parsed and validated.
#![warn(missing_docs)]

pub mod arm_backend;
pub mod bridge;
pub mod config;
pub mod physics;
pub mod sim_backend;
