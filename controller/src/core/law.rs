//! The control law (SPEC section 1, paper Eqs. 2-4): computed torque with high-order target
//! dynamics. A plain function of (configuration, filter state, measurement, setpoint) that
//! returns a torque and what it saw; it knows nothing of clocks or iceoryx2, never allocates
//! and never fails: problems are flags in the output.
//!
//! ```text
//! xc  = x_d - x,  fc = f_s - f_d
//! u   = J^-1 [ xdd_d + Kv xcd + Kp xc - (H * fc) - Jdot qd ]
//! tau = v_hat(q, qd) + M_hat(q) u + J^T f_s
//! ```
//! Sign convention: `f` is the force the tool exerts ON the environment. The true arm obeys
//! `M qdd + v = tau - J^T f`, so `+J^T f_s` cancels the measured reaction and leaves
//! `qdd = u` (the paper writes the opposite sign for both terms; the physics is the same).

use tdyn_analysis::SosFilter;
use tdyn_model::{JointVec, Manipulator, Mat, TaskVec, TwoLinkPlanar};

use super::task::Setpoint;
use super::types::{AxisArray, JointArray, MAX_AXES, MAX_JOINTS, WrenchSample};

/// What one cycle of a law computed, per joint and per task axis (fixed capacity).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawStep {
    /// Joint torque [N m].
    pub tau_nm: JointArray,
    /// Task-space position of the tool [m or rad].
    pub x: AxisArray,
    /// Sensed force per task axis [N or N m].
    pub f: AxisArray,
    /// Compensator output `H * fc` per axis.
    pub h_out: AxisArray,
    /// The Jacobian was near singular; the damped inverse was used.
    pub near_singular: bool,
    /// Tool position, world coordinates [m].
    pub tool_position_m: [f64; 3],
    /// Orientation error `log(R_d R^T)`, world axes [rad].
    pub rot_err_rad: [f64; 3],
}

/// A control law for some arm and task, as the core drives it: built once from the validated
/// configuration, then stepped every cycle. Implementations never allocate in `step` and
/// never fail: problems are flags in what they return.
pub trait Law: core::fmt::Debug + Send {
    /// Joints of the arm.
    fn dof(&self) -> usize;
    /// Task axes.
    fn axes(&self) -> usize;
    /// The sensed wrench (world axes) as force per task axis.
    fn task_force(&self, w: &WrenchSample) -> AxisArray;
    /// The tool's task-space position at `q`.
    fn task_position(&self, q_rad: &JointArray) -> AxisArray;
    /// The tool position in world coordinates at `q` [m].
    fn tool_position(&self, q_rad: &JointArray) -> [f64; 3];
    /// Gravity torques of the controller's model at `q` [N m] (the safe law's part).
    fn gravity_torques(&self, q_rad: &JointArray) -> JointArray;
    /// One cycle.
    fn step(
        &mut self,
        q_rad: &JointArray,
        qd_rad_s: &JointArray,
        w: &WrenchSample,
        sp: &Setpoint,
    ) -> LawStep;
    /// Forgets the compensator state (bumpless restart after safe mode).
    fn reset(&mut self);
    /// The force sensor's orientation at `q` (sensor axes to world axes), for a bias that
    /// turns with the sensor; identity when the law does not model it.
    fn sensor_rotation(&self, _q_rad: &JointArray) -> [[f64; 3]; 3] {
        super::sensing::IDENTITY
    }
    /// `J^T f`: the joint torques that hold a force `f` (world axes) at the tool, for a load
    /// the arm carries (the tool's weight); `None` when the law does not model it.
    fn load_torques(&self, _q_rad: &JointArray, _f_n: &[f64; 3]) -> Option<JointArray> {
        None
    }
}

/// The paper's law on its planar two-link arm: task axes `y, z` of the world (the arm moves
/// in the y-z plane), force from the wrench's `y, z` components.
#[derive(Debug, Clone)]
pub struct PlanarLaw {
    inner: TargetDynamicsLaw<TwoLinkPlanar, 2>,
}

impl PlanarLaw {
    /// The law on `model` with validated `cfg`.
    pub fn new(model: TwoLinkPlanar, cfg: LawConfig<2>) -> PlanarLaw {
        PlanarLaw {
            inner: TargetDynamicsLaw::new(model, cfg),
        }
    }

    fn q2(q: &JointArray) -> JointVec<2> {
        JointVec::<2>::new(q[0], q[1])
    }
}

fn joints2(v: &JointVec<2>) -> JointArray {
    let mut a = [0.0; MAX_JOINTS];
    a[0] = v[0];
    a[1] = v[1];
    a
}

fn axes2(v: &TaskVec<2>) -> AxisArray {
    let mut a = [0.0; MAX_AXES];
    a[0] = v[0];
    a[1] = v[1];
    a
}

impl Law for PlanarLaw {
    fn dof(&self) -> usize {
        2
    }
    fn axes(&self) -> usize {
        2
    }
    fn task_force(&self, w: &WrenchSample) -> AxisArray {
        let mut a = [0.0; MAX_AXES];
        a[0] = w.force_n[1];
        a[1] = w.force_n[2];
        a
    }
    fn task_position(&self, q_rad: &JointArray) -> AxisArray {
        axes2(&self.inner.model().forward_kinematics(&Self::q2(q_rad)))
    }
    fn tool_position(&self, q_rad: &JointArray) -> [f64; 3] {
        let x = self.inner.model().forward_kinematics(&Self::q2(q_rad));
        [0.0, x[0], x[1]]
    }
    fn gravity_torques(&self, q_rad: &JointArray) -> JointArray {
        joints2(&self.inner.model().gravity_torques(&Self::q2(q_rad)))
    }
    fn step(
        &mut self,
        q_rad: &JointArray,
        qd_rad_s: &JointArray,
        w: &WrenchSample,
        sp: &Setpoint,
    ) -> LawStep {
        let f = TaskVec::<2>::new(w.force_n[1], w.force_n[2]);
        let m = Measurement {
            q_rad: Self::q2(q_rad),
            qd_rad_s: Self::q2(qd_rad_s),
            f_n: f,
        };
        let out = self.inner.step(&m, sp);
        LawStep {
            tau_nm: joints2(&out.tau_nm),
            x: axes2(&out.x_m),
            f: axes2(&f),
            h_out: axes2(&out.h_out),
            near_singular: out.near_singular,
            tool_position_m: [0.0, out.x_m[0], out.x_m[1]],
            rot_err_rad: [0.0; 3],
        }
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
    fn sensor_rotation(&self, q_rad: &JointArray) -> [[f64; 3]; 3] {
        // The sensor sits at the tip of link 2: it turns with q1 + q2 about world x.
        super::sensing::rot_x(q_rad[0] + q_rad[1])
    }
    fn load_torques(&self, q_rad: &JointArray, f_n: &[f64; 3]) -> Option<JointArray> {
        let j = self.inner.model().jacobian(&Self::q2(q_rad));
        Some(joints2(
            &(j.transpose() * TaskVec::<2>::new(f_n[1], f_n[2])),
        ))
    }
}

/// Gains and compensators of the law, validated and discretized (built once at start-up).
#[derive(Debug, Clone)]
pub struct LawConfig<const N: usize> {
    /// `Kp` per task axis [1/s^2].
    pub kp: [f64; N],
    /// `Kv` per task axis [1/s].
    pub kv: [f64; N],
    /// Discretized compensator `H_i` per axis (initial state; the law keeps its own copy).
    pub h: [SosFilter; N],
    /// Smallest singular value of `J` [m/rad] below which the inverse is damped.
    pub sigma_min_m_per_rad: f64,
    /// Largest damping `lambda` of the damped least-squares inverse (reached at `det J = 0`).
    pub dls_lambda_max: f64,
}

/// What the law reads each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement<const N: usize> {
    /// Joint positions [rad].
    pub q_rad: JointVec<N>,
    /// Joint velocities [rad/s].
    pub qd_rad_s: JointVec<N>,
    /// Sensed force the tool exerts on the environment, task axes [N].
    pub f_n: TaskVec<N>,
}

/// What the law computed, with what it saw (for records and status).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput<const N: usize> {
    /// Joint torque [N m].
    pub tau_nm: JointVec<N>,
    /// Tip position `x = fk(q)` [m].
    pub x_m: TaskVec<N>,
    /// Tip velocity `J qd` [m/s].
    pub xd_m_s: TaskVec<N>,
    /// Force error `fc = f_s - f_d` [N].
    pub fc_n: TaskVec<N>,
    /// Compensator output `(H * fc)` [m/s^2].
    pub h_out: TaskVec<N>,
    /// Commanded joint acceleration `u` [rad/s^2].
    pub u_rad_s2: JointVec<N>,
    /// `J` was near singular and the damped inverse was used.
    pub near_singular: bool,
}

/// The law with its compensator state.
#[derive(Debug, Clone)]
pub struct TargetDynamicsLaw<M, const N: usize> {
    model: M,
    cfg: LawConfig<N>,
    h: [SosFilter; N],
}

impl<M: Manipulator<N>, const N: usize> TargetDynamicsLaw<M, N> {
    /// A law on `model` (the controller's estimate of the arm) with validated `cfg`.
    pub fn new(model: M, cfg: LawConfig<N>) -> Self {
        let h = cfg.h;
        TargetDynamicsLaw { model, cfg, h }
    }

    /// The model used as estimate.
    pub fn model(&self) -> &M {
        &self.model
    }

    /// Forgets the compensator state (bumpless restart after safe mode).
    pub fn reset(&mut self) {
        for f in &mut self.h {
            f.reset();
        }
    }

    /// One cycle of the law. Pure apart from the compensator state; never allocates.
    pub fn step(&mut self, m: &Measurement<N>, sp: &Setpoint) -> LawOutput<N> {
        let q = &m.q_rad;
        let qd = &m.qd_rad_s;
        let x = self.model.forward_kinematics(q);
        let jac = self.model.jacobian(q);
        let xd = jac * qd;
        let mut a = TaskVec::<N>::zeros();
        let mut fc = TaskVec::<N>::zeros();
        let mut h_out = TaskVec::<N>::zeros();
        let jdqd = self.model.jacobian_dot_qd(q, qd);
        for i in 0..N {
            let xc = sp.x_m[i] - x[i];
            let xcd = sp.xd_m_s[i] - xd[i];
            fc[i] = m.f_n[i] - sp.f_n[i];
            h_out[i] = match sp.h_override[i] {
                None => self.h[i].step(fc[i]),
                Some(v) => {
                    self.h[i].reset();
                    v
                }
            };
            a[i] = sp.xdd_m_s2[i] + self.cfg.kv[i] * xcd + self.cfg.kp[i] * xc - h_out[i] - jdqd[i];
        }
        let (u, near_singular) = solve_damped(
            &jac,
            &a,
            self.cfg.sigma_min_m_per_rad,
            self.cfg.dls_lambda_max,
        );
        let tau =
            self.model.bias_forces(q, qd) + self.model.mass_matrix(q) * u + jac.transpose() * m.f_n;
        LawOutput {
            tau_nm: tau,
            x_m: x,
            xd_m_s: xd,
            fc_n: fc,
            h_out,
            u_rad_s2: u,
            near_singular,
        }
    }
}

/// Solves `J u = a`. Near a singularity, where the estimate `1 / |J^-1|_F` of the smallest
/// singular value of `J` (within a factor sqrt(N) of it) falls below `sigma_min`, it uses the
/// damped least-squares inverse `J^T (J J^T + lambda^2 I)^-1` with a damping that grows
/// smoothly from 0 at `sigma_min` to `lambda_max` at a singular `J` (Nakamura's variable
/// damping): joint accelerations stay bounded at the price of a task-space error, and the
/// torque does not jump when the damping switches on. Returns whether it damped.
pub fn solve_damped<const N: usize>(
    jac: &Mat<N>,
    a: &TaskVec<N>,
    sigma_min: f64,
    lambda_max: f64,
) -> (JointVec<N>, bool) {
    let ratio = match jac.try_inverse() {
        Some(inv) => {
            let sigma = 1.0 / inv.norm();
            if sigma >= sigma_min && sigma.is_finite() {
                return (inv * a, false);
            }
            if sigma_min > 0.0 {
                (sigma / sigma_min).clamp(0.0, 1.0)
            } else {
                0.0
            }
        }
        None => 0.0,
    };
    let lambda2 = (lambda_max * lambda_max * (1.0 - ratio * ratio)).max(1e-12);
    let jjt = jac * jac.transpose() + Mat::<N>::identity() * lambda2;
    match jjt.try_inverse() {
        Some(inv) => (jac.transpose() * (inv * a), true),
        None => (JointVec::<N>::zeros(), true),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tdyn_model::TwoLinkParams;

    fn paper_law() -> TargetDynamicsLaw<TwoLinkPlanar, 2> {
        let model = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
        let hz = SosFilter::design(
            &[0.064, 2.56, 25.6],
            &[1.0, 160.0, 0.0],
            1e-3,
            Default::default(),
        )
        .unwrap();
        let cfg = LawConfig {
            kp: [400.0; 2],
            kv: [40.0; 2],
            h: [SosFilter::zero(), hz],
            sigma_min_m_per_rad: 0.05,
            dls_lambda_max: 0.05,
        };
        TargetDynamicsLaw::new(model, cfg)
    }

    fn setpoint(x: [f64; 2], f: [f64; 2]) -> Setpoint {
        let mut sp = Setpoint::zero();
        sp.x_m[..2].copy_from_slice(&x);
        sp.f_n[..2].copy_from_slice(&f);
        sp
    }

    /// With the true model, the computed torque makes the true arm's joint acceleration equal
    /// the commanded `u`, contact force included (SPEC section 1 sign convention).
    #[test]
    fn computed_torque_with_true_model_gives_qdd_equal_u() {
        let mut law = paper_law();
        let truth = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
        let q = JointVec::<2>::new(0.3, -0.9);
        let qd = JointVec::<2>::new(0.2, -0.4);
        let f = TaskVec::<2>::new(0.0, -87.0);
        let m = Measurement {
            q_rad: q,
            qd_rad_s: qd,
            f_n: f,
        };
        let out = law.step(&m, &setpoint([2.1, 0.01], [0.0, -100.0]));
        // True arm: M qdd + v = tau - J^T f.
        let rhs = out.tau_nm - truth.bias_forces(&q, &qd) - truth.jacobian(&q).transpose() * f;
        let qdd = truth.mass_matrix(&q).try_inverse().unwrap() * rhs;
        assert!(
            (qdd - out.u_rad_s2).norm() < 1e-9 * (1.0 + out.u_rad_s2.norm()),
            "{qdd} vs {}",
            out.u_rad_s2
        );
        assert!(!out.near_singular);
    }

    /// The tip acceleration J u + Jdot qd equals the target dynamics' right-hand side.
    #[test]
    fn task_acceleration_follows_the_target_dynamics() {
        let mut law = paper_law();
        let q = JointVec::<2>::new(0.25, -0.7);
        let qd = JointVec::<2>::new(-0.1, 0.3);
        let m = Measurement {
            q_rad: q,
            qd_rad_s: qd,
            f_n: TaskVec::<2>::zeros(),
        };
        let sp = setpoint([2.0, 0.0], [0.0, 0.0]);
        let out = law.step(&m, &sp);
        let model = law.model();
        let xdd = model.jacobian(&q) * out.u_rad_s2 + model.jacobian_dot_qd(&q, &qd);
        for i in 0..2 {
            let expect = 40.0 * (0.0 - out.xd_m_s[i]) + 400.0 * (sp.x_m[i] - out.x_m[i]);
            assert!(
                (xdd[i] - expect).abs() < 1e-8,
                "axis {i}: {} vs {expect}",
                xdd[i]
            );
        }
    }

    /// In contact, with a moving set-point, the tip acceleration is the paper's target
    /// dynamics with the compensated force error,
    /// `xdd = xdd_d + Kv (xd_d - xd) + Kp (x_d - x) - H fc` with `fc = f - f_d`, and H's output
    /// is the filter's own response to the errors it saw (a second copy of the filter is fed
    /// the same errors).
    #[test]
    fn task_acceleration_includes_the_compensated_force_error() {
        let mut law = paper_law();
        let mut h = law.cfg.h[1];
        let q = JointVec::<2>::new(0.25, -0.7);
        let qd = JointVec::<2>::new(-0.1, 0.3);
        let mut sp = setpoint([2.0, 0.01], [0.0, -100.0]);
        sp.xd_m_s[0] = 0.98;
        sp.xdd_m_s2[0] = 0.5;
        sp.xdd_m_s2[1] = -0.2;
        for (k, f_z) in [-60.0, -85.0, -97.0, -120.0].into_iter().enumerate() {
            let m = Measurement {
                q_rad: q,
                qd_rad_s: qd,
                f_n: TaskVec::<2>::new(0.0, f_z),
            };
            let out = law.step(&m, &sp);
            let h_z = h.step(f_z - sp.f_n[1]);
            assert!(h_z.abs() > 0.1, "step {k}: H acts ({h_z})");
            assert_eq!(out.fc_n[1], f_z - sp.f_n[1]);
            assert!((out.h_out[1] - h_z).abs() < 1e-12, "step {k}: H output");
            let model = law.model();
            let xdd = model.jacobian(&q) * out.u_rad_s2 + model.jacobian_dot_qd(&q, &qd);
            for i in 0..2 {
                let expect = sp.xdd_m_s2[i]
                    + 40.0 * (sp.xd_m_s[i] - out.xd_m_s[i])
                    + 400.0 * (sp.x_m[i] - out.x_m[i])
                    - out.h_out[i];
                assert!(
                    (xdd[i] - expect).abs() < 1e-8 * (1.0 + expect.abs()),
                    "step {k}, axis {i}: {} vs {expect}",
                    xdd[i]
                );
            }
        }
    }

    #[test]
    fn force_error_below_desired_push_drives_the_tip_down() {
        // No contact yet (f = 0) but f_d = -100 N: fc = +100 N, H integrates it, and the
        // commanded z acceleration goes negative (towards the surface).
        let mut law = paper_law();
        let model = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
        let q = model
            .inverse_kinematics([2.05, 0.0], tdyn_model::Elbow::Up)
            .unwrap();
        let m = Measurement {
            q_rad: q,
            qd_rad_s: JointVec::<2>::zeros(),
            f_n: TaskVec::<2>::zeros(),
        };
        let sp = setpoint([2.05, 0.0], [0.0, -100.0]);
        let mut last = 0.0;
        for _ in 0..10 {
            let out = law.step(&m, &sp);
            last = (model.jacobian(&q) * out.u_rad_s2)[1];
        }
        assert!(last < 0.0, "z acceleration {last}");
    }

    #[test]
    fn singular_jacobian_is_damped_and_flagged() {
        let mut law = paper_law();
        // Arm stretched out: q2 = 0 is singular for the two-link arm.
        let m = Measurement {
            q_rad: JointVec::<2>::new(0.1, 0.0),
            qd_rad_s: JointVec::<2>::zeros(),
            f_n: TaskVec::<2>::zeros(),
        };
        let out = law.step(&m, &setpoint([3.0, 1.0], [0.0, 0.0]));
        assert!(out.near_singular);
        assert!(out.tau_nm.iter().all(|t| t.is_finite()));
    }
}
