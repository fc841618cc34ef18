//! The paper's target dynamics on up to six Cartesian axes of any serial arm (SPEC sections 1
//! and 6): [`CartesianLaw`], a [`Law`] for a boxed [`Arm`] (a URDF arm, or the planar arm
//! through its `Arm` view), built from a plain [`CartesianLawConfig`] validated into
//! [`CartesianSettings`].
//!
//! ```text
//! a_i = xdd_d,i + Kv_i xcd_i + Kp_i xc_i - (H_i * fc_i) - (Jdot qd)_i     (task axes i)
//! u   = u_0 + J_m^# (a - J_m u_0),  J_m^# = M^-1 J_m^T (J_m M^-1 J_m^T)^-1
//!     = J_m^# a + N u_0,            N = I - J_m^# J_m  (dynamically consistent)
//! u_0 = Kp_n (q_rest - q) - Kv_n qd                                      (posture task)
//! tau = bias(q, qd) + M(q) u + J^T w                                     (full wrench)
//! ```
//!
//! Conventions:
//!
//! - **Axes** are `x, y, z, rx, ry, rz` of the task frame ([`CartesianAxis`]), in the order
//!   the config lists them: entry `i` of every per-axis array (set-point, `x`, `f`, `H * fc`)
//!   is the config's `i`-th axis. Axes not in the task are left to the null space.
//! - **Task frame** ([`TaskFrame`]): the world, or the tool frame *as it was at the task's
//!   start* (origin and orientation of the tool at `q_start`), held fixed for the whole task
//!   (a return from safe mode does not move it). A fixed frame is a constant rotation `R_T`
//!   applied to errors, velocities, Jacobian rows, `Jdot qd` and forces, so the target
//!   dynamics keep their meaning with no rotating-frame derivative terms.
//! - **Linear axes**: `x = R_T^T (p - o_T)`, the tool origin's coordinates in the task frame
//!   (`o_T` = 0 for the world frame, the tool's start position for the tool frame) [m].
//! - **Rotation axes**: the desired orientation is `R_d = Exp(R_T r_d) R_ref`, with `R_ref`
//!   the reference orientation ([`OrientationReference`]: roll-pitch-yaw in the world, or the
//!   tool's orientation at the start) and `r_d` the rotation channels of the set-point
//!   (`rx, ry, rz`, a rotation vector in task-frame axes [rad]; unselected ones are 0). The
//!   channels' rates and accelerations become the exact desired angular velocity and
//!   acceleration of that `R_d(t)`, `w_d = J_l(r_d) rd_d` and its derivative (`J_l` the left
//!   Jacobian of SO(3)), so a move of several rotation channels at once, and the resume blend,
//!   stay consistent. The reported `x` of a rotation axis is the component of
//!   `R_T^T log(R R_ref^T)`: the rotation vector of the tool relative to the reference, so
//!   `x = x_d` exactly when `R = R_d`. Keep the reference within pi of every orientation of
//!   the task: the rotation vector flips at pi (the law itself never sees the flip).
//! - **Orientation error**: `e_R = log(R_d R^T)` in world axes (proper log map via a
//!   quaternion, accurate near 0 and near pi), its task-frame components
//!   `R_T^T e_R` are `xc` of the rotation axes and `xcd = R_T^T (w_d - w)`.
//! - **Force**: the sensed wrench (world axes, force then moment about the tool origin, the
//!   wrench the tool exerts on the environment) in task axes; `fc = f_s - f_d`.
//! - **Near-singular**: `sigma`, the estimate `1 / |J_m^+|_F` of the smallest singular value
//!   of the task Jacobian (rotation rows count as 1 m per rad; within a factor sqrt(m) of the
//!   true value, and equal to [`super::law::solve_damped`]'s for a square `J`), below
//!   `sigma_min` damps the solve: `(J_m M^-1 J_m^T + lambda^2 s I)^-1` with `lambda^2 =
//!   lambda_max^2 (1 - (sigma / sigma_min)^2)` (zero at `sigma_min`, so the torque does not
//!   jump) and `s = tr(J_m M^-1 J_m^T) / tr(J_m J_m^T)` the arm's mean inverse inertia along
//!   the task, which makes `lambda` mean what it means for a plain damped least-squares
//!   inverse. The step is flagged.
//!
//! Fixed-size math only (8x8 mass matrix, 6x8 Jacobian, 6x6 task system; unselected task
//! rows are zero and get a 1 on the diagonal, so they decouple): nothing allocates after
//! construction and nothing fails.

use nalgebra::{Cholesky, Matrix3, Matrix6, Quaternion, SMatrix, Vector3, Vector6};
use tdyn_analysis::SosFilter;
use tdyn_model::{Arm, Jacobian, JointLimits, Joints, MAX_JOINTS};
use tdyn_scenario::KeyError;

use super::law::{Law, LawStep};
use super::task::Setpoint;
use super::types::{AxisArray, JointArray, MAX_AXES, WrenchSample};

/// One axis of the task frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CartesianAxis {
    /// Position along the task frame's x [m].
    X,
    /// Position along y [m].
    Y,
    /// Position along z [m].
    Z,
    /// Rotation about x [rad].
    Rx,
    /// Rotation about y [rad].
    Ry,
    /// Rotation about z [rad].
    Rz,
}

impl CartesianAxis {
    /// All six, in the canonical order (the rows of a twist or a wrench).
    pub const ALL: [CartesianAxis; 6] = [
        CartesianAxis::X,
        CartesianAxis::Y,
        CartesianAxis::Z,
        CartesianAxis::Rx,
        CartesianAxis::Ry,
        CartesianAxis::Rz,
    ];

    /// Row of the axis in a twist `[v; w]` or a wrench `[f; m]`.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The name used in scenario files (`x`, `y`, `z`, `rx`, `ry`, `rz`).
    pub fn name(self) -> &'static str {
        ["x", "y", "z", "rx", "ry", "rz"][self.index()]
    }

    /// The axis called `name`, if any.
    pub fn from_name(name: &str) -> Option<CartesianAxis> {
        CartesianAxis::ALL.into_iter().find(|a| a.name() == name)
    }

    /// Whether it is a rotation axis.
    pub fn is_rotation(self) -> bool {
        self.index() >= 3
    }
}

/// The frame the task's axes are written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TaskFrame {
    /// The world frame (z up).
    #[default]
    World,
    /// The tool frame as it was at the task's start, held fixed during the task.
    Tool,
}

/// The orientation the rotation axes' set-points are measured from.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum OrientationReference {
    /// The tool's orientation at the task's start (rotation set-points start at 0).
    #[default]
    ToolAtStart,
    /// A fixed orientation in the world: roll, pitch, yaw as in URDF,
    /// `Rz(yaw) Ry(pitch) Rx(roll)` [rad].
    Rpy([f64; 3]),
}

/// Target dynamics of one task axis: `(s^2 + Kv s + Kp) xc = H(s) fc`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisLawConfig {
    /// Which axis.
    pub axis: CartesianAxis,
    /// `Kp` [1/s^2].
    pub kp_per_s2: f64,
    /// `Kv` [1/s].
    pub kv_per_s: f64,
    /// Discretized compensator `H` (initial state; the law keeps its own copy). Its units
    /// are those of the axis: [m/(s^2 N)] on linear axes, [rad/(s^2 N m)] on rotation axes.
    pub h: SosFilter,
}

/// The posture task of the null space: `u_0 = Kp_n (q_rest - q) - Kv_n qd`, one value per
/// joint (the chain's order, base to tool).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NullSpaceConfig {
    /// Stiffness of each joint's posture task [1/s^2], >= 0.
    pub kp_per_s2: Vec<f64>,
    /// Damping of each joint's posture task [1/s], >= 0.
    pub kv_per_s: Vec<f64>,
    /// Rest posture [rad, or m for a prismatic joint], within the joint limits.
    pub q_rest_rad: Vec<f64>,
}

/// The law's configuration as plain data (the caller fills it from the scenario file).
#[derive(Debug, Clone, PartialEq)]
pub struct CartesianLawConfig {
    /// The task axes, in the order of the task's channels (1 to 6, each at most once, no more
    /// than the arm has joints).
    pub axes: Vec<AxisLawConfig>,
    /// The frame the axes are written in.
    pub frame: TaskFrame,
    /// What the rotation axes' set-points are measured from.
    pub orientation: OrientationReference,
    /// Posture task of the null space; `None`: none (`u_0 = 0`, self-motion is left alone).
    pub null_space: Option<NullSpaceConfig>,
    /// Smallest singular value of the task Jacobian [m/rad] below which the solve is damped
    /// (>= 0; rotation rows count 1 m per rad).
    pub sigma_min_m_per_rad: f64,
    /// Largest damping `lambda` (reached at a singular Jacobian) [m/rad], > 0.
    pub dls_lambda_max: f64,
}

/// [`CartesianLawConfig`] validated for one arm, in the fixed-size form the loop uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianSettings {
    dof: usize,
    axes: usize,
    axis: [CartesianAxis; MAX_AXES],
    kp: [f64; MAX_AXES],
    kv: [f64; MAX_AXES],
    h: [SosFilter; MAX_AXES],
    frame: TaskFrame,
    orientation: OrientationReference,
    null_kp: Joints,
    null_kv: Joints,
    q_rest: Joints,
    null_space: bool,
    sigma_min: f64,
    lambda_max: f64,
}

fn positive(key: &str, v: f64, max: f64, unit: &str) -> Result<f64, KeyError> {
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(v)
    } else {
        Err(KeyError::new(
            key,
            format!("must be > 0 and <= {max:e} {unit} (free motion must be stable), got {v}"),
        ))
    }
}

fn per_joint(
    key: &str,
    v: &[f64],
    dof: usize,
    names: &[String],
    check: impl Fn(usize, f64) -> Result<(), String>,
) -> Result<Joints, KeyError> {
    if v.len() != dof {
        return Err(KeyError::new(
            key,
            format!(
                "expected {dof} values, one per joint ({}), got {}",
                names.join(", "),
                v.len()
            ),
        ));
    }
    let mut out = Joints::zeros();
    for (i, x) in v.iter().enumerate() {
        check(i, *x).map_err(|p| KeyError::new(format!("{key}[{i}]"), p))?;
        out[i] = *x;
    }
    Ok(out)
}

impl CartesianSettings {
    /// Validates `cfg` for `arm`. Error keys are relative to the controller table and name
    /// what to change (`axes.rx.kp_per_s2`, `null_space.q_rest_rad[3]`, ...).
    pub fn new(cfg: &CartesianLawConfig, arm: &dyn Arm) -> Result<CartesianSettings, KeyError> {
        let dof = arm.dof();
        let m = cfg.axes.len();
        if m == 0 || m > MAX_AXES {
            return Err(KeyError::new(
                "axes",
                format!(
                    "give 1 to 6 task axes out of x, y, z, rx, ry, rz (got {m}); axes not in the task are left to the null space"
                ),
            ));
        }
        if m > dof {
            return Err(KeyError::new(
                "axes",
                format!(
                    "the task has {m} axes but the arm has only {dof} joints: drop task axes (at most one per joint)"
                ),
            ));
        }
        let mut axis = [CartesianAxis::X; MAX_AXES];
        let mut kp = [0.0; MAX_AXES];
        let mut kv = [0.0; MAX_AXES];
        let mut h = [SosFilter::zero(); MAX_AXES];
        for (i, a) in cfg.axes.iter().enumerate() {
            let key = format!("axes.{}", a.axis.name());
            if cfg.axes[..i].iter().any(|b| b.axis == a.axis) {
                return Err(KeyError::new(
                    key,
                    "is given twice: each task axis at most once",
                ));
            }
            axis[i] = a.axis;
            kp[i] = positive(&format!("{key}.kp_per_s2"), a.kp_per_s2, 1e12, "1/s^2")?;
            kv[i] = positive(&format!("{key}.kv_per_s"), a.kv_per_s, 1e9, "1/s")?;
            h[i] = a.h;
            h[i].reset();
        }
        let names = arm.joint_names();
        let limits: JointLimits = arm.limits();
        let (null_kp, null_kv, q_rest) = match &cfg.null_space {
            None => (Joints::zeros(), Joints::zeros(), Joints::zeros()),
            Some(ns) => {
                let gain = |unit: &'static str| {
                    move |_: usize, v: f64| {
                        if v.is_finite() && v >= 0.0 {
                            Ok(())
                        } else {
                            Err(format!("must be a finite gain >= 0 {unit}, got {v}"))
                        }
                    }
                };
                let kp = per_joint(
                    "null_space.kp_per_s2",
                    &ns.kp_per_s2,
                    dof,
                    names,
                    gain("1/s^2"),
                )?;
                let kv = per_joint("null_space.kv_per_s", &ns.kv_per_s, dof, names, gain("1/s"))?;
                let rest = per_joint(
                    "null_space.q_rest_rad",
                    &ns.q_rest_rad,
                    dof,
                    names,
                    |i, v| {
                        let (lo, hi) = (limits.lower[i], limits.upper[i]);
                        if !v.is_finite() {
                            Err(format!("must be a finite position, got {v}"))
                        } else if v < lo || v > hi {
                            Err(format!(
                                "{v} is outside joint {}'s limits [{lo}, {hi}]: give a rest posture the arm can reach",
                                names.get(i).map_or("?", |s| s.as_str())
                            ))
                        } else {
                            Ok(())
                        }
                    },
                )?;
                (kp, kv, rest)
            }
        };
        if !(cfg.sigma_min_m_per_rad.is_finite() && (0.0..=1e3).contains(&cfg.sigma_min_m_per_rad))
        {
            return Err(KeyError::new(
                "inverse.sigma_min_m_per_rad",
                format!(
                    "must be within 0 and 1000 m/rad (0.05 is typical), got {}",
                    cfg.sigma_min_m_per_rad
                ),
            ));
        }
        if !(cfg.dls_lambda_max.is_finite()
            && cfg.dls_lambda_max >= 1e-9
            && cfg.dls_lambda_max <= 1e3)
        {
            return Err(KeyError::new(
                "inverse.dls_lambda_max",
                format!(
                    "must be within 1e-9 and 1000 m/rad (0.05 is typical), got {}",
                    cfg.dls_lambda_max
                ),
            ));
        }
        if let OrientationReference::Rpy(rpy) = cfg.orientation
            && !rpy.iter().all(|v| v.is_finite())
        {
            return Err(KeyError::new(
                "orientation.reference_rpy_rad",
                format!("must be three finite angles [rad], got {rpy:?}"),
            ));
        }
        Ok(CartesianSettings {
            dof,
            axes: m,
            axis,
            kp,
            kv,
            h,
            frame: cfg.frame,
            orientation: cfg.orientation,
            null_kp,
            null_kv,
            q_rest,
            null_space: cfg.null_space.is_some(),
            sigma_min: cfg.sigma_min_m_per_rad,
            lambda_max: cfg.dls_lambda_max,
        })
    }

    /// Joints of the arm it was validated for.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// Number of task axes.
    pub fn axes(&self) -> usize {
        self.axes
    }

    /// The task axes in channel order.
    pub fn axis_list(&self) -> &[CartesianAxis] {
        &self.axis[..self.axes]
    }

    /// The task axes' names in channel order (for `Task::new`).
    pub fn axis_names(&self) -> Vec<&'static str> {
        self.axis_list().iter().map(|a| a.name()).collect()
    }

    /// Whether a posture task runs in the null space.
    pub fn has_null_space(&self) -> bool {
        self.null_space
    }

    /// The rest posture (zero without a posture task).
    pub fn q_rest_rad(&self) -> &Joints {
        &self.q_rest
    }
}

/// The target dynamics on the Cartesian axes of a boxed arm, with its compensator state and
/// the task frame fixed at the start.
#[derive(Debug)]
pub struct CartesianLaw {
    arm: Box<dyn Arm>,
    s: CartesianSettings,
    h: [SosFilter; MAX_AXES],
    /// `world_from_task`.
    frame_rot: Matrix3<f64>,
    /// Task frame origin, world coordinates [m].
    frame_origin: Vector3<f64>,
    /// `world_from_ref` as a unit quaternion.
    reference: Quaternion<f64>,
}

/// What one step saw and commanded, beyond [`LawStep`] (for tests and diagnostics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianDetail {
    /// Commanded joint acceleration `u` [rad/s^2].
    pub u: Joints,
    /// Commanded task acceleration `a`, per task axis (channel order) [m/s^2 or rad/s^2].
    pub a: AxisArray,
    /// Desired angular velocity `w_d`, world axes [rad/s].
    pub omega_d: Vector3<f64>,
    /// Desired angular acceleration, world axes [rad/s^2].
    pub alpha_d: Vector3<f64>,
}

fn to_joints(q: &JointArray) -> Joints {
    Joints::from_column_slice(q)
}

fn to_array(v: &Joints) -> JointArray {
    let mut a = [0.0; MAX_JOINTS];
    a.copy_from_slice(v.as_slice());
    a
}

impl CartesianLaw {
    /// The law on `arm` (the controller's estimate) with validated `settings`; the task frame
    /// and the reference orientation are taken at `q_start_rad` (the first measured state)
    /// where the config asks for the tool's. Give it the plant's first state once it has been
    /// checked (a non-finite `q_start_rad` would poison the frame for the whole task).
    /// Start-up only.
    ///
    /// # Panics
    /// If `settings` were validated for an arm with another number of joints (a caller bug).
    pub fn new(arm: Box<dyn Arm>, settings: CartesianSettings, q_start_rad: &JointArray) -> Self {
        assert_eq!(
            arm.dof(),
            settings.dof,
            "CartesianSettings were validated for another arm"
        );
        let start = arm.tool_pose(&to_joints(q_start_rad));
        let (frame_rot, frame_origin) = match settings.frame {
            TaskFrame::World => (Matrix3::identity(), Vector3::zeros()),
            TaskFrame::Tool => (start.rotation, start.position_m),
        };
        let reference = match settings.orientation {
            OrientationReference::ToolAtStart => quat_from_matrix(&start.rotation),
            OrientationReference::Rpy(rpy) => quat_from_matrix(&rpy_matrix(rpy)),
        };
        CartesianLaw {
            arm,
            h: settings.h,
            s: settings,
            frame_rot,
            frame_origin,
            reference,
        }
    }

    /// The arm model used as estimate.
    pub fn arm(&self) -> &dyn Arm {
        self.arm.as_ref()
    }

    /// The validated settings.
    pub fn settings(&self) -> &CartesianSettings {
        &self.s
    }

    /// `world_from_task`: the task frame's axes in world coordinates.
    pub fn task_frame_rotation(&self) -> Matrix3<f64> {
        self.frame_rot
    }

    /// The task frame's origin in world coordinates [m].
    pub fn task_frame_origin_m(&self) -> Vector3<f64> {
        self.frame_origin
    }

    /// `world_from_ref`: the reference orientation of the rotation axes.
    pub fn reference_rotation(&self) -> Matrix3<f64> {
        quat_to_matrix(&self.reference)
    }

    /// Distance of the posture from the rest posture, `|q - q_rest|` over the arm's joints
    /// [rad] (0 without a posture task): how far the null space has drifted.
    pub fn posture_error_rad(&self, q_rad: &JointArray) -> f64 {
        if !self.s.null_space {
            return 0.0;
        }
        (0..self.s.dof)
            .map(|i| (q_rad[i] - self.s.q_rest[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// The world wrench `[f; m]` in task axes.
    fn wrench_in_task(&self, w: &WrenchSample) -> Vector6<f64> {
        let rt = self.frame_rot.transpose();
        let f = rt * Vector3::from(w.force_n);
        let m = rt * Vector3::from(w.moment_nm);
        Vector6::new(f[0], f[1], f[2], m[0], m[1], m[2])
    }

    /// Task-space position per task axis of a tool pose.
    fn pose_in_task(&self, p: &Vector3<f64>, r: &Matrix3<f64>) -> AxisArray {
        let rt = self.frame_rot.transpose();
        let lin = rt * (p - self.frame_origin);
        let rot = rt * quat_log(&quat_mul(&quat_from_matrix(r), &quat_conj(&self.reference)));
        let mut x = [0.0; MAX_AXES];
        for (i, a) in self.s.axis_list().iter().enumerate() {
            let k = a.index();
            x[i] = if k < 3 { lin[k] } else { rot[k - 3] };
        }
        x
    }

    /// One cycle, with the commanded accelerations (what [`Law::step`] runs).
    pub fn step_detailed(
        &mut self,
        q_rad: &JointArray,
        qd_rad_s: &JointArray,
        w: &WrenchSample,
        sp: &Setpoint,
    ) -> (LawStep, CartesianDetail) {
        let s = &self.s;
        let m = s.axes;
        let q = to_joints(q_rad);
        let qd = to_joints(qd_rad_s);
        let t = self.arm.terms(&q, &qd);
        let rt = self.frame_rot.transpose();
        let p = t.tool.position_m;
        let twist = t.jacobian * qd;
        let v = twist.fixed_rows::<3>(0).into_owned();
        let omega = twist.fixed_rows::<3>(3).into_owned();
        let jdqd_lin = t.jdot_qd.fixed_rows::<3>(0).into_owned();
        let jdqd_ang = t.jdot_qd.fixed_rows::<3>(3).into_owned();
        // Task-frame views of the tool's motion (R_T is constant, so no frame-rate terms).
        let pos_t = rt * (p - self.frame_origin);
        let vel_t = rt * v;
        let omega_t = rt * omega;
        let jdqd_t_lin = rt * jdqd_lin;
        let jdqd_t_ang = rt * jdqd_ang;
        let f_t = self.wrench_in_task(w);

        // Desired orientation from the rotation channels (task axes; unselected ones are 0).
        let mut r_d = Vector3::zeros();
        let mut rd_d = Vector3::zeros();
        let mut rdd_d = Vector3::zeros();
        for (i, a) in s.axis_list().iter().enumerate() {
            let k = a.index();
            if k >= 3 {
                r_d[k - 3] = sp.x_m[i];
                rd_d[k - 3] = sp.xd_m_s[i];
                rdd_d[k - 3] = sp.xdd_m_s2[i];
            }
        }
        let (omega_d_t, alpha_d_t) = exp_rates(&r_d, &rd_d, &rdd_d);
        let q_tool = quat_from_matrix(&t.tool.rotation);
        let q_d = quat_mul(&quat_exp(&(self.frame_rot * r_d)), &self.reference);
        let e_world = quat_log(&quat_mul(&q_d, &quat_conj(&q_tool)));
        let e_t = rt * e_world;
        let x_rot = rt * quat_log(&quat_mul(&q_tool, &quat_conj(&self.reference)));

        // Per task axis: the target dynamics' acceleration and the Jacobian row.
        let mut jp = SMatrix::<f64, 6, MAX_JOINTS>::zeros();
        let mut a_p = Vector6::<f64>::zeros();
        let mut x = [0.0; MAX_AXES];
        let mut f = [0.0; MAX_AXES];
        let mut h_out = [0.0; MAX_AXES];
        for i in 0..m {
            let k = s.axis[i].index();
            let (xc, xcd, xdd_d, jdqd_k) = if k < 3 {
                x[i] = pos_t[k];
                (
                    sp.x_m[i] - pos_t[k],
                    sp.xd_m_s[i] - vel_t[k],
                    sp.xdd_m_s2[i],
                    jdqd_t_lin[k],
                )
            } else {
                let r = k - 3;
                x[i] = x_rot[r];
                (
                    e_t[r],
                    omega_d_t[r] - omega_t[r],
                    alpha_d_t[r],
                    jdqd_t_ang[r],
                )
            };
            f[i] = f_t[k];
            let fc = f[i] - sp.f_n[i];
            h_out[i] = match sp.h_override[i] {
                None => self.h[i].step(fc),
                Some(v) => {
                    self.h[i].reset();
                    v
                }
            };
            a_p[i] = xdd_d + s.kv[i] * xcd + s.kp[i] * xc - h_out[i] - jdqd_k;
            // Row k of blockdiag(R_T^T, R_T^T) J: column k of R_T against the rows of J.
            let base = if k < 3 { 0 } else { 3 };
            let c = k - base;
            for j in 0..s.dof {
                jp[(i, j)] = self.frame_rot[(0, c)] * t.jacobian[(base, j)]
                    + self.frame_rot[(1, c)] * t.jacobian[(base + 1, j)]
                    + self.frame_rot[(2, c)] * t.jacobian[(base + 2, j)];
            }
        }

        // Posture task and the dynamically consistent solve:
        // u = u_0 + M^-1 J^T (J M^-1 J^T)^-1 (a - J u_0)  =  J^# a + N u_0.
        let u0 = if s.null_space {
            s.null_kp.component_mul(&(s.q_rest - q)) - s.null_kv.component_mul(&qd)
        } else {
            Joints::zeros()
        };
        let resid = a_p - jp * u0;
        let (y, minv_jt, near_singular) = self.task_solve(&t.mass, &jp, &resid);
        let u = u0 + minv_jt * y;
        let tau = t.bias + t.mass * u + jacobian_t_wrench(&t.jacobian, w);

        let step = LawStep {
            tau_nm: to_array(&tau),
            x,
            f,
            h_out,
            near_singular,
            tool_position_m: [p[0], p[1], p[2]],
            rot_err_rad: [e_world[0], e_world[1], e_world[2]],
        };
        let detail = CartesianDetail {
            u,
            a: {
                let mut a = [0.0; MAX_AXES];
                a[..m].copy_from_slice(&a_p.as_slice()[..m]);
                a
            },
            omega_d: self.frame_rot * omega_d_t,
            alpha_d: self.frame_rot * alpha_d_t,
        };
        (step, detail)
    }

    /// Solves `(J M^-1 J^T + damping) y = r` for the `m` task rows of `jp` (rows beyond are
    /// zero and get an identity diagonal). Returns `y`, `M^-1 J^T` and whether it damped.
    fn task_solve(
        &self,
        mass: &tdyn_model::JointMatrix,
        jp: &SMatrix<f64, 6, MAX_JOINTS>,
        r: &Vector6<f64>,
    ) -> (Vector6<f64>, SMatrix<f64, MAX_JOINTS, 6>, bool) {
        let m = self.s.axes;
        let unused = Matrix6::from_fn(|i, j| if i == j && i >= m { 1.0 } else { 0.0 });
        let Some(chol_m) = Cholesky::new(*mass) else {
            // A mass matrix that is not positive definite (non-finite state): no task term.
            return (Vector6::zeros(), SMatrix::zeros(), true);
        };
        let minv_jt = chol_m.solve(&jp.transpose());
        let mut lambda_inv = jp * minv_jt + unused;
        // Smallest singular value estimate of the kinematic task Jacobian: 1 / |J^+|_F, with
        // |J^+|_F^2 = tr((J J^T)^-1) over the task rows (the unused block is the identity).
        let jjt = jp * jp.transpose() + unused;
        let sigma = Cholesky::new(jjt)
            .and_then(|c| c.l().solve_lower_triangular(&Matrix6::identity()))
            .map(|linv| {
                let tr = linv.norm_squared() - (MAX_AXES - m) as f64;
                if tr > 0.0 { 1.0 / tr.sqrt() } else { 0.0 }
            })
            .unwrap_or(0.0);
        let (sigma_min, lambda_max) = (self.s.sigma_min, self.s.lambda_max);
        let damped = !(sigma >= sigma_min && sigma.is_finite() && sigma > 0.0);
        if damped {
            let ratio = if sigma_min > 0.0 && sigma.is_finite() {
                (sigma / sigma_min).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let tr_jjt = (0..m).map(|i| jjt[(i, i)]).sum::<f64>();
            let tr_lam = (0..m).map(|i| lambda_inv[(i, i)]).sum::<f64>();
            let scale = if tr_jjt > 1e-300 && (tr_lam / tr_jjt).is_finite() {
                tr_lam / tr_jjt
            } else {
                1.0
            };
            let lambda2 = (lambda_max * lambda_max * (1.0 - ratio * ratio)).max(1e-12) * scale;
            for i in 0..m {
                lambda_inv[(i, i)] += lambda2;
            }
        }
        match Cholesky::new(lambda_inv) {
            Some(c) => (c.solve(r), minv_jt, damped),
            None => (Vector6::zeros(), minv_jt, true),
        }
    }
}

/// `J^T w` with `w` the world wrench `[f; m]`.
fn jacobian_t_wrench(j: &Jacobian, w: &WrenchSample) -> Joints {
    let wr = Vector6::new(
        w.force_n[0],
        w.force_n[1],
        w.force_n[2],
        w.moment_nm[0],
        w.moment_nm[1],
        w.moment_nm[2],
    );
    j.transpose() * wr
}

impl Law for CartesianLaw {
    fn dof(&self) -> usize {
        self.s.dof
    }
    fn axes(&self) -> usize {
        self.s.axes
    }
    fn task_force(&self, w: &WrenchSample) -> AxisArray {
        let f_t = self.wrench_in_task(w);
        let mut f = [0.0; MAX_AXES];
        for (i, a) in self.s.axis_list().iter().enumerate() {
            f[i] = f_t[a.index()];
        }
        f
    }
    fn task_position(&self, q_rad: &JointArray) -> AxisArray {
        let pose = self.arm.tool_pose(&to_joints(q_rad));
        self.pose_in_task(&pose.position_m, &pose.rotation)
    }
    fn tool_position(&self, q_rad: &JointArray) -> [f64; 3] {
        let p = self.arm.tool_pose(&to_joints(q_rad)).position_m;
        [p[0], p[1], p[2]]
    }
    fn gravity_torques(&self, q_rad: &JointArray) -> JointArray {
        to_array(&self.arm.gravity_torques(&to_joints(q_rad)))
    }
    fn step(
        &mut self,
        q_rad: &JointArray,
        qd_rad_s: &JointArray,
        w: &WrenchSample,
        sp: &Setpoint,
    ) -> LawStep {
        self.step_detailed(q_rad, qd_rad_s, w, sp).0
    }
    fn reset(&mut self) {
        for f in &mut self.h {
            f.reset();
        }
    }
}

// ---------------------------------------------------------------------------------------
// Rotations. Quaternions are nalgebra's `Quaternion` (w, i, j, k), kept unit by
// construction; products compose like the rotation matrices they stand for.

/// URDF roll-pitch-yaw: `Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn rpy_matrix(rpy: [f64; 3]) -> Matrix3<f64> {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// The rotation vector `log(R)` (axis times angle, angle in [0, pi]) of a rotation matrix,
/// accurate near 0 and near pi (through the quaternion of Shepperd's method).
pub fn rotation_log(r: &Matrix3<f64>) -> Vector3<f64> {
    quat_log(&quat_from_matrix(r))
}

/// The rotation matrix `Exp(w)` of a rotation vector.
pub fn rotation_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    quat_to_matrix(&quat_exp(w))
}

/// Unit quaternion of a rotation matrix (Shepperd: the branch of the largest of `w, x, y, z`,
/// so no division by a small number; normalized, so a slightly non-orthogonal `R` is fine).
fn quat_from_matrix(m: &Matrix3<f64>) -> Quaternion<f64> {
    let tr = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
    let q = if tr > 0.0 {
        let s = 2.0 * (tr + 1.0).sqrt();
        Quaternion::new(
            0.25 * s,
            (m[(2, 1)] - m[(1, 2)]) / s,
            (m[(0, 2)] - m[(2, 0)]) / s,
            (m[(1, 0)] - m[(0, 1)]) / s,
        )
    } else if m[(0, 0)] > m[(1, 1)] && m[(0, 0)] > m[(2, 2)] {
        let s = 2.0 * (1.0 + m[(0, 0)] - m[(1, 1)] - m[(2, 2)]).sqrt();
        Quaternion::new(
            (m[(2, 1)] - m[(1, 2)]) / s,
            0.25 * s,
            (m[(0, 1)] + m[(1, 0)]) / s,
            (m[(0, 2)] + m[(2, 0)]) / s,
        )
    } else if m[(1, 1)] > m[(2, 2)] {
        let s = 2.0 * (1.0 + m[(1, 1)] - m[(0, 0)] - m[(2, 2)]).sqrt();
        Quaternion::new(
            (m[(0, 2)] - m[(2, 0)]) / s,
            (m[(0, 1)] + m[(1, 0)]) / s,
            0.25 * s,
            (m[(1, 2)] + m[(2, 1)]) / s,
        )
    } else {
        let s = 2.0 * (1.0 + m[(2, 2)] - m[(0, 0)] - m[(1, 1)]).sqrt();
        Quaternion::new(
            (m[(1, 0)] - m[(0, 1)]) / s,
            (m[(0, 2)] + m[(2, 0)]) / s,
            (m[(1, 2)] + m[(2, 1)]) / s,
            0.25 * s,
        )
    };
    let n = q.norm();
    if n > 0.0 {
        q / n
    } else {
        Quaternion::identity()
    }
}

fn quat_to_matrix(q: &Quaternion<f64>) -> Matrix3<f64> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

fn quat_mul(a: &Quaternion<f64>, b: &Quaternion<f64>) -> Quaternion<f64> {
    a * b
}

fn quat_conj(q: &Quaternion<f64>) -> Quaternion<f64> {
    q.conjugate()
}

/// Rotation vector of a unit quaternion: `2 atan2(|v|, w) v / |v|` on the hemisphere `w >= 0`
/// (angle in [0, pi]). `atan2` keeps full relative precision for small `|v|` (no `acos`).
fn quat_log(q: &Quaternion<f64>) -> Vector3<f64> {
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    if s > 0.0 {
        v * (2.0 * s.atan2(w) / s)
    } else {
        v * 2.0
    }
}

/// Unit quaternion `Exp(w)` of a rotation vector.
fn quat_exp(w: &Vector3<f64>) -> Quaternion<f64> {
    let th = w.norm();
    let half = 0.5 * th;
    // sin(th/2)/th, with its series below 1e-4 rad (next term th^4/3840: below 1e-19).
    let k = if th < 1e-4 {
        0.5 - th * th / 48.0
    } else {
        half.sin() / th
    };
    Quaternion::from_parts(half.cos(), w * k)
}

/// The angular velocity and acceleration of `R(t) = Exp(r(t))` (spatial, in the axes `r` is
/// written in) from `r, rd, rdd`: `w = J_l(r) rd`, `wd = J_l(r) rdd + (d/dt J_l(r)) rd`, with
/// the left Jacobian `J_l(r) = I + a [r]x + b [r]x^2`, `a = (1 - cos t)/t^2`,
/// `b = (t - sin t)/t^3`, `t = |r|` (series below 0.1 rad, where the closed forms cancel).
fn exp_rates(
    r: &Vector3<f64>,
    rd: &Vector3<f64>,
    rdd: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let t2 = r.norm_squared();
    let t = t2.sqrt();
    // a, b and (da/dt)/t, (db/dt)/t.
    let (a, b, da_t, db_t) = if t < 0.1 {
        let t4 = t2 * t2;
        let t6 = t4 * t2;
        (
            0.5 - t2 / 24.0 + t4 / 720.0 - t6 / 40320.0,
            1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0 - t6 / 362_880.0,
            -1.0 / 12.0 + t2 / 180.0 - t4 / 6720.0 + t6 / 453_600.0,
            -1.0 / 60.0 + t2 / 1260.0 - t4 / 60480.0 + t6 / 4_989_600.0,
        )
    } else {
        let (sn, cs) = t.sin_cos();
        let t3 = t2 * t;
        let t4 = t2 * t2;
        (
            (1.0 - cs) / t2,
            (t - sn) / t3,
            (t * sn - 2.0 * (1.0 - cs)) / t4,
            (t * (1.0 - cs) - 3.0 * (t - sn)) / (t4 * t),
        )
    };
    let r_x_rd = r.cross(rd);
    let r_x_r_x_rd = r.cross(&r_x_rd);
    let omega = rd + r_x_rd * a + r_x_r_x_rd * b;
    let r_x_rdd = r.cross(rdd);
    let r_dot_rd = r.dot(rd);
    let alpha = rdd
        + r_x_rdd * a
        + r.cross(&r_x_rdd) * b
        + r_x_rd * (da_t * r_dot_rd)
        + r_x_r_x_rd * (db_t * r_dot_rd)
        + rd.cross(&r_x_rd) * b;
    (omega, alpha)
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use nalgebra::{DMatrix, Rotation3};
    use tdyn_analysis::Discretization;
    use tdyn_model::{ToolPose, TwoLinkParams, TwoLinkPlanar, UrdfArm, UrdfArmConfig};

    use super::*;
    use crate::core::law::{LawConfig, PlanarLaw};

    fn load(urdf: &str, base: &str, tool: &str) -> UrdfArm {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        UrdfArm::load(&UrdfArmConfig::new(urdf, base, tool), &repo).unwrap()
    }
    fn panda() -> UrdfArm {
        load("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp")
    }
    fn ur5() -> UrdfArm {
        load("models/ur5/ur5_robot.urdf", "base_link", "tool0")
    }

    const PANDA_REST: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

    /// Deterministic pseudo-random numbers in [-1, 1) (an LCG: the same on every machine).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    /// A state within 0.6 rad of `around` (a working posture, away from the singular
    /// stretched and folded poses), clamped to the joint limits.
    fn random_state(arm: &dyn Arm, around: &JointArray, rng: &mut Lcg) -> (JointArray, JointArray) {
        let lim = arm.limits();
        let mut q = [0.0; MAX_JOINTS];
        let mut qd = [0.0; MAX_JOINTS];
        for i in 0..arm.dof() {
            q[i] = (around[i] + 0.6 * rng.next()).clamp(lim.lower[i], lim.upper[i]);
            qd[i] = 1.5 * rng.next();
        }
        (q, qd)
    }

    fn h_eq19() -> SosFilter {
        SosFilter::design(
            &[0.064, 2.56, 25.6],
            &[1.0, 160.0, 0.0],
            1e-3,
            Discretization::Tustin,
        )
        .unwrap()
    }

    fn axis(axis: CartesianAxis, kp: f64, kv: f64, h: SosFilter) -> AxisLawConfig {
        AxisLawConfig {
            axis,
            kp_per_s2: kp,
            kv_per_s: kv,
            h,
        }
    }

    /// Six axes, each with its own gains; force tracking (Eq. 19's H, scaled) on z and rz.
    fn six_axes() -> Vec<AxisLawConfig> {
        use CartesianAxis::*;
        vec![
            axis(X, 400.0, 40.0, SosFilter::zero()),
            axis(Y, 300.0, 35.0, SosFilter::zero()),
            axis(Z, 400.0, 40.0, h_eq19()),
            axis(Rx, 200.0, 28.0, SosFilter::zero()),
            axis(Ry, 250.0, 30.0, SosFilter::zero()),
            axis(Rz, 150.0, 25.0, h_eq19()),
        ]
    }

    /// z force tracking, x and y position (a polishing task).
    fn three_axes() -> Vec<AxisLawConfig> {
        use CartesianAxis::*;
        vec![
            axis(Z, 400.0, 40.0, h_eq19()),
            axis(X, 400.0, 40.0, SosFilter::zero()),
            axis(Y, 300.0, 35.0, SosFilter::zero()),
        ]
    }

    fn config(axes: Vec<AxisLawConfig>, frame: TaskFrame) -> CartesianLawConfig {
        CartesianLawConfig {
            axes,
            frame,
            orientation: OrientationReference::ToolAtStart,
            null_space: None,
            sigma_min_m_per_rad: 0.05,
            dls_lambda_max: 0.05,
        }
    }

    fn with_posture(mut cfg: CartesianLawConfig, rest: &[f64]) -> CartesianLawConfig {
        let n = rest.len();
        cfg.null_space = Some(NullSpaceConfig {
            kp_per_s2: vec![25.0; n],
            kv_per_s: vec![10.0; n],
            q_rest_rad: rest.to_vec(),
        });
        cfg
    }

    fn build(arm: UrdfArm, cfg: &CartesianLawConfig, q0: &JointArray) -> CartesianLaw {
        let s = CartesianSettings::new(cfg, &arm).unwrap();
        CartesianLaw::new(Box::new(arm), s, q0)
    }

    fn joints(v: &[f64]) -> JointArray {
        let mut a = [0.0; MAX_JOINTS];
        a[..v.len()].copy_from_slice(v);
        a
    }

    fn setpoint(rng: &mut Lcg, m: usize, x0: &AxisArray) -> Setpoint {
        let mut sp = Setpoint::zero();
        for (i, x) in x0.iter().enumerate().take(m) {
            sp.x_m[i] = x + 0.05 * rng.next();
            sp.xd_m_s[i] = 0.3 * rng.next();
            sp.xdd_m_s2[i] = 2.0 * rng.next();
            sp.f_n[i] = 20.0 * rng.next();
        }
        sp
    }

    fn wrench(rng: &mut Lcg) -> WrenchSample {
        let mut w = WrenchSample::zero();
        for k in 0..3 {
            w.force_n[k] = 30.0 * rng.next();
            w.moment_nm[k] = 3.0 * rng.next();
        }
        w
    }

    /// The true arm's joint acceleration under `tau` and the contact wrench `w`:
    /// `M qdd + bias = tau - J^T w` (SPEC section 6).
    fn plant_qdd(
        arm: &dyn Arm,
        q: &JointArray,
        qd: &JointArray,
        tau: &JointArray,
        w: &WrenchSample,
    ) -> Joints {
        let t = arm.terms(&to_joints(q), &to_joints(qd));
        let rhs = to_joints(tau) - t.bias - jacobian_t_wrench(&t.jacobian, w);
        t.mass.cholesky().unwrap().solve(&rhs)
    }

    /// Checks, for `steps` random states, that with the true model the tool's acceleration on
    /// every task axis (task frame) is the right-hand side of its target dynamics, computed
    /// here from the definitions: nalgebra's own rotation log, the force in task axes, and a
    /// copy of each H fed the same force error.
    fn check_target_dynamics(
        make_arm: fn() -> UrdfArm,
        cfg: &CartesianLawConfig,
        q_start: &JointArray,
        seed: u64,
    ) {
        let truth = make_arm();
        let mut law = build(make_arm(), cfg, q_start);
        let s = *law.settings();
        let mut h_copy = s.h;
        let rt = law.task_frame_rotation();
        let origin = law.task_frame_origin_m();
        let r_ref = law.reference_rotation();
        let x0 = law.task_position(q_start);
        let mut rng = Lcg(seed);
        let mut checked = 0;
        for _ in 0..40 {
            let (q, qd) = random_state(&truth, q_start, &mut rng);
            let sp = setpoint(&mut rng, s.axes(), &x0);
            let w = wrench(&mut rng);
            let (step, detail) = law.step_detailed(&q, &qd, &w, &sp);
            let qdd = plant_qdd(&truth, &q, &qd, &step.tau_nm, &w);
            assert!((qdd - detail.u).norm() < 1e-8 * (1.0 + detail.u.norm()));
            let t = truth.terms(&to_joints(&q), &to_joints(&qd));
            let acc = t.jacobian * qdd + t.jdot_qd;
            let twist = t.jacobian * to_joints(&qd);
            let lin = |v: Vector6<f64>| rt.transpose() * v.fixed_rows::<3>(0).into_owned();
            let ang = |v: Vector6<f64>| rt.transpose() * v.fixed_rows::<3>(3).into_owned();
            let (acc_l, acc_a) = (lin(acc), ang(acc));
            let (vel_l, vel_a) = (lin(twist), ang(twist));
            let pos = rt.transpose() * (t.tool.position_m - origin);
            // Desired orientation, built with nalgebra's own rotations.
            let mut r_d = Vector3::zeros();
            for (i, a) in s.axis_list().iter().enumerate() {
                if a.is_rotation() {
                    r_d[a.index() - 3] = sp.x_m[i];
                }
            }
            let rot_d = Rotation3::from_scaled_axis(rt * r_d).matrix() * r_ref;
            let e_world =
                Rotation3::from_matrix_unchecked(rot_d * t.tool.rotation.transpose()).scaled_axis();
            let e = rt.transpose() * e_world;
            let f_t = rt.transpose() * Vector3::from(w.force_n);
            let m_t = rt.transpose() * Vector3::from(w.moment_nm);
            // Desired rates of R_d(t) = Exp(R_T r(t)) R_ref, worked out in world axes (the law
            // works in task axes); `exp_rates` itself is checked by finite differences below.
            let (mut rd_d, mut rdd_d) = (Vector3::zeros(), Vector3::zeros());
            for (i, a) in s.axis_list().iter().enumerate() {
                if a.is_rotation() {
                    rd_d[a.index() - 3] = sp.xd_m_s[i];
                    rdd_d[a.index() - 3] = sp.xdd_m_s2[i];
                }
            }
            let (omega_w, alpha_w) = exp_rates(&(rt * r_d), &(rt * rd_d), &(rt * rdd_d));
            assert!((omega_w - detail.omega_d).norm() < 1e-12 * (1.0 + omega_w.norm()));
            assert!((alpha_w - detail.alpha_d).norm() < 1e-12 * (1.0 + alpha_w.norm()));
            let omega_d = rt.transpose() * omega_w;
            let alpha_d = rt.transpose() * alpha_w;
            for (i, a) in s.axis_list().iter().enumerate() {
                let k = a.index();
                let (got, xc, xcd, xdd_d, f) = if k < 3 {
                    (
                        acc_l[k],
                        sp.x_m[i] - pos[k],
                        sp.xd_m_s[i] - vel_l[k],
                        sp.xdd_m_s2[i],
                        f_t[k],
                    )
                } else {
                    let r = k - 3;
                    (acc_a[r], e[r], omega_d[r] - vel_a[r], alpha_d[r], m_t[r])
                };
                let h = h_copy[i].step(f - sp.f_n[i]);
                let expect = xdd_d + s.kv[i] * xcd + s.kp[i] * xc - h;
                if !step.near_singular {
                    assert!(
                        (got - expect).abs() < 1e-7 * (1.0 + expect.abs()),
                        "axis {}: tool acceleration {got} vs target dynamics {expect}",
                        a.name()
                    );
                }
                assert_eq!(step.f[i], f);
                assert!((step.h_out[i] - h).abs() < 1e-12 * (1.0 + h.abs()));
            }
            assert!((Vector3::from(step.rot_err_rad) - e_world).norm() < 1e-9);
            if !step.near_singular {
                checked += 1;
            }
        }
        assert!(
            checked >= 30,
            "only {checked} of 40 states were not near singular"
        );
    }

    #[test]
    fn panda_six_axes_follow_the_target_dynamics() {
        let q0 = joints(&PANDA_REST);
        check_target_dynamics(panda, &config(six_axes(), TaskFrame::World), &q0, 1);
        let mut tool = with_posture(config(six_axes(), TaskFrame::Tool), &PANDA_REST);
        tool.orientation = OrientationReference::Rpy([3.0, 0.2, -0.4]);
        check_target_dynamics(panda, &tool, &q0, 2);
    }

    #[test]
    fn panda_three_axes_follow_the_target_dynamics() {
        let q0 = joints(&PANDA_REST);
        let cfg = with_posture(config(three_axes(), TaskFrame::World), &PANDA_REST);
        check_target_dynamics(panda, &cfg, &q0, 3);
        let cfg = with_posture(config(three_axes(), TaskFrame::Tool), &PANDA_REST);
        check_target_dynamics(panda, &cfg, &q0, 4);
    }

    #[test]
    fn ur5_six_axes_follow_the_target_dynamics() {
        let q0 = joints(&[0.3, -1.2, 1.5, -1.9, -1.57, 0.4]);
        check_target_dynamics(ur5, &config(six_axes(), TaskFrame::World), &q0, 5);
        check_target_dynamics(ur5, &config(six_axes(), TaskFrame::Tool), &q0, 6);
    }

    /// The posture torque `M N u_0` exerts no task acceleration: `J_m M^-1 (M N u_0) = 0`.
    #[test]
    fn posture_torque_exerts_no_task_acceleration() {
        for (cfg_axes, frame, seed) in [
            (six_axes(), TaskFrame::World, 7),
            (three_axes(), TaskFrame::World, 8),
            (three_axes(), TaskFrame::Tool, 9),
        ] {
            let q0 = joints(&PANDA_REST);
            let plain = config(cfg_axes, frame);
            let posture = with_posture(plain.clone(), &PANDA_REST);
            let mut without = build(panda(), &plain, &q0);
            let mut with = build(panda(), &posture, &q0);
            let truth = panda();
            let rt = with.task_frame_rotation();
            let mut rng = Lcg(seed);
            for _ in 0..30 {
                let (q, qd) = random_state(&truth, &q0, &mut rng);
                let sp = setpoint(&mut rng, plain.axes.len(), &without.task_position(&q0));
                let w = wrench(&mut rng);
                let a = without.step(&q, &qd, &w, &sp);
                let b = with.step(&q, &qd, &w, &sp);
                if a.near_singular {
                    continue;
                }
                let d_tau = to_joints(&b.tau_nm) - to_joints(&a.tau_nm);
                let t = truth.terms(&to_joints(&q), &to_joints(&qd));
                let dqdd = t.mass.cholesky().unwrap().solve(&d_tau);
                let dacc = t.jacobian * dqdd;
                let lin = rt.transpose() * dacc.fixed_rows::<3>(0).into_owned();
                let ang = rt.transpose() * dacc.fixed_rows::<3>(3).into_owned();
                assert!(dqdd.norm() > 0.1, "the posture task did nothing: {dqdd}");
                for ax in with.settings().axis_list() {
                    let k = ax.index();
                    let got = if k < 3 { lin[k] } else { ang[k - 3] };
                    assert!(
                        got.abs() < 1e-9 * dqdd.norm(),
                        "axis {}: posture term accelerates the task by {got}",
                        ax.name()
                    );
                }
            }
        }
    }

    /// Integrates `qdd = u` (the true arm under the computed torque) for `secs` holding the
    /// tool at `q_rest`'s pose, from `q_rest` moving along its self-motion; returns the
    /// largest task error seen and the final `|q - q_rest|`.
    fn self_motion_run(null_space: bool, secs: f64) -> (f64, f64) {
        let rest = joints(&PANDA_REST);
        let mut cfg = config(six_axes(), TaskFrame::World);
        for a in &mut cfg.axes {
            a.h = SosFilter::zero();
        }
        if null_space {
            cfg = with_posture(cfg, &PANDA_REST);
        }
        let mut law = build(panda(), &cfg, &rest);
        let mut sp = Setpoint::zero();
        sp.x_m = law.task_position(&rest);
        // The self-motion direction at q_rest: the null space of the 6 x 7 Jacobian, from
        // the projector I - J^+ J (the longest of its columns, normalized).
        let t = panda().terms(&to_joints(&rest), &Joints::zeros());
        let j = DMatrix::from_fn(6, 7, |r, c| t.jacobian[(r, c)]);
        let pinv = j.clone().pseudo_inverse(1e-12).unwrap();
        let proj = DMatrix::<f64>::identity(7, 7) - &pinv * &j;
        let null = (0..7)
            .map(|c| proj.column(c).into_owned())
            .max_by(|a, b| a.norm().partial_cmp(&b.norm()).unwrap())
            .unwrap();
        let null = &null / null.norm();
        assert!((&j * &null).norm() < 1e-9);
        let mut q = rest;
        let mut qd = [0.0; MAX_JOINTS];
        for i in 0..7 {
            qd[i] = 0.3 * null[i];
        }
        let w = WrenchSample::zero();
        let dt = 1e-3;
        let mut worst_task = 0.0_f64;
        for _ in 0..(secs / dt).round() as usize {
            let (step, detail) = law.step_detailed(&q, &qd, &w, &sp);
            for i in 0..6 {
                worst_task = worst_task.max((step.x[i] - sp.x_m[i]).abs());
            }
            for i in 0..7 {
                qd[i] += detail.u[i] * dt;
                q[i] += qd[i] * dt;
            }
        }
        let drift = (0..7).map(|i| (q[i] - rest[i]).powi(2)).sum::<f64>().sqrt();
        (worst_task, drift)
    }

    #[test]
    fn posture_task_stops_the_self_motion_without_moving_the_tool() {
        let (task_free, drift_free) = self_motion_run(false, 3.0);
        let (task_posture, drift_posture) = self_motion_run(true, 3.0);
        assert!(
            drift_free > 0.3,
            "without a posture task the self-motion should go on: {drift_free}"
        );
        assert!(
            drift_posture < 0.01,
            "the posture task should bring q back to q_rest: {drift_posture}"
        );
        // The self-motion keeps the tool still to integration error either way.
        assert!(
            task_free < 1e-3 && task_posture < 1e-3,
            "{task_free} {task_posture}"
        );
    }

    #[test]
    fn orientation_error_is_the_rotation_vector() {
        use std::f64::consts::PI;
        let base = *Rotation3::from_euler_angles(0.3, -1.1, 2.0).matrix();
        let dirs = [
            Vector3::x(),
            Vector3::new(0.3, -0.5, 0.8).normalize(),
            Vector3::new(-0.2, 0.9, 0.1).normalize(),
        ];
        for d in dirs {
            for angle in [
                1e-12,
                1e-7,
                0.05,
                0.1,
                1.0,
                2.5,
                PI - 1e-3,
                PI - 1e-6,
                PI - 1e-9,
            ] {
                let w = d * angle;
                let rd = Rotation3::from_scaled_axis(w).matrix() * base;
                let e = rotation_log(&(rd * base.transpose()));
                assert!((e - w).norm() < 1e-11, "angle {angle}: {e} vs {w}");
                // And back: Exp(log(R)) = R.
                assert!((rotation_exp(&e) - rd * base.transpose()).norm() < 1e-12);
            }
            // At pi the axis sign is a free choice; the angle is not.
            let rd = Rotation3::from_scaled_axis(d * PI).matrix() * base;
            let e = rotation_log(&(rd * base.transpose()));
            assert!((e.norm() - PI).abs() < 1e-12 && e.normalize().cross(&d).norm() < 1e-9);
        }
        assert_eq!(rotation_log(&(base * base.transpose())).norm(), 0.0);

        // The law's e_R: the Panda at its start pose, the reference its orientation there,
        // the rotation set-point w: R_d = Exp(w) R, so e_R = w (world frame task).
        let q0 = joints(&PANDA_REST);
        let mut law = build(panda(), &config(six_axes(), TaskFrame::World), &q0);
        let x0 = law.task_position(&q0);
        assert!(x0[3..].iter().all(|v| v.abs() < 1e-15), "{x0:?}");
        for w in [
            Vector3::zeros(),
            Vector3::new(0.2, -0.1, 0.05),
            Vector3::new(-1.0, 2.0, 0.5).normalize() * (PI - 1e-6),
        ] {
            let mut sp = Setpoint::zero();
            sp.x_m = x0;
            sp.x_m[3..].copy_from_slice(w.as_slice());
            let step = law.step(&q0, &[0.0; MAX_JOINTS], &WrenchSample::zero(), &sp);
            let e = Vector3::from(step.rot_err_rad);
            assert!((e - w).norm() < 1e-12, "{e} vs {w}");
        }
    }

    /// The channels' rates become the angular velocity of `Exp(r(t))` and their accelerations
    /// its angular acceleration, by finite differences of the rotation itself.
    #[test]
    fn desired_angular_rates_are_those_of_the_rotation_channels() {
        let rd = Vector3::new(0.5, 0.2, -0.4);
        let rdd = Vector3::new(1.0, -2.0, 0.5);
        for r0 in [
            Vector3::zeros(),
            Vector3::new(0.02, -0.03, 0.01),
            Vector3::new(0.06, 0.08, 0.0),
            Vector3::new(0.8, -1.2, 0.5),
            Vector3::new(-2.0, 1.5, 1.0),
        ] {
            let r = |t: f64| r0 + rd * t + rdd * (0.5 * t * t);
            let rot = |t: f64| *Rotation3::from_scaled_axis(r(t)).matrix();
            let h = 1e-5;
            // rotation_log, not nalgebra's acos-based log, which loses digits at small angles.
            let omega_fd = rotation_log(&(rot(h) * rot(-h).transpose())) / (2.0 * h);
            let (omega, alpha) = exp_rates(&r0, &rd, &rdd);
            assert!(
                (omega - omega_fd).norm() < 1e-8,
                "|r| {}: {omega} vs {omega_fd}",
                r0.norm()
            );
            let h = 1e-4;
            let rate = |t: f64| exp_rates(&r(t), &(rd + rdd * t), &rdd).0;
            let alpha_fd = (rate(h) - rate(-h)) / (2.0 * h);
            assert!(
                (alpha - alpha_fd).norm() < 1e-7,
                "|r| {}: {alpha} vs {alpha_fd}",
                r0.norm()
            );
        }
        // The series and the closed forms meet at 0.1 rad.
        let d = Vector3::new(0.6, 0.8, 0.0);
        let below = exp_rates(&(d * (0.1 - 1e-12)), &rd, &rdd);
        let above = exp_rates(&(d * (0.1 + 1e-12)), &rd, &rdd);
        let gap = (below.0 - above.0).norm().max((below.1 - above.1).norm());
        assert!(
            gap < 1e-11,
            "series and closed form differ by {gap} at 0.1 rad"
        );
    }

    /// The paper's square case through the `Arm` path: the planar arm, axes y and z, the
    /// paper's gains and H, gives the torque of `PlanarLaw` (the basis of "the paper scenario
    /// through the URDF path gives the same figures").
    #[test]
    fn planar_arm_through_arm_gives_the_papers_torque() {
        let closed_form: Box<dyn Arm> =
            Box::new(TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap());
        compare_with_planar_law(closed_form, true);
        // The paper's arm as a URDF (the path a URDF scenario takes): the model agrees with
        // the closed form to 1e-12, so the law does too, to rounding.
        let urdf = load("models/paper_two_link/two_link.urdf", "base", "tip");
        compare_with_planar_law(Box::new(urdf), false);
    }

    fn compare_with_planar_law(arm: Box<dyn Arm>, exact_position: bool) {
        use CartesianAxis::{Y, Z};
        let params = TwoLinkParams::paper();
        let mut paper = PlanarLaw::new(
            TwoLinkPlanar::new(params).unwrap(),
            LawConfig {
                kp: [400.0; 2],
                kv: [40.0; 2],
                h: [SosFilter::zero(), h_eq19()],
                sigma_min_m_per_rad: 0.05,
                dls_lambda_max: 0.05,
            },
        );
        let cfg = config(
            vec![
                axis(Y, 400.0, 40.0, SosFilter::zero()),
                axis(Z, 400.0, 40.0, h_eq19()),
            ],
            TaskFrame::World,
        );
        let s = CartesianSettings::new(&cfg, &arm).unwrap();
        let q0 = joints(&[0.6, -1.2]);
        let mut cart = CartesianLaw::new(arm, s, &q0);
        let mut rng = Lcg(11);
        let mut compared = 0;
        for _ in 0..2000 {
            let q = joints(&[0.3 + 0.9 * rng.next(), -1.3 + 1.2 * rng.next()]);
            let qd = joints(&[1.0 * rng.next(), 1.5 * rng.next()]);
            let mut w = WrenchSample::zero();
            // Force x has no lever on the planar arm (its Jacobian row is zero).
            w.force_n = [
                50.0 * rng.next(),
                30.0 * rng.next(),
                -100.0 + 50.0 * rng.next(),
            ];
            let mut sp = Setpoint::zero();
            sp.x_m[..2].copy_from_slice(&[2.5 + 0.5 * rng.next(), 0.1 * rng.next()]);
            sp.xd_m_s[..2].copy_from_slice(&[0.3 * rng.next(), 0.1 * rng.next()]);
            sp.xdd_m_s2[..2].copy_from_slice(&[rng.next(), rng.next()]);
            sp.f_n[1] = -100.0 * (1.0 + rng.next()) * 0.5;
            let a = paper.step(&q, &qd, &w, &sp);
            let b = cart.step(&q, &qd, &w, &sp);
            assert_eq!(a.near_singular, b.near_singular, "q {:?}", &q[..2]);
            assert_eq!(a.f, b.f);
            assert!((0..2).all(|i| (a.x[i] - b.x[i]).abs() < 1e-12));
            assert!(
                (0..2).all(|i| (a.h_out[i] - b.h_out[i]).abs() < 1e-12 * (1.0 + a.h_out[i].abs()))
            );
            if exact_position {
                assert_eq!(a.tool_position_m, b.tool_position_m);
            }
            if a.near_singular {
                continue;
            }
            let scale = a.tau_nm[0].abs().max(a.tau_nm[1].abs()).max(1.0);
            for j in 0..2 {
                assert!(
                    (a.tau_nm[j] - b.tau_nm[j]).abs() <= 1e-9 * scale,
                    "joint {j}: {} vs {} at q {:?}",
                    a.tau_nm[j],
                    b.tau_nm[j],
                    &q[..2]
                );
            }
            compared += 1;
        }
        assert!(compared > 1800, "only {compared} states compared");
    }

    #[test]
    fn stretched_arms_are_flagged_and_get_finite_torques() {
        let rng = &mut Lcg(12);
        let cases: [(UrdfArm, Vec<AxisLawConfig>, JointArray); 3] = [
            // Panda straight up: joints 1, 3, 5 and 7 on one vertical line.
            (panda(), six_axes(), [0.0; MAX_JOINTS]),
            // UR5 stretched out: shoulder, elbow and wrist in line (and wrist 1 and 3 parallel).
            (ur5(), six_axes(), [0.0; MAX_JOINTS]),
            // UR5 elbow straight and wrist 2 at 0 (its offsets give the tool point's radial
            // motion to the wrist, so position alone is not singular here: all six axes).
            (ur5(), six_axes(), joints(&[0.4, -0.9, 0.0, -1.0, 0.0, 0.3])),
        ];
        for (arm, axes, q) in cases {
            let dof = arm.dof();
            let mut law = build(arm, &config(axes, TaskFrame::World), &q);
            let x = law.task_position(&q);
            let mut sp = Setpoint::zero();
            for (d, x) in sp.x_m.iter_mut().zip(x).take(law.axes()) {
                *d = x + 0.1 * rng.next();
            }
            let mut qd = [0.0; MAX_JOINTS];
            qd[..dof].iter_mut().for_each(|v| *v = 0.5 * rng.next());
            let step = law.step(&q, &qd, &wrench(rng), &sp);
            assert!(
                step.near_singular,
                "dof {dof}, {} axes: not flagged",
                law.axes()
            );
            assert!(
                step.tau_nm.iter().all(|t| t.is_finite()),
                "{:?}",
                step.tau_nm
            );
            assert!(step.tau_nm[dof..].iter().all(|t| *t == 0.0));
        }
        // The planar arm stretched out (q2 = 0), through the Arm path.
        let arm = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
        let cfg = config(
            vec![
                axis(CartesianAxis::Y, 400.0, 40.0, SosFilter::zero()),
                axis(CartesianAxis::Z, 400.0, 40.0, SosFilter::zero()),
            ],
            TaskFrame::World,
        );
        let s = CartesianSettings::new(&cfg, &arm).unwrap();
        let mut law = CartesianLaw::new(Box::new(arm), s, &[0.0; MAX_JOINTS]);
        let mut sp = Setpoint::zero();
        sp.x_m[..2].copy_from_slice(&[3.0, 1.0]);
        let zero = [0.0; MAX_JOINTS];
        let at = |law: &mut CartesianLaw, q2: f64| {
            law.step(&joints(&[0.1, q2]), &zero, &WrenchSample::zero(), &sp)
        };
        let step = at(&mut law, 0.0);
        assert!(step.near_singular && step.tau_nm.iter().all(|t| t.is_finite()));
        // The damping grows from zero at the threshold: no torque jump where it switches on.
        let (mut lo, mut hi) = (0.0, -0.5);
        assert!(!at(&mut law, hi).near_singular);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if at(&mut law, mid).near_singular {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let (a, b) = (at(&mut law, lo), at(&mut law, hi));
        assert!(a.near_singular && !b.near_singular);
        let jump = (0..2)
            .map(|j| (a.tau_nm[j] - b.tau_nm[j]).abs())
            .fold(0.0, f64::max);
        assert!(
            jump < 1e-6 * a.tau_nm[0].abs().max(1.0),
            "torque jump {jump} N m at q2 = {lo}"
        );
    }

    #[test]
    fn tool_frame_is_the_tool_at_the_start() {
        let q0 = joints(&PANDA_REST);
        let mut law = build(panda(), &config(six_axes(), TaskFrame::Tool), &q0);
        let start: ToolPose = panda().tool_pose(&to_joints(&q0));
        assert_eq!(law.task_frame_rotation(), start.rotation);
        assert!(law.task_position(&q0).iter().all(|v| v.abs() < 1e-15));
        // A push along the tool's z and a moment about its x, given in world axes.
        let mut w = WrenchSample::zero();
        let fz = start.rotation.column(2) * 10.0;
        let mx = start.rotation.column(0) * 2.0;
        w.force_n = [fz[0], fz[1], fz[2]];
        w.moment_nm = [mx[0], mx[1], mx[2]];
        let f = law.task_force(&w);
        let expect = [0.0, 0.0, 10.0, 2.0, 0.0, 0.0];
        assert!((0..6).all(|i| (f[i] - expect[i]).abs() < 1e-12), "{f:?}");
        // The frame stays where the task started, through steps and a reset.
        let mut q = q0;
        q[1] += 0.1;
        q[5] -= 0.2;
        law.step(&q, &[0.0; MAX_JOINTS], &w, &Setpoint::zero());
        law.reset();
        assert_eq!(law.task_frame_rotation(), start.rotation);
        let moved = panda().tool_pose(&to_joints(&q));
        let x = law.task_position(&q);
        let lin = start.rotation.transpose() * (moved.position_m - start.position_m);
        let rot = start.rotation.transpose()
            * Rotation3::from_matrix_unchecked(moved.rotation * start.rotation.transpose())
                .scaled_axis();
        assert!((0..3).all(|i| (x[i] - lin[i]).abs() < 1e-14 && (x[3 + i] - rot[i]).abs() < 1e-12));
        assert_eq!(
            law.tool_position(&q),
            [
                moved.position_m[0],
                moved.position_m[1],
                moved.position_m[2]
            ]
        );
        assert_eq!(
            to_joints(&law.gravity_torques(&q)),
            panda().gravity_torques(&to_joints(&q))
        );
    }

    #[test]
    fn posture_error_is_the_distance_from_rest() {
        let q0 = joints(&PANDA_REST);
        let plain = build(panda(), &config(three_axes(), TaskFrame::World), &q0);
        let law = build(
            panda(),
            &with_posture(config(three_axes(), TaskFrame::World), &PANDA_REST),
            &q0,
        );
        let mut q = q0;
        q[0] += 0.3;
        q[2] -= 0.4;
        assert!((law.posture_error_rad(&q) - 0.5).abs() < 1e-12);
        assert_eq!(law.posture_error_rad(&q0), 0.0);
        assert_eq!(plain.posture_error_rad(&q), 0.0);
    }

    #[test]
    fn bad_configs_name_the_key_to_fix() {
        let arm = panda();
        let err = |cfg: &CartesianLawConfig| CartesianSettings::new(cfg, &arm).unwrap_err();
        let base = with_posture(config(three_axes(), TaskFrame::World), &PANDA_REST);
        let mut c = base.clone();
        c.axes.clear();
        assert_eq!(err(&c).key, "axes");
        let mut c = base.clone();
        c.axes.push(c.axes[1]);
        assert_eq!(err(&c).key, "axes.x");
        assert!(err(&c).problem.contains("twice"));
        let mut c = base.clone();
        c.axes[2].kv_per_s = 0.0;
        assert_eq!(err(&c).key, "axes.y.kv_per_s");
        let mut c = base.clone();
        c.axes[0].kp_per_s2 = f64::NAN;
        assert_eq!(err(&c).key, "axes.z.kp_per_s2");
        let mut c = base.clone();
        c.null_space.as_mut().unwrap().q_rest_rad[3] = 0.5;
        let e = err(&c);
        assert_eq!(e.key, "null_space.q_rest_rad[3]");
        assert!(e.problem.contains("panda_joint4"), "{e:?}");
        let mut c = base.clone();
        c.null_space.as_mut().unwrap().kp_per_s2.pop();
        let e = err(&c);
        assert_eq!(e.key, "null_space.kp_per_s2");
        assert!(e.problem.contains("expected 7 values"), "{e:?}");
        let mut c = base.clone();
        c.null_space.as_mut().unwrap().kv_per_s[0] = -1.0;
        assert_eq!(err(&c).key, "null_space.kv_per_s[0]");
        let mut c = base.clone();
        c.dls_lambda_max = 0.0;
        assert_eq!(err(&c).key, "inverse.dls_lambda_max");
        let mut c = base.clone();
        c.sigma_min_m_per_rad = -0.1;
        assert_eq!(err(&c).key, "inverse.sigma_min_m_per_rad");
        let mut c = base.clone();
        c.orientation = OrientationReference::Rpy([0.0, f64::INFINITY, 0.0]);
        assert_eq!(err(&c).key, "orientation.reference_rpy_rad");
        // Six axes on the planar arm: more axes than joints.
        let planar = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
        let e =
            CartesianSettings::new(&config(three_axes(), TaskFrame::World), &planar).unwrap_err();
        assert_eq!(e.key, "axes");
        assert!(e.problem.contains("only 2 joints"), "{e:?}");
        let ok = CartesianSettings::new(&base, &arm).unwrap();
        assert_eq!(ok.axis_names(), ["z", "x", "y"]);
        assert_eq!(CartesianAxis::from_name("ry"), Some(CartesianAxis::Ry));
        assert_eq!(CartesianAxis::from_name("roll"), None);
    }

    /// The task is driven through the dynamically consistent inverse `M^-1 J^T Lambda`: the
    /// task part of the torque, `M J^# a`, is a pure task-space force `J_m^T F` (in the range
    /// of `J_m^T`). (At the acceleration level with a true model `J N u_0 = 0` holds for any
    /// generalized inverse, so this is what singles out the M-weighted one.)
    #[test]
    fn task_torque_is_a_task_space_force() {
        let q0 = joints(&PANDA_REST);
        for (axes, frame) in [
            (six_axes(), TaskFrame::World),
            (three_axes(), TaskFrame::World),
            (three_axes(), TaskFrame::Tool),
        ] {
            let m = axes.len();
            let mut law = build(panda(), &config(axes, frame), &q0);
            let rt = law.task_frame_rotation();
            let truth = panda();
            let mut rng = Lcg(13);
            for _ in 0..20 {
                let (q, qd) = random_state(&truth, &q0, &mut rng);
                let sp = setpoint(&mut rng, m, &law.task_position(&q0));
                let w = wrench(&mut rng);
                let step = law.step(&q, &qd, &w, &sp);
                assert!(!step.near_singular);
                let t = truth.terms(&to_joints(&q), &to_joints(&qd));
                let tau_task =
                    to_joints(&step.tau_nm) - t.bias - jacobian_t_wrench(&t.jacobian, &w);
                // J_m^T as a 7 x m matrix (task-frame rows).
                let jm = DMatrix::from_fn(7, m, |j, i| {
                    let k = law.settings().axis_list()[i].index();
                    let base = if k < 3 { 0 } else { 3 };
                    (0..3)
                        .map(|r| rt[(r, k - base)] * t.jacobian[(base + r, j)])
                        .sum::<f64>()
                });
                let tau = DMatrix::from_fn(7, 1, |j, _| tau_task[j]);
                let force = jm.clone().svd(true, true).solve(&tau, 1e-12).unwrap();
                let off = (&jm * &force - &tau).norm();
                assert!(
                    off < 1e-9 * tau.norm(),
                    "{m} axes: task torque leaves range(J^T) by {off} of {}",
                    tau.norm()
                );
            }
        }
    }
}
