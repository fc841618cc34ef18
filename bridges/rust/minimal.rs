//! A minimal tdyn bridge in Rust: two joints of unit inertia stand in for the robot's drives.
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tdyn_plant_sim::bridge::{self, Backend, Reading, RunnerOptions};
use tdyn_plant_sim::config::Clock;
use tdyn_protocol::{BusConfig, MAX_DOF};

/// The "robot": qdd = tau, integrated over each 1 ms period.
struct Joints {
    q: [f64; 2],
    qd: [f64; 2],
}

impl Backend for Joints {
    fn dof(&self) -> usize {
        2
    }
    fn simulated(&self) -> bool {
        true
    }
    fn read(&mut self) -> Reading {
        let mut r = Reading {
            components: 3,
            ..Reading::default()
        };
        r.q_rad[..2].copy_from_slice(&self.q);
        r.qd_rad_s[..2].copy_from_slice(&self.qd);
        r
    }
    fn apply(&mut self, tau_nm: &[f64; MAX_DOF]) {
        for ((q, qd), tau) in self.q.iter_mut().zip(&mut self.qd).zip(tau_nm) {
            *qd += tau * 1e-3;
            *q += *qd * 1e-3;
        }
    }
    fn hold(&mut self) {
        self.qd = [0.0; 2]; // no controller yet: the brakes
    }
}

fn main() {
    let periods = std::env::args().nth(1).and_then(|a| a.parse().ok()); // none: until stopped
    let mut limits = [0.0; MAX_DOF];
    limits[..2].fill(50.0);
    let opts = RunnerOptions {
        bus: BusConfig::from_flag_or_env(None).expect("prefix"), // $TDYN_PREFIX or "tdyn"
        clock: Clock::Realtime,
        // A real drive applies a set-point when it comes (Backend::apply_arriving's default).
        torque_timing: Default::default(),
        period_ns: 1_000_000,
        hold_cycles: 20,
        safe_damping: [2.0; MAX_DOF],
        tau_max_nm: limits,
        tau_step_max_nm: limits.map(|_| 50.0), // the rate limit, per period
        status_every_cycles: 100,
        max_cycles: periods,
        rt: Default::default(),
        stop: Arc::new(AtomicBool::new(false)),
        republish_ns: 100_000_000,
    };
    let summary = bridge::run(
        &mut Joints {
            q: [0.0; 2],
            qd: [0.0; 2],
        },
        &opts,
    )
    .expect("bridge");
    println!(
        "minimal: {} periods, {} on the brakes",
        summary.cycles, summary.braked_cycles
    );
}
