//! What a robot, simulated or real, must provide to be served by the runner.

use tdyn_protocol::MAX_DOF;

/// One reading of the robot.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reading {
    /// Joint positions [rad].
    pub q_rad: [f64; MAX_DOF],
    /// Joint velocities [rad/s].
    pub qd_rad_s: [f64; MAX_DOF],
    /// Force the tool exerts on the environment at the tool origin, world axes [N].
    pub force_n: [f64; 3],
    /// Moment about the tool origin, world axes [N m] (zero without a moment sensor).
    pub moment_nm: [f64; 3],
    /// Components the sensor measures: 3 (force) or 6 (force and moment).
    pub components: u32,
    /// Extra `plant_flags` the backend reports (contact, diverged, ...).
    pub flags: u32,
}

/// What a robot (simulated or real) must provide to be served by the runner.
///
/// A hardware bridge implements this over its drive bus: `read` samples encoders and the
/// force sensor, `apply` writes torque set-points, `hold` keeps the arm on its brakes. The
/// runner calls them from its real-time loop, so each must be bounded in time and must not
/// allocate.
pub trait Backend {
    /// Number of joints.
    fn dof(&self) -> usize;
    /// Whether this is a simulator (reported in the status flags).
    fn simulated(&self) -> bool;
    /// Samples the robot.
    fn read(&mut self) -> Reading;
    /// Applies `tau_nm` (first `dof` entries) for one period: a simulator integrates it, a
    /// real robot writes the set-point and returns.
    fn apply(&mut self, tau_nm: &[f64; MAX_DOF]);
    /// Applies `tau_nm` for one period in which it arrived `arrival` (a fraction of the
    /// period, `0..=1`) after the period's start: a simulator holds the previous torque until
    /// then (`[plant] torque_timing = "arrival"`). A real drive writes the set-point when it
    /// comes, so the default is [`Backend::apply`].
    fn apply_arriving(&mut self, tau_nm: &[f64; MAX_DOF], arrival: f64) {
        let _ = arrival;
        self.apply(tau_nm);
    }
    /// One period on the brakes, no torque: no controller has commanded the arm yet, and a
    /// real drive holds its pose until one does (a simulator keeps the arm where it is).
    fn hold(&mut self);
}

impl<B: Backend + ?Sized> Backend for Box<B> {
    fn dof(&self) -> usize {
        (**self).dof()
    }
    fn simulated(&self) -> bool {
        (**self).simulated()
    }
    fn read(&mut self) -> Reading {
        (**self).read()
    }
    fn apply(&mut self, tau_nm: &[f64; MAX_DOF]) {
        (**self).apply(tau_nm)
    }
    fn apply_arriving(&mut self, tau_nm: &[f64; MAX_DOF], arrival: f64) {
        (**self).apply_arriving(tau_nm, arrival)
    }
    fn hold(&mut self) {
        (**self).hold()
    }
}
