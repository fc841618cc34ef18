//! The simulator as a [`Backend`] of the bridge runner.

use tdyn_model::JointVec;
use tdyn_protocol::{MAX_DOF, plant_flags};

use crate::bridge::{Backend, Reading};
use crate::physics::Sim;
use crate::physics::config::substeps_of;

/// The paper's arm and environment behind the runner.
#[derive(Debug)]
pub struct SimBackend {
    sim: Sim,
}

impl SimBackend {
    /// Wraps a simulator.
    pub fn new(sim: Sim) -> SimBackend {
        SimBackend { sim }
    }

    /// The simulator.
    pub fn sim(&self) -> &Sim {
        &self.sim
    }
}

impl Backend for SimBackend {
    fn dof(&self) -> usize {
        2
    }

    fn simulated(&self) -> bool {
        true
    }

    fn read(&mut self) -> Reading {
        let q = self.sim.q_rad();
        let qd = self.sim.qd_rad_s();
        let f = self.sim.sensed_force_n();
        let mut r = Reading::default();
        r.q_rad[..2].copy_from_slice(q.as_slice());
        r.qd_rad_s[..2].copy_from_slice(qd.as_slice());
        // The arm moves in the world's y-z plane: its task axes (y, z) are world axes.
        r.force_n = [0.0, f[0], f[1]];
        r.components = 3;
        if self.sim.in_contact() {
            r.flags |= plant_flags::IN_CONTACT;
        }
        if self.sim.diverged() {
            r.flags |= plant_flags::DIVERGED;
        }
        r
    }

    fn apply(&mut self, tau_nm: &[f64; MAX_DOF]) {
        self.sim.step(&JointVec::<2>::new(tau_nm[0], tau_nm[1]));
    }

    fn apply_arriving(&mut self, tau_nm: &[f64; MAX_DOF], arrival: f64) {
        let h = self.sim.period_s() / f64::from(self.sim.substeps().max(1));
        let j = substeps_of(arrival * self.sim.period_s(), h).min(u64::from(self.sim.substeps()));
        self.sim
            .step_arriving(&JointVec::<2>::new(tau_nm[0], tau_nm[1]), j as u32);
    }

    fn hold(&mut self) {
        self.sim.hold();
    }
}
