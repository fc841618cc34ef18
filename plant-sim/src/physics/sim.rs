//! The plant: arm state, contact dynamics and the fixed-step RK4 integrator.

use tdyn_model::{JointVec, Manipulator, Mat, TaskVec, TwoLinkPlanar};

use super::{ConfigError, DelayLine, EnvironmentConfig, ForceSensor, SimConfig};

/// Joint accelerations and contact force of the plant at one state under one torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantRates {
    /// `qdd` [rad/s^2].
    pub qdd_rad_s2: JointVec<2>,
    /// Force the tip exerts on the environment, `[f_y, f_z]` \[N\]; `f_z <= 0`, `f_y = 0`.
    pub f_n: TaskVec<2>,
}

/// The simulated plant: the two-link arm and its environment, advanced one publish period at
/// a time by [`Sim::step`].
///
/// Pure and allocation-free after [`Sim::new`]: no clocks, no I/O. Time is the number of
/// steps times the period, so it never drifts.
#[derive(Debug, Clone)]
pub struct Sim {
    arm: TwoLinkPlanar,
    environment: EnvironmentConfig,
    period_s: f64,
    substeps: u32,
    step_s: f64,
    sensor: ForceSensor,
    q_rad: JointVec<2>,
    qd_rad_s: JointVec<2>,
    /// Torque held over the last step (zero before the first), used for the force readouts:
    /// with an environment mass the contact force depends on the acceleration, hence on tau.
    tau_nm: JointVec<2>,
    steps: u64,
    diverged: bool,
    /// Constant force the tool exerts on a static load [N] (the paper's `f_0`).
    load_n: TaskVec<2>,
    /// Study options: the torque applied and the force published, whole steps late.
    torque_delay: DelayLine<JointVec<2>>,
    sensor_delay: DelayLine<TaskVec<2>>,
    /// Substeps of each period over which the previous torque is still held (the fraction
    /// of `torque_delay_s`).
    delay_switch: u32,
    /// The last period was on the brakes (or none ran yet): no torque to hold before a new one.
    from_brakes: bool,
}

impl Sim {
    /// Validates `config`, builds the arm and puts it at rest at the start pose.
    pub fn new(config: &SimConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let arm = TwoLinkPlanar::new(config.arm)
            .map_err(|e| ConfigError::new(e.key, e.problem).under("arm"))?;
        let q_rad = arm
            .inverse_kinematics(config.start.tip_m, config.start.elbow)
            .map_err(|e| ConfigError::new("start.tip_m", e.to_string()))?;
        Ok(Self {
            arm,
            environment: config.environment,
            period_s: config.period_s,
            substeps: config.substeps,
            step_s: config.step_s(),
            sensor: ForceSensor::with_period(
                &config.sensor,
                config.period_s,
                config.arm.gravity_mps2,
            ),
            q_rad,
            qd_rad_s: JointVec::<2>::zeros(),
            tau_nm: JointVec::<2>::zeros(),
            steps: 0,
            diverged: false,
            load_n: TaskVec::<2>::new(config.load_n[0], config.load_n[1]),
            torque_delay: DelayLine::new(config.torque_delay_resolved().0, JointVec::<2>::zeros()),
            sensor_delay: DelayLine::new(config.sensor_delay_cycles, TaskVec::<2>::zeros()),
            delay_switch: config.torque_delay_resolved().1,
            from_brakes: true,
        })
    }

    /// Advances one period with `substeps` classical RK4 steps, holding `tau_nm` constant
    /// over the period (zero-order hold, as a drive holds its last command).
    ///
    /// If the result is not finite (a NaN torque, or a blow-up), the state and the held
    /// torque are left at their last finite values and [`Sim::diverged`] is set (sticky until
    /// [`Sim::reset_to`]); time still advances, so the shell's clock and sequence numbers stay
    /// consistent, and the next step tries again from the kept state.
    ///
    /// With `torque_delay_cycles = d` the torque held is the one given `d` steps earlier;
    /// with a fraction of a cycle in `torque_delay_s` the previous torque is held over the
    /// first substeps of the period (see [`Sim::step_arriving`]).
    pub fn step(&mut self, tau_nm: &JointVec<2>) {
        self.step_arriving(tau_nm, 0);
    }

    /// Advances one period in which `tau_nm` arrives `arrival_substeps` substeps after its
    /// start: the torque held over the last period acts before it, `tau_nm` from then on (a
    /// drive that applies a set-point when it arrives). The study delays come on top (the
    /// switch is clamped to the period: a torque arriving later acts from the next period).
    /// After a period on the brakes there is no torque to hold, and `tau_nm` acts
    /// throughout. `arrival_substeps = 0` is [`Sim::step`]'s zero-order hold, bit for bit.
    pub fn step_arriving(&mut self, tau_nm: &JointVec<2>, arrival_substeps: u32) {
        let tau_nm = &self.torque_delay.push(*tau_nm);
        let switch = if self.from_brakes {
            0
        } else {
            self.delay_switch
                .saturating_add(arrival_substeps)
                .min(self.substeps)
        };
        let before = self.tau_nm;
        self.from_brakes = false;
        let h = self.step_s;
        let (mut q, mut qd) = (self.q_rad, self.qd_rad_s);
        for i in 0..self.substeps {
            let tau_nm = if i < switch { &before } else { tau_nm };
            let a1 = self.acceleration(&q, &qd, tau_nm);
            let (q2, qd2) = (q + qd * (0.5 * h), qd + a1 * (0.5 * h));
            let a2 = self.acceleration(&q2, &qd2, tau_nm);
            let (q3, qd3) = (q + qd2 * (0.5 * h), qd + a2 * (0.5 * h));
            let a3 = self.acceleration(&q3, &qd3, tau_nm);
            let (q4, qd4) = (q + qd3 * h, qd + a3 * h);
            let a4 = self.acceleration(&q4, &qd4, tau_nm);
            q += (qd + qd2 * 2.0 + qd3 * 2.0 + qd4) * (h / 6.0);
            qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
        }
        self.steps += 1;
        if q.iter().chain(qd.iter()).all(|v| v.is_finite()) {
            self.q_rad = q;
            self.qd_rad_s = qd;
            self.tau_nm = *tau_nm;
        } else {
            self.diverged = true;
        }
    }

    /// Lets one period pass with the arm on its brakes: it does not move, and no torque is
    /// applied (a real drive holds its pose until a controller commands it).
    pub fn hold(&mut self) {
        self.steps += 1;
        self.from_brakes = true;
        self.qd_rad_s = JointVec::<2>::zeros();
        self.tau_nm = JointVec::<2>::zeros();
    }

    fn acceleration(&self, q: &JointVec<2>, qd: &JointVec<2>, tau: &JointVec<2>) -> JointVec<2> {
        self.dynamics(q, qd, tau).qdd_rad_s2
    }

    /// Accelerations and contact force at state `(q, qd)` under torque `tau` (SPEC section 2).
    ///
    /// Free: `M qdd = tau - v`. Below the surface, `M qdd + v = tau - Jz^T f_z` with
    /// `f_z = M_E zdd + C_E zd + K_E pen` and `zdd = Jz qdd + (Jdot qd)_z`; substituting gives
    /// one linear system for arm and environment mass together,
    /// `(M + M_E Jz^T Jz) qdd = tau - v - Jz^T (M_E (Jdot qd)_z + C_E zd + K_E pen)`.
    /// If its force would pull (`f_z > 0`), the tip separates: the free solution holds.
    pub fn dynamics(
        &self,
        q_rad: &JointVec<2>,
        qd_rad_s: &JointVec<2>,
        tau_nm: &JointVec<2>,
    ) -> PlantRates {
        let m = self.arm.mass_matrix(q_rad);
        // A static load (paper's f_0) acts like contact: the arm feels -J^T f_0, the sensor f_0.
        // The tool's weight is felt the same way (the sensor's model adds it to its reading).
        let load = self.load_n;
        let felt = load + self.sensor.tool_weight_n();
        let rhs_free = if felt == TaskVec::<2>::zeros() {
            tau_nm - self.arm.bias_forces(q_rad, qd_rad_s)
        } else {
            tau_nm
                - self.arm.bias_forces(q_rad, qd_rad_s)
                - self.arm.jacobian(q_rad).transpose() * felt
        };
        // Solved only when needed: in contact the free accelerations are usually not.
        let free = || PlantRates {
            qdd_rad_s2: solve2(&m, &rhs_free),
            f_n: load,
        };
        let tip_m = self.arm.forward_kinematics(q_rad);
        let Some(penetration_m) = self.environment.penetration_m(&tip_m) else {
            return free();
        };
        let env = &self.environment;
        // Row z of J, as a joint vector: f_z acts on the joints through Jz^T.
        let jz = self.arm.jacobian(q_rad).row(1).transpose();
        let zd_mps = jz.dot(qd_rad_s);
        let spring_damper_n = env.damping_ns_per_m * zd_mps + env.stiffness_n_per_m * penetration_m;
        let (qdd_rad_s2, f_z_n) = if env.mass_kg == 0.0 {
            // Massless environment: the force is known before the accelerations.
            if spring_damper_n >= 0.0 {
                return free();
            }
            (
                solve2(&m, &(rhs_free - jz * spring_damper_n)),
                spring_damper_n,
            )
        } else {
            let jdqd_z = self.arm.jacobian_dot_qd(q_rad, qd_rad_s)[1];
            let a = m + jz * jz.transpose() * env.mass_kg;
            let rhs = rhs_free - jz * (env.mass_kg * jdqd_z + spring_damper_n);
            let qdd = solve2(&a, &rhs);
            (qdd, env.mass_kg * (jz.dot(&qdd) + jdqd_z) + spring_damper_n)
        };
        if f_z_n < 0.0 {
            PlantRates {
                qdd_rad_s2,
                f_n: TaskVec::<2>::new(0.0, f_z_n) + load,
            }
        } else {
            free()
        }
    }

    /// Simulated time \[s\]: steps taken times the period.
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.period_s
    }

    /// Number of [`Sim::step`] calls so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// RK4 substeps per period.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Publish period \[s\] (one step).
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// The arm model the plant integrates (its truth).
    pub fn arm(&self) -> &TwoLinkPlanar {
        &self.arm
    }

    /// The environment the plant integrates.
    pub fn environment(&self) -> &EnvironmentConfig {
        &self.environment
    }

    /// Joint angles \[rad\].
    pub fn q_rad(&self) -> JointVec<2> {
        self.q_rad
    }

    /// Joint rates [rad/s].
    pub fn qd_rad_s(&self) -> JointVec<2> {
        self.qd_rad_s
    }

    /// Torque held over the last step [N m] (zero before the first step).
    pub fn applied_torque_nm(&self) -> JointVec<2> {
        self.tau_nm
    }

    /// Tip position `[y, z]` \[m\].
    pub fn tip_m(&self) -> TaskVec<2> {
        self.arm.forward_kinematics(&self.q_rad)
    }

    /// Tip velocity `[yd, zd]` [m/s].
    pub fn tip_velocity_mps(&self) -> TaskVec<2> {
        self.arm.jacobian(&self.q_rad) * self.qd_rad_s
    }

    /// True contact force at the current state \[N\] (the tool on the environment), evaluated
    /// with the torque held over the last step.
    pub fn contact_force_n(&self) -> TaskVec<2> {
        self.dynamics(&self.q_rad, &self.qd_rad_s, &self.tau_nm).f_n
    }

    /// One force-sensor reading at the current state \[N\]: [`Sim::contact_force_n`] plus the
    /// sensor's bias and noise (advances the noise generator). With `sensor_delay_cycles = d`
    /// it returns the reading taken `d` calls earlier (one call per published sample).
    pub fn sensed_force_n(&mut self) -> TaskVec<2> {
        let f_n = self.contact_force_n();
        let theta = self.q_rad[0] + self.q_rad[1];
        let reading = self.sensor.measure_at(&f_n, theta, self.time_s());
        self.sensor_delay.push(reading)
    }

    /// Whether the environment is pushing on the tip now (`f_z < 0`). A tip below the surface
    /// but leaving it fast enough for the damper to cancel the spring is not in contact.
    pub fn in_contact(&self) -> bool {
        self.contact_force_n()[1] < 0.0
    }

    /// Mechanical energy of the arm, kinetic plus gravity potential \[J\].
    pub fn energy_j(&self) -> f64 {
        self.arm.energy(&self.q_rad, &self.qd_rad_s)
    }

    /// Energy stored in the contact spring, `K_E pen^2 / 2` \[J\] (zero out of contact). On a
    /// flat surface without damping, `energy_j() + spring_energy_j()` is conserved under zero
    /// torque.
    pub fn spring_energy_j(&self) -> f64 {
        let tip_m = self.tip_m();
        self.environment
            .penetration_m(&tip_m)
            .map_or(0.0, |p| 0.5 * self.environment.stiffness_n_per_m * p * p)
    }

    /// Whether a step ever produced a non-finite state (which was then refused).
    pub fn diverged(&self) -> bool {
        self.diverged
    }

    /// Puts the arm in state `(q, qd)` and clears [`Sim::diverged`]; time, the held torque and
    /// the sensor's noise sequence carry on. A non-finite state is refused (and flagged).
    pub fn reset_to(&mut self, q_rad: &JointVec<2>, qd_rad_s: &JointVec<2>) {
        if q_rad.iter().chain(qd_rad_s.iter()).all(|v| v.is_finite()) {
            self.q_rad = *q_rad;
            self.qd_rad_s = *qd_rad_s;
            self.diverged = false;
        } else {
            self.diverged = true;
        }
    }
}

/// Solves the 2x2 system `a x = b` by Cramer's rule. A singular `a` (impossible for a valid
/// arm) yields non-finite values, which [`Sim::step`] catches, rather than a panic.
fn solve2(a: &Mat<2>, b: &JointVec<2>) -> JointVec<2> {
    let det = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
    JointVec::<2>::new(
        (b[0] * a[(1, 1)] - a[(0, 1)] * b[1]) / det,
        (a[(0, 0)] * b[1] - a[(1, 0)] * b[0]) / det,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::{SensorConfig, SurfaceConfig};
    use tdyn_model::Elbow;

    fn paper() -> Sim {
        Sim::new(&SimConfig::paper()).unwrap()
    }

    fn sim_with(environment: EnvironmentConfig) -> Sim {
        Sim::new(&SimConfig {
            environment,
            ..SimConfig::paper()
        })
        .unwrap()
    }

    fn q_at(sim: &Sim, y: f64, z: f64) -> JointVec<2> {
        sim.arm().inverse_kinematics([y, z], Elbow::Up).unwrap()
    }

    /// A static load f_0 is sensed as f_0 and felt by the arm as -J^T f_0, like contact.
    #[test]
    fn static_load_is_sensed_and_pushes_back_on_the_arm() {
        let free = Sim::new(&SimConfig {
            environment: EnvironmentConfig::free_space(),
            ..SimConfig::paper()
        })
        .unwrap();
        let loaded = Sim::new(&SimConfig {
            environment: EnvironmentConfig::free_space(),
            load_n: [5.0, -40.0],
            ..SimConfig::paper()
        })
        .unwrap();
        let q = q_at(&free, 2.3, 0.2);
        let qd = JointVec::<2>::new(0.1, -0.2);
        let tau = JointVec::<2>::new(10.0, 3.0);
        let a = free.dynamics(&q, &qd, &tau);
        let b = loaded.dynamics(&q, &qd, &tau);
        assert_eq!(b.f_n, TaskVec::<2>::new(5.0, -40.0));
        let m = free.arm().mass_matrix(&q);
        let reaction = m * (b.qdd_rad_s2 - a.qdd_rad_s2);
        let expect = -(free.arm().jacobian(&q).transpose() * TaskVec::<2>::new(5.0, -40.0));
        assert!((reaction - expect).norm() < 1e-9, "{reaction} vs {expect}");
    }

    #[test]
    fn sim_starts_at_rest_at_the_paper_start_pose() {
        let sim = paper();
        let tip = sim.tip_m();
        assert!((tip[0] - 2.05).abs() < 1e-12 && (tip[1] - 0.002).abs() < 1e-12);
        assert!(sim.q_rad()[1] < 0.0);
        assert_eq!(sim.qd_rad_s(), JointVec::<2>::zeros());
        assert_eq!(sim.time_s(), 0.0);
        assert!(!sim.in_contact() && !sim.diverged());
        assert_eq!(sim.contact_force_n(), TaskVec::<2>::zeros());
    }

    #[test]
    fn contact_pressing_into_surface_gives_negative_f_z() {
        let mut sim = paper();
        let q = q_at(&sim, 2.1, -0.001);
        sim.reset_to(&q, &JointVec::<2>::zeros());
        let f = sim.contact_force_n();
        assert_eq!(f[0], 0.0);
        assert!((f[1] - (-1000.0)).abs() < 1e-6, "f = {f:?}");
        assert!(sim.in_contact());
        assert!((sim.spring_energy_j() - 0.5).abs() < 1e-9);
    }

    /// SPEC section 1: the arm obeys `M qdd + v = tau - J^T f`.
    #[test]
    fn contact_reaction_on_arm_is_minus_jt_f() {
        let contact = sim_with(EnvironmentConfig {
            damping_ns_per_m: 300.0,
            ..EnvironmentConfig::paper()
        });
        let free = sim_with(EnvironmentConfig::free_space());
        let tau = JointVec::<2>::new(120.0, -35.0);
        for (y, z, qd) in [
            (2.1, -0.0005, JointVec::<2>::new(0.1, -0.2)),
            (2.5, -0.0060, JointVec::<2>::new(-0.3, 0.5)),
            (2.9, -0.0102, JointVec::<2>::new(0.0, 0.0)),
        ] {
            let q = q_at(&contact, y, z);
            let with = contact.dynamics(&q, &qd, &tau);
            let without = free.dynamics(&q, &qd, &tau);
            assert!(with.f_n[1] < 0.0 && with.f_n[0] == 0.0, "{with:?}");
            let m = contact.arm().mass_matrix(&q);
            let j = contact.arm().jacobian(&q);
            let lhs = m * (with.qdd_rad_s2 - without.qdd_rad_s2);
            let rhs = -(j.transpose() * with.f_n);
            assert!((lhs - rhs).norm() < 1e-9 * rhs.norm(), "{lhs:?} vs {rhs:?}");
        }
    }

    #[test]
    fn contact_with_environment_mass_is_consistent() {
        let sim = sim_with(EnvironmentConfig {
            mass_kg: 5.0,
            damping_ns_per_m: 200.0,
            ..EnvironmentConfig::paper()
        });
        let q = q_at(&sim, 2.4, -0.004);
        let qd = JointVec::<2>::new(0.2, -0.1);
        let tau = JointVec::<2>::new(300.0, 80.0);
        let r = sim.dynamics(&q, &qd, &tau);
        assert!(r.f_n[1] < 0.0);
        let arm = sim.arm();
        let jz = arm.jacobian(&q).row(1).transpose();
        let zdd = jz.dot(&r.qdd_rad_s2) + arm.jacobian_dot_qd(&q, &qd)[1];
        let pen = arm.forward_kinematics(&q)[1] - sim.environment().surface.height_m(2.4);
        let expected_f = 5.0 * zdd + 200.0 * jz.dot(&qd) + 1e6 * pen;
        assert!((r.f_n[1] - expected_f).abs() < 1e-8 * expected_f.abs());
        let residual = arm.mass_matrix(&q) * r.qdd_rad_s2 + arm.bias_forces(&q, &qd) - tau
            + arm.jacobian(&q).transpose() * r.f_n;
        assert!(residual.norm() < 1e-9 * tau.norm());
    }

    #[test]
    fn contact_none_outside_range_or_above_surface() {
        let sim = paper();
        let zero = JointVec::<2>::zeros();
        for (y, z) in [(1.95, -0.001), (3.05, -0.02), (2.1, 0.0001), (2.9, -0.0099)] {
            let q = q_at(&sim, y, z);
            assert_eq!(
                sim.dynamics(&q, &zero, &zero).f_n,
                TaskVec::<2>::zeros(),
                "at ({y}, {z})"
            );
        }
    }

    #[test]
    fn contact_clamp_never_pulls() {
        // Damped surface, tip below it but leaving fast: C zd + K pen > 0 must give f = 0.
        let sim = sim_with(EnvironmentConfig {
            damping_ns_per_m: 1e3,
            ..EnvironmentConfig::paper()
        });
        let free = sim_with(EnvironmentConfig::free_space());
        let q = q_at(&sim, 2.1, -1e-4);
        let j = sim.arm().jacobian(&q);
        let qd = j.try_inverse().unwrap() * TaskVec::<2>::new(0.0, 1.0); // 1 m/s up
        let tau = JointVec::<2>::zeros();
        let r = sim.dynamics(&q, &qd, &tau);
        assert_eq!(r.f_n, TaskVec::<2>::zeros());
        assert_eq!(r.qdd_rad_s2, free.dynamics(&q, &qd, &tau).qdd_rad_s2);

        // Environment mass, arm yanked upwards hard: M_E zdd would pull, so the tip separates.
        let heavy = sim_with(EnvironmentConfig {
            mass_kg: 50.0,
            ..EnvironmentConfig::paper()
        });
        let up = heavy.arm().jacobian(&q).transpose() * TaskVec::<2>::new(0.0, 5e4);
        let r = heavy.dynamics(&q, &JointVec::<2>::zeros(), &up);
        assert_eq!(r.f_n, TaskVec::<2>::zeros());

        // Sweep: no state or torque ever gives f_z > 0.
        let mut worst = f64::NEG_INFINITY;
        for (i, s) in [&sim, &heavy].into_iter().enumerate() {
            for k in 0..2000 {
                let t = k as f64;
                let y = 2.0 + 0.5 * (1.0 + (0.37 * t).sin());
                let z = -0.012 + 0.01 * (0.71 * t + i as f64).cos();
                let q = q_at(s, y, z);
                let qd = JointVec::<2>::new((1.3 * t).sin(), (0.9 * t).cos()) * 2.0;
                let tau = JointVec::<2>::new(3e3 * (0.5 * t).sin(), 3e3 * (0.3 * t).cos());
                worst = worst.max(s.dynamics(&q, &qd, &tau).f_n[1]);
            }
        }
        assert!(worst <= 0.0, "largest f_z = {worst}");
    }

    /// Free arm, gravity on, zero torque, no environment: 10 s at 10 kHz.
    ///
    /// RK4's local error is O(h^5) times the fifth derivative of the motion; with the arm's
    /// time scales near 1 s and h = 1e-4 s that is ~1e-20 per step, so what remains is
    /// rounding: measured max |dE| / |E0| = 1.1e-12 (|E0| = 168.7 J). The bound, 1e-10,
    /// leaves ~100x margin yet catches a wrong RK4 weight or an energy-inconsistent M or v
    /// (those drift by 1e-4 or more).
    #[test]
    fn free_arm_conserves_energy_over_10_s() {
        let mut sim = sim_with(EnvironmentConfig::free_space());
        let e0 = sim.energy_j();
        let tau = JointVec::<2>::zeros();
        let mut max_drift: f64 = 0.0;
        let mut max_speed: f64 = 0.0;
        for _ in 0..10_000 {
            sim.step(&tau);
            max_drift = max_drift.max((sim.energy_j() - e0).abs());
            max_speed = max_speed.max(sim.qd_rad_s().norm());
        }
        assert!((sim.time_s() - 10.0).abs() < 1e-9);
        assert!(
            max_speed > 1.0,
            "the arm should swing, max |qd| = {max_speed}"
        );
        let rel = max_drift / e0.abs();
        eprintln!("free-arm energy: E0 = {e0} J, max |dE| / |E0| = {rel:e}");
        assert!(rel < 1e-10, "relative drift {rel:e}");
    }

    fn flat_floor() -> EnvironmentConfig {
        EnvironmentConfig {
            y_min_m: -10.0,
            y_max_m: 10.0,
            surface: SurfaceConfig {
                step_depth_m: 0.0,
                ..SurfaceConfig::paper()
            },
            ..EnvironmentConfig::paper()
        }
    }

    /// Sustained contact on a flat, undamped floor under a constant torque: the conserved
    /// quantity is `T + V_gravity + K pen^2 / 2 - tau . q`. The tip presses with 100 N and
    /// oscillates at the contact frequency (~380 rad/s, omega h ~ 0.04) without ever leaving
    /// the floor, so the right-hand side stays smooth and RK4 keeps its full order: measured
    /// drift 9e-12 of |E0| over 1 s (rounding, mostly in the large `tau . q` term), bound
    /// 1e-10.
    #[test]
    fn sustained_contact_conserves_energy() {
        let mut sim = sim_with(flat_floor());
        let q_eq = q_at(&sim, 2.1, -1e-4);
        let tau = sim.arm().gravity_torques(&q_eq)
            + sim.arm().jacobian(&q_eq).transpose() * TaskVec::<2>::new(0.0, -100.0);
        sim.reset_to(&q_at(&sim, 2.1, -0.5e-4), &JointVec::<2>::zeros());
        let total = |s: &Sim| s.energy_j() + s.spring_energy_j() - tau.dot(&s.q_rad());
        let e0 = total(&sim);
        let (mut max_drift, mut min_f, mut max_f) = (0.0_f64, 0.0_f64, f64::NEG_INFINITY);
        for _ in 0..1000 {
            sim.step(&tau);
            max_drift = max_drift.max((total(&sim) - e0).abs());
            let f_z = sim.contact_force_n()[1];
            (min_f, max_f) = (min_f.min(f_z), max_f.max(f_z));
        }
        assert!(
            max_f < -10.0,
            "the tip must stay in contact, max f_z = {max_f}"
        );
        assert!(min_f < -140.0, "the tip must oscillate, min f_z = {min_f}");
        let rel = max_drift / e0.abs();
        eprintln!("sustained contact energy: max |dE| / |E0| = {rel:e}");
        assert!(rel < 1e-10, "relative drift {rel:e}");
    }

    /// Arm dropped onto a flat, undamped floor: it bounces ~25 times in 2 s with impacts near
    /// 1 m/s and forces near 9 kN. The contact force is continuous at touch-down but its slope
    /// is not, so each impact costs RK4 an O(h^2) energy error (no event location); measured
    /// at 10 kHz: 3.8e-5 of |E0| (20 kHz: 3.4e-6), bound 1e-4. This bounds the loss, it is
    /// not a conservation test; `sustained_contact_conserves_energy` is.
    #[test]
    fn bouncing_on_flat_floor_loses_little_energy() {
        let mut sim = sim_with(flat_floor());
        let e0 = sim.energy_j() + sim.spring_energy_j();
        let tau = JointVec::<2>::zeros();
        let mut contact_steps = 0;
        let mut max_drift: f64 = 0.0;
        for _ in 0..2000 {
            sim.step(&tau);
            contact_steps += usize::from(sim.in_contact());
            max_drift = max_drift.max((sim.energy_j() + sim.spring_energy_j() - e0).abs());
        }
        assert!(contact_steps > 100, "the tip should hit the floor");
        let rel = max_drift / e0.abs();
        eprintln!("bouncing energy: max |dE| / |E0| = {rel:e}, {contact_steps} contact steps");
        assert!(rel < 1e-4, "relative drift {rel:e}");
    }

    #[test]
    fn held_arm_stays_put() {
        let mut sim = paper();
        let q0 = sim.q_rad();
        let tau = sim.arm().gravity_torques(&q0);
        for _ in 0..1000 {
            sim.step(&tau);
        }
        assert!((sim.q_rad() - q0).norm() < 1e-12, "{:?}", sim.q_rad() - q0);
        assert!(sim.qd_rad_s().norm() < 1e-12);
    }

    #[test]
    fn free_arm_falls_without_torque() {
        let mut sim = sim_with(EnvironmentConfig::free_space());
        let z0 = sim.tip_m()[1];
        for _ in 0..100 {
            sim.step(&JointVec::<2>::zeros());
        }
        assert!(sim.tip_m()[1] < z0 - 1e-3);
    }

    #[test]
    fn pressing_arm_settles_on_surface_with_the_pressing_force() {
        // Gravity compensation plus J^T (0, -100 N) and some joint damping: the tip comes to
        // rest on the surface with f_z = -100 N, 0.1 mm deep.
        let mut sim = sim_with(EnvironmentConfig {
            damping_ns_per_m: 2e3,
            ..EnvironmentConfig::paper()
        });
        let f_d = TaskVec::<2>::new(0.0, -100.0);
        for _ in 0..3000 {
            let q = sim.q_rad();
            let tau = sim.arm().gravity_torques(&q) + sim.arm().jacobian(&q).transpose() * f_d
                - sim.qd_rad_s() * 200.0;
            sim.step(&tau);
        }
        let f = sim.contact_force_n();
        assert!((f[1] + 100.0).abs() < 0.5, "f = {f:?}");
        assert!(
            (sim.tip_m()[1] + 1e-4).abs() < 1e-5,
            "tip = {:?}",
            sim.tip_m()
        );
    }

    #[test]
    fn step_refuses_non_finite_state() {
        let mut sim = paper();
        sim.step(&JointVec::<2>::zeros());
        let (q, qd) = (sim.q_rad(), sim.qd_rad_s());
        sim.step(&JointVec::<2>::new(f64::NAN, 0.0));
        assert!(sim.diverged());
        assert_eq!((sim.q_rad(), sim.qd_rad_s()), (q, qd));
        assert_eq!(sim.applied_torque_nm(), JointVec::<2>::zeros());
        assert!(sim.contact_force_n().iter().all(|f| f.is_finite()));
        assert_eq!(sim.steps(), 2);
        sim.reset_to(&q, &qd);
        assert!(!sim.diverged());
        sim.reset_to(&JointVec::<2>::new(f64::INFINITY, 0.0), &qd);
        assert!(sim.diverged());
        assert_eq!(sim.q_rad(), q);
    }

    /// A torque delay of d is the delay-free plant fed the first torque d more times and
    /// every later one d steps late; a sensor delay of d publishes the reading of d calls ago.
    #[test]
    fn torque_and_sensor_delays_shift_by_whole_steps() {
        let torques: Vec<JointVec<2>> = (0..6)
            .map(|i| JointVec::<2>::new(300.0 + 10.0 * i as f64, 40.0 - 3.0 * i as f64))
            .collect();
        let mut late = Sim::new(&SimConfig {
            torque_delay_cycles: 2,
            sensor_delay_cycles: 3,
            ..SimConfig::paper()
        })
        .unwrap();
        let mut now = paper();
        // In contact, so the readings change from step to step.
        let q = q_at(&now, 2.1, -0.001);
        late.reset_to(&q, &JointVec::<2>::zeros());
        now.reset_to(&q, &JointVec::<2>::zeros());
        let shifted = [0, 0, 0, 1, 2, 3];
        let mut readings = Vec::new();
        for (i, tau) in torques.iter().enumerate() {
            readings.push((late.sensed_force_n(), now.sensed_force_n()));
            late.step(tau);
            now.step(&torques[shifted[i]]);
            assert_eq!(late.q_rad(), now.q_rad(), "step {i}");
            assert_eq!(late.applied_torque_nm(), torques[shifted[i]]);
        }
        // The readings of the delay-free plant differ from step to step (the test can fail).
        assert!(readings.windows(2).all(|w| w[0].1 != w[1].1));
        // Both plants pass through the same states (asserted above), so the late one
        // publishes its twin's readings three calls late, and its first reading until then.
        for (i, (got, _)) in readings.iter().enumerate() {
            let want = if i < 3 {
                readings[0].1
            } else {
                readings[i - 3].1
            };
            assert_eq!(*got, want, "reading {i}");
        }
    }

    /// A torque arriving 5 of 10 substeps into the period: the plant integrates the first
    /// half with the torque held before and the second with the new one, which is what a
    /// plant of half the period gives stepped once with each (an independent construction);
    /// the same as `torque_delay_s` = half a period; and not what the whole-period hold gives.
    #[test]
    fn a_torque_arriving_within_the_period_acts_from_its_substep() {
        let (tau0, tau1) = (
            JointVec::<2>::new(620.0, 140.0),
            JointVec::<2>::new(300.0, 40.0),
        );
        let start = |cfg: SimConfig| {
            let mut s = Sim::new(&cfg).unwrap();
            let q = q_at(&s, 2.1, -0.001);
            s.reset_to(&q, &JointVec::<2>::zeros());
            s
        };
        let mut arriving = start(SimConfig::paper());
        let mut halves = start(SimConfig {
            period_s: 0.5e-3,
            substeps: 5,
            ..SimConfig::paper()
        });
        let mut delayed = start(SimConfig {
            torque_delay_s: 0.5e-3,
            ..SimConfig::paper()
        });
        let mut whole = start(SimConfig::paper());
        arriving.step(&tau0);
        halves.step(&tau0);
        halves.step(&tau0);
        delayed.step(&tau0);
        whole.step(&tau0);
        arriving.step_arriving(&tau1, 5);
        halves.step(&tau0);
        halves.step(&tau1);
        delayed.step(&tau1);
        whole.step(&tau1);
        let d = (arriving.q_rad() - halves.q_rad()).norm()
            + (arriving.qd_rad_s() - halves.qd_rad_s()).norm();
        assert!(d < 1e-12, "arrival vs the two half periods: {d:e}");
        assert_eq!(arriving.q_rad(), delayed.q_rad());
        assert_eq!(arriving.qd_rad_s(), delayed.qd_rad_s());
        assert_eq!(arriving.applied_torque_nm(), tau1);
        let apart = (arriving.qd_rad_s() - whole.qd_rad_s()).norm();
        assert!(apart > 1e-4, "the whole-period hold differs: {apart:e}");
        // Arrival 0 is the zero-order hold bit for bit; past the period, the old torque acts
        // throughout.
        let mut a = start(SimConfig::paper());
        let mut b = start(SimConfig::paper());
        a.step(&tau0);
        b.step(&tau0);
        a.step_arriving(&tau1, 0);
        b.step(&tau1);
        assert_eq!((a.q_rad(), a.qd_rad_s()), (b.q_rad(), b.qd_rad_s()));
        let mut late = start(SimConfig::paper());
        let mut old = start(SimConfig::paper());
        late.step(&tau0);
        old.step(&tau0);
        late.step_arriving(&tau1, 99);
        old.step(&tau0);
        assert_eq!(
            (late.q_rad(), late.qd_rad_s()),
            (old.q_rad(), old.qd_rad_s())
        );
    }

    #[test]
    fn sensed_force_adds_bias_and_seeded_noise() {
        let cfg = SimConfig {
            sensor: SensorConfig {
                force_bias_n: [0.0, 2.0],
                force_noise_std_n: [0.0, 1.0],
                seed: 9,
                ..SensorConfig::default()
            },
            ..SimConfig::paper()
        };
        let mut a = Sim::new(&cfg).unwrap();
        let mut b = Sim::new(&cfg).unwrap();
        let q = q_at(&a, 2.1, -0.001);
        a.reset_to(&q, &JointVec::<2>::zeros());
        b.reset_to(&q, &JointVec::<2>::zeros());
        for _ in 0..10 {
            let (fa, fb) = (a.sensed_force_n(), b.sensed_force_n());
            assert_eq!(fa, fb);
            assert_eq!(fa[0], 0.0); // zero deviation is exactly noise-free
            assert!((fa[1] - (-998.0)).abs() < 6.0);
        }
        let mut ideal = paper();
        ideal.reset_to(&q, &JointVec::<2>::zeros());
        assert_eq!(ideal.sensed_force_n(), ideal.contact_force_n());
    }

    #[test]
    fn same_inputs_give_identical_trajectories() {
        let run = || {
            let mut sim = paper();
            let mut out = Vec::new();
            for k in 0..500 {
                let tau = JointVec::<2>::new(500.0 + (k as f64 * 0.01).sin(), 120.0);
                sim.step(&tau);
                out.push((sim.q_rad(), sim.qd_rad_s(), sim.contact_force_n()));
            }
            out
        };
        assert_eq!(run(), run());
    }
}
