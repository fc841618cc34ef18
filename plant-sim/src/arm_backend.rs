//! A simulated arm from a URDF file ([`ArmSim`]) as a [`Backend`] of the bridge runner.

use tdyn_model::{Arm, Joints};
use tdyn_protocol::{MAX_DOF, plant_flags};

use crate::bridge::{Backend, Reading};
use crate::physics::ArmSim;

/// Any [`Arm`] and its table behind the runner. The sensor is ideal: it reports the full
/// wrench the tool exerts on the table, at the tool origin, world axes.
#[derive(Debug)]
pub struct ArmBackend<A: Arm> {
    sim: ArmSim<A>,
}

impl<A: Arm> ArmBackend<A> {
    /// Wraps a simulator.
    pub fn new(sim: ArmSim<A>) -> ArmBackend<A> {
        ArmBackend { sim }
    }

    /// The simulator.
    pub fn sim(&self) -> &ArmSim<A> {
        &self.sim
    }
}

impl<A: Arm> Backend for ArmBackend<A> {
    fn dof(&self) -> usize {
        self.sim.arm().dof()
    }

    fn simulated(&self) -> bool {
        true
    }

    fn read(&mut self) -> Reading {
        let n = self.dof();
        let (q, qd, w) = (self.sim.q(), self.sim.qd(), self.sim.wrench());
        let mut r = Reading {
            components: 6,
            ..Reading::default()
        };
        r.q_rad[..n].copy_from_slice(&q.as_slice()[..n]);
        r.qd_rad_s[..n].copy_from_slice(&qd.as_slice()[..n]);
        r.force_n = [w[0], w[1], w[2]];
        r.moment_nm = [w[3], w[4], w[5]];
        if self.sim.in_contact() {
            r.flags |= plant_flags::IN_CONTACT;
        }
        if self.sim.diverged() {
            r.flags |= plant_flags::DIVERGED;
        }
        r
    }

    fn apply(&mut self, tau_nm: &[f64; MAX_DOF]) {
        let mut tau = Joints::zeros();
        tau.as_mut_slice().copy_from_slice(tau_nm);
        self.sim.step(&tau);
    }

    fn apply_arriving(&mut self, tau_nm: &[f64; MAX_DOF], arrival: f64) {
        let mut tau = Joints::zeros();
        tau.as_mut_slice().copy_from_slice(tau_nm);
        let j =
            crate::physics::config::substeps_of(arrival * self.sim.period_s(), self.sim.step_s())
                .min(u64::from(self.sim.substeps()));
        self.sim.step_arriving(&tau, j as u32);
    }

    fn hold(&mut self) {
        self.sim.hold();
    }
}
