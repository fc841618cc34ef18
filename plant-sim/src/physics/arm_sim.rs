//! A simulated arm of any kind (any [`Arm`]: a URDF arm, the planar arm) against a stiff,
//! frictionless plane, advanced one publish period at a time by [`ArmSim::step`].
//!
//! Physics (SPEC section 6): `M qdd + bias = tau - J^T w`, with `w` the wrench the tool exerts
//! on the environment at the tool origin, world axes, and `M`, `bias`, `J` from the arm's
//! [`Arm::terms`] (the plant's truth; give it a `mass_scale` to differ from the controller's
//! estimate). Forward dynamics is a Cholesky solve of the padded 8x8 mass matrix; time steps
//! are classical RK4 with `substeps` per period, the torque held over the period.
//!
//! Contact ([`PlaneConfig`]): the tool origin `p` against the plane `n . x = height` (plus an
//! optional profile `z_s(s)`, `s = d . p` along an in-plane direction `d`, raising the surface
//! along `n`). With depth `delta = height + z_s(s) - n . p > 0`, the plane pushes the tool along
//! `n` with `lambda = K delta + C delta_rate`, clamped to `lambda >= 0` (it never pulls);
//! frictionless, so the tool's wrench on the plane is `w = [-lambda n; 0]`. Pressing down on a
//! table (`n = +z`) gives `f_z < 0`. Unlike [`super::Sim`], whose damper acts on the tip's
//! vertical speed as SPEC section 2 writes it, the damper here acts on the rate of the depth
//! itself (the two agree on a flat surface and for `C = 0`, the paper's value).
//!
//! Pure, deterministic and allocation-free after [`ArmSim::new`]; a step that would make the
//! state non-finite is refused and reported by [`ArmSim::diverged`].

use nalgebra::{Cholesky, Vector3};
use serde::{Deserialize, Serialize};

use tdyn_model::{Arm, ArmTerms, Joints, MAX_JOINTS, ToolPose, Vec6};

use super::{ConfigError, MAX_OMEGA_STEP, SurfaceConfig, require_finite, require_non_negative};

/// A smooth profile on the plane along one in-plane direction (`[..plane.profile]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileConfig {
    /// In-plane direction `d` the profile runs along (world axes; normalized on load; must be
    /// normal to the plane's normal).
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub direction: [f64; 3],
    /// The profile `z_s(s)` with `s = d . p` \[m\]: added to the plane's height along its normal.
    pub surface: SurfaceConfig,
    /// Where along `d` the plane exists, `[s_min, s_max]` \[m\] (free space elsewhere). Default:
    /// everywhere.
    #[serde(default, deserialize_with = "tdyn_scenario::exact::option_array")]
    pub range_m: Option<[f64; 2]>,
}

/// A stiff, frictionless plane (`[..plane]`): a table, a wall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneConfig {
    /// Normal pointing out of the plane into free space (world axes; normalized on load).
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub normal: [f64; 3],
    /// The plane is `normal . x = height_m` \[m\].
    pub height_m: f64,
    /// `K_E` [N/m], >= 0.
    pub stiffness_n_per_m: f64,
    /// `C_E` [N s/m], >= 0 (on the rate of the depth).
    #[serde(default)]
    pub damping_ns_per_m: f64,
    /// Optional profile along an in-plane direction.
    #[serde(default)]
    pub profile: Option<ProfileConfig>,
}

impl PlaneConfig {
    /// A flat table at height `height_m` with normal `+z`.
    pub fn table(height_m: f64, stiffness_n_per_m: f64) -> PlaneConfig {
        PlaneConfig {
            normal: [0.0, 0.0, 1.0],
            height_m,
            stiffness_n_per_m,
            damping_ns_per_m: 0.0,
            profile: None,
        }
    }
}

/// Configuration of an [`ArmSim`] (the arm itself is given separately, already built).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSimConfig {
    /// Publish period \[s\]: one [`ArmSim::step`] advances the plant this much.
    pub period_s: f64,
    /// RK4 substeps per period.
    pub substeps: u32,
    /// Joint positions the arm starts at, at rest, one per joint in chain order.
    pub start_q_rad: Vec<f64>,
    /// The plane; none: free space.
    #[serde(default)]
    pub plane: Option<PlaneConfig>,
}

/// A validated profile.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Profile {
    direction: Vector3<f64>,
    surface: SurfaceConfig,
    range_m: (f64, f64),
}

/// A validated plane, in the form the step uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    normal: Vector3<f64>,
    height_m: f64,
    stiffness_n_per_m: f64,
    damping_ns_per_m: f64,
    profile: Option<Profile>,
}

/// Largest `|n . d|` accepted as "in the plane" for a profile direction.
const ORTHOGONAL_TOL: f64 = 1e-9;

fn unit(key: &str, v: [f64; 3]) -> Result<Vector3<f64>, ConfigError> {
    for (i, x) in v.iter().enumerate() {
        require_finite(&format!("{key}[{i}]"), *x)?;
    }
    let v = Vector3::from(v);
    let norm = v.norm();
    if norm < 1e-9 {
        return Err(ConfigError::new(
            key,
            format!(
                "is {:?}, a zero vector; give a direction",
                [v[0], v[1], v[2]]
            ),
        ));
    }
    Ok(v / norm)
}

impl Plane {
    /// Validates `cfg`; keys in the error are relative to the plane's table.
    pub fn new(cfg: &PlaneConfig) -> Result<Plane, ConfigError> {
        let normal = unit("normal", cfg.normal)?;
        require_finite("height_m", cfg.height_m)?;
        require_non_negative("stiffness_n_per_m", cfg.stiffness_n_per_m, "N/m")?;
        require_non_negative("damping_ns_per_m", cfg.damping_ns_per_m, "N s/m")?;
        let profile = match &cfg.profile {
            None => None,
            Some(p) => {
                let direction = unit("profile.direction", p.direction)?;
                if normal.dot(&direction).abs() > ORTHOGONAL_TOL {
                    return Err(ConfigError::new(
                        "profile.direction",
                        format!(
                            "is not in the plane: its dot product with the normal is {:.3e}; \
                             give a direction normal to `normal`",
                            normal.dot(&direction)
                        ),
                    ));
                }
                p.surface
                    .validate()
                    .map_err(|e| ConfigError::new(e.key, e.problem).under("profile.surface"))?;
                let range_m = match p.range_m {
                    None => (f64::NEG_INFINITY, f64::INFINITY),
                    Some([lo, hi]) => {
                        require_finite("profile.range_m[0]", lo)?;
                        require_finite("profile.range_m[1]", hi)?;
                        if lo >= hi {
                            return Err(ConfigError::new(
                                "profile.range_m",
                                format!("is [{lo}, {hi}]; give [min, max] with min < max"),
                            ));
                        }
                        (lo, hi)
                    }
                };
                Some(Profile {
                    direction,
                    surface: p.surface,
                    range_m,
                })
            }
        };
        Ok(Plane {
            normal,
            height_m: cfg.height_m,
            stiffness_n_per_m: cfg.stiffness_n_per_m,
            damping_ns_per_m: cfg.damping_ns_per_m,
            profile,
        })
    }

    /// Unit normal, out of the plane.
    pub fn normal(&self) -> Vector3<f64> {
        self.normal
    }

    /// `K_E` [N/m].
    pub fn stiffness_n_per_m(&self) -> f64 {
        self.stiffness_n_per_m
    }

    /// `C_E` [N s/m].
    pub fn damping_ns_per_m(&self) -> f64 {
        self.damping_ns_per_m
    }

    /// Surface level along the normal at point `p`, and its slope along the profile direction;
    /// `None` where the plane does not exist.
    fn level(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        match &self.profile {
            None => Some((self.height_m, 0.0)),
            Some(profile) => {
                let s = profile.direction.dot(p);
                if !(profile.range_m.0..=profile.range_m.1).contains(&s) {
                    return None;
                }
                Some((
                    self.height_m + profile.surface.height_m(s),
                    profile.surface.slope(s),
                ))
            }
        }
    }

    /// Depth of the point `p` below the surface \[m\] (> 0), `None` above it or where the
    /// plane does not exist.
    pub fn depth_m(&self, p: &Vector3<f64>) -> Option<f64> {
        let (level, _) = self.level(p)?;
        let depth = level - self.normal.dot(p);
        (depth > 0.0).then_some(depth)
    }

    /// Normal force `lambda >= 0` \[N\] the plane exerts on a point at `p` moving at `v`.
    fn push_n(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
        let Some((level, slope)) = self.level(p) else {
            return 0.0;
        };
        let depth = level - self.normal.dot(p);
        if depth <= 0.0 {
            return 0.0;
        }
        let depth_rate = match &self.profile {
            Some(profile) => slope * profile.direction.dot(v) - self.normal.dot(v),
            None => -self.normal.dot(v),
        };
        // Clamped: a damper that would pull the leaving tool back gives no force instead.
        (self.stiffness_n_per_m * depth + self.damping_ns_per_m * depth_rate).max(0.0)
    }
}

/// Joint accelerations and contact wrench at one state under one torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmRates {
    /// `qdd` [rad/s^2 or m/s^2]; entries `>= dof` are zero.
    pub qdd: Joints,
    /// Wrench the tool exerts on the environment at the tool origin, world axes `[f; m]`
    /// [N, N m].
    pub wrench: Vec6,
}

/// The simulated arm and its plane (see the module doc).
#[derive(Debug, Clone)]
pub struct ArmSim<A: Arm> {
    arm: A,
    dof: usize,
    plane: Option<Plane>,
    period_s: f64,
    substeps: u32,
    step_s: f64,
    q: Joints,
    qd: Joints,
    /// Torque held over the last step (zero before the first), entries `>= dof` zero.
    tau: Joints,
    steps: u64,
    diverged: bool,
    /// The last period was on the brakes (or none ran yet): no torque to hold before a new one.
    from_brakes: bool,
}

/// Deterministic configurations spread over the joint ranges (`[-pi, pi]` where a joint has
/// no finite range), for bounds over the workspace.
fn sample_poses(arm: &impl Arm, count: usize) -> impl Iterator<Item = Joints> + '_ {
    let limits = arm.limits();
    let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
    (0..count).map(move |_| {
        let mut q = Joints::zeros();
        for i in 0..arm.dof() {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            let (lo, hi) = (limits.lower[i], limits.upper[i]);
            let (lo, hi) = if lo.is_finite() && hi.is_finite() {
                (lo, hi)
            } else {
                (-core::f64::consts::PI, core::f64::consts::PI)
            };
            q[i] = lo + (hi - lo) * u;
        }
        q
    })
}

/// Effective mass of the tool origin along the unit direction `n` at `terms` \[kg\]:
/// `1 / (n^T Jv M^-1 Jv^T n)` (infinite if the tool cannot move along `n`).
pub fn effective_mass_kg(terms: &ArmTerms, n: &Vector3<f64>) -> f64 {
    let jt_n = terms.jacobian.fixed_rows::<3>(0).transpose() * n;
    let Some(chol) = Cholesky::new(terms.mass) else {
        return 0.0;
    };
    let mobility = jt_n.dot(&chol.solve(&jt_n));
    if mobility > 0.0 {
        1.0 / mobility
    } else {
        f64::INFINITY
    }
}

/// The smallest effective tool mass along `n` over 512 configurations spread over the joint
/// ranges, and the start pose \[kg\]: an estimate of the lightest contact the arm can make.
pub fn min_effective_mass_kg(arm: &impl Arm, n: &Vector3<f64>, start: &Joints) -> f64 {
    let zero = Joints::zeros();
    core::iter::once(*start)
        .chain(sample_poses(arm, 512))
        .map(|q| effective_mass_kg(&arm.terms(&q, &zero), n))
        .fold(f64::INFINITY, f64::min)
}

impl<A: Arm> ArmSim<A> {
    /// Validates `cfg` against `arm` and puts the arm at rest at `cfg.start_q_rad`. Keys in the
    /// error are relative to the table `cfg` was read from.
    ///
    /// The RK4 step must resolve the contact: with `m` the smallest effective tool mass along
    /// the normal ([`min_effective_mass_kg`]), the fastest contact mode `m s^2 + C s + K` must
    /// have `omega h <= MAX_OMEGA_STEP` (as [`super::SimConfig`] requires of the planar arm).
    pub fn new(arm: A, cfg: &ArmSimConfig) -> Result<ArmSim<A>, ConfigError> {
        let dof = arm.dof();
        require_finite("period_s", cfg.period_s)?;
        if cfg.period_s <= 0.0 {
            return Err(ConfigError::new(
                "period_s",
                format!(
                    "must be > 0 s, got {}; give the publish period (0.001 for 1 kHz)",
                    cfg.period_s
                ),
            ));
        }
        if cfg.substeps == 0 {
            return Err(ConfigError::new(
                "substeps",
                "must be >= 1, got 0; give the RK4 substeps per period (10 for 10 kHz at a 1 kHz \
                 period)",
            ));
        }
        let names = arm.joint_names();
        if cfg.start_q_rad.len() != dof {
            return Err(ConfigError::new(
                "start_q_rad",
                format!(
                    "has {} entries but the arm has {dof} joints ({}); give one position per joint",
                    cfg.start_q_rad.len(),
                    names.join(", ")
                ),
            ));
        }
        let limits = arm.limits();
        let mut q = Joints::zeros();
        for (i, &v) in cfg.start_q_rad.iter().enumerate() {
            let key = format!("start_q_rad[{i}]");
            require_finite(&key, v)?;
            if v < limits.lower[i] || v > limits.upper[i] {
                return Err(ConfigError::new(
                    key,
                    format!(
                        "(joint `{}`) is {v}, outside its limits [{}, {}]; start within them",
                        names[i], limits.lower[i], limits.upper[i]
                    ),
                ));
            }
            q[i] = v;
        }
        let plane = match &cfg.plane {
            None => None,
            Some(p) => Some(Plane::new(p).map_err(|e| e.under("plane"))?),
        };
        let step_s = cfg.period_s / f64::from(cfg.substeps);
        if let Some(plane) = &plane {
            check_contact_resolution(&arm, plane, &q, cfg, step_s)?;
        }
        Ok(ArmSim {
            arm,
            dof,
            plane,
            period_s: cfg.period_s,
            substeps: cfg.substeps,
            step_s,
            q,
            qd: Joints::zeros(),
            tau: Joints::zeros(),
            steps: 0,
            diverged: false,
            from_brakes: true,
        })
    }

    /// Advances one period with `substeps` RK4 steps under the torque `tau_nm`, held constant
    /// (entries `>= dof` are ignored).
    ///
    /// If the result is not finite (a NaN torque, a blow-up), the state and the held torque
    /// keep their last finite values and [`ArmSim::diverged`] is set (sticky until
    /// [`ArmSim::reset_to`]); time still advances.
    pub fn step(&mut self, tau_nm: &Joints) {
        self.step_arriving(tau_nm, 0);
    }

    /// Advances one period in which `tau_nm` arrives `arrival_substeps` substeps after its
    /// start: the torque held over the last period acts before it (clamped to the period;
    /// after a period on the brakes `tau_nm` acts throughout). 0 is [`ArmSim::step`].
    pub fn step_arriving(&mut self, tau_nm: &Joints, arrival_substeps: u32) {
        let mut tau_new = Joints::zeros();
        tau_new
            .rows_mut(0, self.dof)
            .copy_from(&tau_nm.rows(0, self.dof));
        let switch = if self.from_brakes {
            0
        } else {
            arrival_substeps.min(self.substeps)
        };
        self.from_brakes = false;
        let before = self.tau;
        let h = self.step_s;
        let (mut q, mut qd) = (self.q, self.qd);
        for i in 0..self.substeps {
            let tau = if i < switch { before } else { tau_new };
            let a1 = self.dynamics(&q, &qd, &tau).qdd;
            let (q2, qd2) = (q + qd * (0.5 * h), qd + a1 * (0.5 * h));
            let a2 = self.dynamics(&q2, &qd2, &tau).qdd;
            let (q3, qd3) = (q + qd2 * (0.5 * h), qd + a2 * (0.5 * h));
            let a3 = self.dynamics(&q3, &qd3, &tau).qdd;
            let (q4, qd4) = (q + qd3 * h, qd + a3 * h);
            let a4 = self.dynamics(&q4, &qd4, &tau).qdd;
            q += (qd + qd2 * 2.0 + qd3 * 2.0 + qd4) * (h / 6.0);
            qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
        }
        self.steps += 1;
        if q.iter().chain(qd.iter()).all(|v| v.is_finite()) {
            self.q = q;
            self.qd = qd;
            self.tau = tau_new;
        } else {
            self.diverged = true;
        }
    }

    /// Lets one period pass with the arm on its brakes: it does not move and no torque is
    /// applied (a real drive holds its pose until a controller commands it).
    pub fn hold(&mut self) {
        self.steps += 1;
        self.from_brakes = true;
        self.qd = Joints::zeros();
        self.tau = Joints::zeros();
    }

    /// Accelerations and contact wrench at state `(q, qd)` under torque `tau` (entries `>= dof`
    /// are ignored): `M qdd = tau - bias + Jv^T n lambda`. A mass matrix that is not positive
    /// definite (impossible for a validated arm) gives NaN accelerations, which
    /// [`ArmSim::step`] refuses, rather than a panic.
    pub fn dynamics(&self, q: &Joints, qd: &Joints, tau: &Joints) -> ArmRates {
        let terms = self.arm.terms(q, qd);
        let mut rhs = tau - terms.bias;
        let wrench = self.contact_wrench(&terms, qd);
        // -J^T w: the plane's push on the tool, mapped to the joints.
        rhs -= terms.jacobian.transpose() * wrench;
        // Beyond dof the padded M is the identity: keep those accelerations zero.
        rhs.rows_mut(self.dof, MAX_JOINTS - self.dof).fill(0.0);
        let qdd = match Cholesky::new(terms.mass) {
            Some(chol) => chol.solve(&rhs),
            None => Joints::repeat(f64::NAN),
        };
        ArmRates { qdd, wrench }
    }

    fn contact_wrench(&self, terms: &ArmTerms, qd: &Joints) -> Vec6 {
        let Some(plane) = &self.plane else {
            return Vec6::zeros();
        };
        let p = terms.tool.position_m;
        let v: Vector3<f64> = terms.jacobian.fixed_rows::<3>(0) * qd;
        let lambda = plane.push_n(&p, &v);
        let f = -plane.normal * lambda;
        Vec6::new(f[0], f[1], f[2], 0.0, 0.0, 0.0)
    }

    /// The arm model the plant integrates (its truth).
    pub fn arm(&self) -> &A {
        &self.arm
    }

    /// The plane, if any.
    pub fn plane(&self) -> Option<&Plane> {
        self.plane.as_ref()
    }

    /// Simulated time \[s\]: steps taken times the period.
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.period_s
    }

    /// Number of [`ArmSim::step`] calls so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// RK4 substeps per period.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Publish period \[s\].
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// The RK4 step \[s\].
    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// Joint positions [rad or m].
    pub fn q(&self) -> Joints {
        self.q
    }

    /// Joint rates [rad/s or m/s].
    pub fn qd(&self) -> Joints {
        self.qd
    }

    /// Torque held over the last step [N m] (zero before the first).
    pub fn applied_torque_nm(&self) -> Joints {
        self.tau
    }

    /// Tool pose now.
    pub fn tool_pose(&self) -> ToolPose {
        self.arm.tool_pose(&self.q)
    }

    /// Tool twist `[v; w]` now, world axes.
    pub fn tool_twist(&self) -> Vec6 {
        self.arm.terms(&self.q, &self.qd).jacobian * self.qd
    }

    /// The wrench the tool exerts on the environment now, at the tool origin, world axes
    /// `[f; m]` [N, N m]: what an ideal 6-axis sensor at the tool reports, rotated into world
    /// axes. Pressing down on a table gives `f_z < 0`.
    pub fn wrench(&self) -> Vec6 {
        let terms = self.arm.terms(&self.q, &self.qd);
        self.contact_wrench(&terms, &self.qd)
    }

    /// Whether the plane is pushing on the tool now.
    pub fn in_contact(&self) -> bool {
        self.wrench().fixed_rows::<3>(0).norm() > 0.0
    }

    /// Kinetic plus gravity potential energy of the arm \[J\].
    pub fn energy_j(&self) -> f64 {
        let m = self.arm.terms(&self.q, &Joints::zeros()).mass;
        0.5 * self.qd.dot(&(m * self.qd)) + self.arm.potential_energy_j(&self.q)
    }

    /// Energy in the contact spring, `K delta^2 / 2` \[J\] (zero out of contact).
    pub fn spring_energy_j(&self) -> f64 {
        let Some(plane) = &self.plane else {
            return 0.0;
        };
        let p = self.arm.tool_pose(&self.q).position_m;
        plane
            .depth_m(&p)
            .map_or(0.0, |d| 0.5 * plane.stiffness_n_per_m * d * d)
    }

    /// `omega h` of the contact mode at the current pose (0 without a plane): the effective
    /// tool mass along the normal on the plane's spring and damper, see [`ArmSim::new`].
    pub fn contact_omega_step(&self) -> f64 {
        let Some(plane) = &self.plane else {
            return 0.0;
        };
        let terms = self.arm.terms(&self.q, &Joints::zeros());
        let m = effective_mass_kg(&terms, &plane.normal);
        contact_omega_rad_s(m, plane) * self.step_s
    }

    /// Whether a step ever produced a non-finite state (which was then refused).
    pub fn diverged(&self) -> bool {
        self.diverged
    }

    /// Puts the arm in state `(q, qd)` and clears [`ArmSim::diverged`] (entries `>= dof` are
    /// ignored); time and the held torque carry on. A non-finite state is refused (and
    /// flagged).
    pub fn reset_to(&mut self, q: &Joints, qd: &Joints) {
        let n = self.dof;
        let finite = q
            .rows(0, n)
            .iter()
            .chain(qd.rows(0, n).iter())
            .all(|v| v.is_finite());
        if finite {
            self.q = Joints::zeros();
            self.qd = Joints::zeros();
            self.q.rows_mut(0, n).copy_from(&q.rows(0, n));
            self.qd.rows_mut(0, n).copy_from(&qd.rows(0, n));
            self.diverged = false;
        } else {
            self.diverged = true;
        }
    }
}

/// Fastest root magnitude of `m s^2 + C s + K` [rad/s].
fn contact_omega_rad_s(mass_kg: f64, plane: &Plane) -> f64 {
    let (k, c) = (plane.stiffness_n_per_m, plane.damping_ns_per_m);
    let discriminant = c * c - 4.0 * mass_kg * k;
    if discriminant < 0.0 {
        (k / mass_kg).sqrt()
    } else {
        (c + discriminant.sqrt()) / (2.0 * mass_kg)
    }
}

fn check_contact_resolution(
    arm: &impl Arm,
    plane: &Plane,
    start: &Joints,
    cfg: &ArmSimConfig,
    step_s: f64,
) -> Result<(), ConfigError> {
    if plane.stiffness_n_per_m == 0.0 && plane.damping_ns_per_m == 0.0 {
        return Ok(());
    }
    let mass_kg = min_effective_mass_kg(arm, &plane.normal, start);
    let omega = contact_omega_rad_s(mass_kg, plane);
    let omega_step = omega * step_s;
    if omega_step <= MAX_OMEGA_STEP {
        return Ok(());
    }
    let needed = (cfg.period_s * omega / MAX_OMEGA_STEP).ceil();
    Err(ConfigError::new(
        "substeps",
        format!(
            "{} per period give an RK4 step of {step_s:.3e} s, too long for the contact: \
             plane.stiffness_n_per_m = {} and damping_ns_per_m = {} on the smallest effective \
             tool mass along the normal, {mass_kg:.3} kg, put the fastest contact mode at \
             {omega:.0} rad/s, so omega*h = {omega_step:.3} > {MAX_OMEGA_STEP}; set substeps >= \
             {needed} (or shorten period_s, or soften the plane)",
            cfg.substeps, plane.stiffness_n_per_m, plane.damping_ns_per_m
        ),
    ))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use nalgebra::{SMatrix, SVector};
    use tdyn_model::{JointVec, TwoLinkParams, TwoLinkPlanar, UrdfArm, UrdfArmConfig};

    use super::*;
    use crate::physics::alloc_count::allocations_on_this_thread;
    use crate::physics::{EnvironmentConfig, Sim, SimConfig};

    fn urdf(urdf: &str, base: &str, tool: &str, friction: f64) -> UrdfArm {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut cfg = UrdfArmConfig::new(urdf, base, tool);
        if friction > 0.0 {
            cfg.friction_nms_per_rad = vec![friction; 7];
            let arm = UrdfArm::load(&UrdfArmConfig::new(urdf, base, tool), &repo).unwrap();
            cfg.friction_nms_per_rad.truncate(arm.dof());
        }
        UrdfArm::load(&cfg, &repo).unwrap()
    }

    fn panda(friction: f64) -> UrdfArm {
        urdf(
            "models/panda/panda.urdf",
            "panda_link0",
            "panda_hand_tcp",
            friction,
        )
    }

    fn ur5(friction: f64) -> UrdfArm {
        urdf("models/ur5/ur5_robot.urdf", "base_link", "tool0", friction)
    }

    /// Panda "ready" pose: the hand above the table, pointing down.
    const PANDA_READY: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];
    const UR5_START: [f64; 6] = [0.3, -1.2, 1.5, -1.9, -1.57, 0.2];

    fn config(start: &[f64], plane: Option<PlaneConfig>, substeps: u32) -> ArmSimConfig {
        ArmSimConfig {
            period_s: 1e-3,
            substeps,
            start_q_rad: start.to_vec(),
            plane,
        }
    }

    fn joints(v: &[f64]) -> Joints {
        let mut q = Joints::zeros();
        q.rows_mut(0, v.len()).copy_from_slice(v);
        q
    }

    /// A table `depth_m` above the tool origin at `q` (so the tool is that deep in it).
    fn table_above(arm: &impl Arm, q: &Joints, depth_m: f64, k: f64, c: f64) -> PlaneConfig {
        let p = arm.tool_pose(q).position_m;
        PlaneConfig {
            damping_ns_per_m: c,
            ..PlaneConfig::table(p[2] + depth_m, k)
        }
    }

    /// Free Panda and UR5, gravity on, zero torque, no friction: 10 s at 10 kHz.
    ///
    /// RK4's local error is O(h^5); with h = 1e-4 s and the arms' fastest free motions (the
    /// wrists, tens of rad/s^2) it stays near rounding. Measured max |dE| / (max kinetic
    /// energy): see the eprintln; the bound 1e-8 leaves a wide margin yet catches a wrong RK4
    /// weight, a bias term inconsistent with M, or a potential inconsistent with g (those
    /// drift by 1e-4 or more).
    #[test]
    fn free_arm_conserves_energy_over_10_s() {
        for (name, arm, start) in [
            (
                "panda",
                Box::new(panda(0.0)) as Box<dyn Arm>,
                &PANDA_READY[..],
            ),
            ("ur5", Box::new(ur5(0.0)), &UR5_START[..]),
        ] {
            let mut sim = ArmSim::new(arm, &config(start, None, 10)).unwrap();
            let e0 = sim.energy_j();
            let (mut max_drift, mut max_kinetic) = (0.0_f64, 0.0_f64);
            for _ in 0..10_000 {
                sim.step(&Joints::zeros());
                let e = sim.energy_j();
                max_drift = max_drift.max((e - e0).abs());
                max_kinetic = max_kinetic.max(e - sim.arm().potential_energy_j(&sim.q()));
            }
            assert!(!sim.diverged());
            assert!((sim.time_s() - 10.0).abs() < 1e-9);
            assert!(
                max_kinetic > 1.0,
                "{name} should swing: max kinetic {max_kinetic} J"
            );
            let rel = max_drift / max_kinetic;
            eprintln!(
                "{name}: free energy drift {max_drift:.3e} J of max kinetic {max_kinetic:.1} J: {rel:.2e}"
            );
            assert!(rel < 1e-8, "{name}: relative drift {rel:e}");
        }
    }

    /// At rest, in contact, under `tau = g + J^T w_d`, the arm is in equilibrium and the sensed
    /// wrench is `J^-T (tau - g)` (UR5: six joints, square J).
    #[test]
    fn static_contact_wrench_is_the_pushing_torque_through_j_inverse_transpose() {
        let arm = ur5(0.0);
        let q = joints(&UR5_START);
        let w_d = Vec6::new(0.0, 0.0, -100.0, 0.0, 0.0, 0.0);
        // 100 N on 1e6 N/m: the tool 0.1 mm deep.
        let plane = table_above(&arm, &q, 1e-4, 1e6, 0.0);
        let sim = ArmSim::new(arm, &config(&UR5_START, Some(plane), 20)).unwrap();
        let t = sim.arm().terms(&q, &Joints::zeros());
        let tau = t.gravity + t.jacobian.transpose() * w_d;
        let rates = sim.dynamics(&q, &Joints::zeros(), &tau);
        assert!(rates.qdd.norm() < 1e-8, "qdd = {:?}", rates.qdd);
        let j6: SMatrix<f64, 6, 6> = t.jacobian.fixed_columns::<6>(0).into();
        let push: SVector<f64, 6> = (tau - t.gravity).fixed_rows::<6>(0).into();
        let w = j6.transpose().lu().solve(&push).unwrap();
        assert!((sim.wrench() - w).norm() < 1e-8, "{} vs {w}", sim.wrench());
        assert!((sim.wrench() - w_d).norm() < 1e-8);
        assert!(sim.in_contact());
    }

    /// A Panda dropped onto a table under `tau = g(q) + J(q)^T w_d` with joint friction settles
    /// pressing with `w_d`: f_z = -100 N, no moment.
    #[test]
    fn pressing_panda_settles_on_the_table_with_the_pressing_force() {
        let arm = panda(2.0);
        let q0 = joints(&PANDA_READY);
        let plane = table_above(&arm, &q0, -0.002, 1e6, 2e3);
        let mut sim = ArmSim::new(arm, &config(&PANDA_READY, Some(plane), 40)).unwrap();
        let w_d = Vec6::new(0.0, 0.0, -100.0, 0.0, 0.0, 0.0);
        for _ in 0..3000 {
            let t = sim.arm().terms(&sim.q(), &sim.qd());
            sim.step(&(t.gravity + t.jacobian.transpose() * w_d));
        }
        let w = sim.wrench();
        assert!((w - w_d).norm() < 0.5, "wrench {w}");
        assert!(sim.qd().norm() < 1e-3, "qd {}", sim.qd());
    }

    /// Sustained contact on a flat, undamped table under a constant torque conserves
    /// `T + V + K delta^2 / 2 - tau . q` (the contact force is the gradient of the spring
    /// energy through J^T: a sign or frame error in the contact wrench would break this).
    /// UR5 pressing with ~100 N, started off its equilibrium depth so it oscillates at the
    /// contact frequency without leaving the table.
    #[test]
    fn sustained_contact_conserves_energy() {
        let arm = ur5(0.0);
        let q_eq = joints(&UR5_START);
        let plane = table_above(&arm, &q_eq, 1e-4, 1e6, 0.0);
        let mut sim = ArmSim::new(arm, &config(&UR5_START, Some(plane), 20)).unwrap();
        let t = sim.arm().terms(&q_eq, &Joints::zeros());
        let w_d = Vec6::new(0.0, 0.0, -100.0, 0.0, 0.0, 0.0);
        let tau = t.gravity + t.jacobian.transpose() * w_d;
        let j6: SMatrix<f64, 6, 6> = t.jacobian.fixed_columns::<6>(0).into();
        let up = j6
            .lu()
            .solve(&SVector::<f64, 6>::new(0.0, 0.0, 5e-5, 0.0, 0.0, 0.0))
            .unwrap();
        let mut q0 = q_eq;
        q0.rows_mut(0, 6).copy_from(&(q_eq.rows(0, 6) + up));
        sim.reset_to(&q0, &Joints::zeros());
        let total = |s: &ArmSim<UrdfArm>| s.energy_j() + s.spring_energy_j() - tau.dot(&s.q());
        let e0 = total(&sim);
        let (mut max_drift, mut min_f, mut max_f) = (0.0_f64, 0.0_f64, f64::NEG_INFINITY);
        for _ in 0..500 {
            sim.step(&tau);
            max_drift = max_drift.max((total(&sim) - e0).abs());
            let f_z = sim.wrench()[2];
            (min_f, max_f) = (min_f.min(f_z), max_f.max(f_z));
        }
        assert!(
            max_f < -10.0,
            "the tool must stay on the table, max f_z = {max_f}"
        );
        assert!(min_f < -140.0, "the tool must oscillate, min f_z = {min_f}");
        let scale = tau.dot(&sim.q()).abs().max(1.0);
        let rel = max_drift / scale;
        eprintln!("ur5 sustained contact: max |dE| = {max_drift:.3e} J ({rel:.2e} of |tau . q|)");
        assert!(rel < 1e-10, "relative drift {rel:e}");
    }

    #[test]
    fn contact_force_never_pulls() {
        let arm = ur5(0.0);
        let q = joints(&UR5_START);
        let plane = table_above(&arm, &q, 0.0, 1e6, 5e3);
        let sim = ArmSim::new(arm, &config(&UR5_START, Some(plane), 40)).unwrap();
        let t = sim.arm().terms(&q, &Joints::zeros());
        let j6: SMatrix<f64, 6, 6> = t.jacobian.fixed_columns::<6>(0).into();
        // Tool 0.1 mm deep but leaving at 1 m/s: the damper cancels the spring, no force.
        let mut q_deep = q;
        let dq = j6
            .lu()
            .solve(&SVector::<f64, 6>::new(0.0, 0.0, -1e-4, 0.0, 0.0, 0.0))
            .unwrap();
        q_deep.rows_mut(0, 6).copy_from(&(q.rows(0, 6) + dq));
        let up = j6
            .lu()
            .solve(&SVector::<f64, 6>::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
            .unwrap();
        let qd_up = joints(up.as_slice());
        assert!(
            sim.dynamics(&q_deep, &Joints::zeros(), &Joints::zeros())
                .wrench[2]
                < -50.0
        );
        assert_eq!(
            sim.dynamics(&q_deep, &qd_up, &Joints::zeros()).wrench,
            Vec6::zeros()
        );
        // Sweep: no state gives a force pulling the tool into the table (f_z > 0 on it).
        let mut worst = f64::NEG_INFINITY;
        for k in 0..2000 {
            let s = k as f64;
            let mut qk = q;
            let mut qdk = Joints::zeros();
            for i in 0..6 {
                qk[i] += 0.01 * (0.37 * s + i as f64).sin();
                qdk[i] = 2.0 * (0.91 * s * (i + 1) as f64).cos();
            }
            let w = sim.dynamics(&qk, &qdk, &Joints::zeros()).wrench;
            worst = worst.max(w[2]);
            assert_eq!((w[0], w[1], w[3], w[4], w[5]), (0.0, 0.0, 0.0, 0.0, 0.0));
        }
        assert!(worst <= 0.0, "largest f_z = {worst}");
    }

    #[test]
    fn step_refuses_non_finite_torque_and_keeps_the_state() {
        let mut sim = ArmSim::new(panda(0.0), &config(&PANDA_READY, None, 10)).unwrap();
        sim.step(&Joints::zeros());
        let (q, qd) = (sim.q(), sim.qd());
        let mut bad = Joints::zeros();
        bad[2] = f64::NAN;
        sim.step(&bad);
        assert!(sim.diverged());
        assert_eq!((sim.q(), sim.qd()), (q, qd));
        assert_eq!(sim.applied_torque_nm(), Joints::zeros());
        assert_eq!(sim.steps(), 2);
        // Entries beyond dof are not the arm's: ignored, even when NaN.
        sim.reset_to(&q, &qd);
        assert!(!sim.diverged());
        let mut beyond = Joints::zeros();
        beyond[7] = f64::NAN;
        sim.step(&beyond);
        assert!(!sim.diverged());
        sim.reset_to(&joints(&[f64::INFINITY; 7]), &qd);
        assert!(sim.diverged());
        assert_ne!(sim.q()[0], f64::INFINITY);
    }

    #[test]
    fn same_inputs_give_identical_trajectories() {
        let run = || {
            let arm = panda(0.5);
            let q0 = joints(&PANDA_READY);
            let plane = table_above(&arm, &q0, -0.001, 1e5, 100.0);
            let mut sim = ArmSim::new(arm, &config(&PANDA_READY, Some(plane), 10)).unwrap();
            let mut out = Vec::new();
            for k in 0..300 {
                let mut tau = sim.arm().gravity_torques(&sim.q());
                tau[1] += 5.0 * (k as f64 * 0.01).sin();
                sim.step(&tau);
                out.push((sim.q(), sim.qd(), sim.wrench()));
            }
            out
        };
        assert_eq!(run(), run());
    }

    /// The planar arm through ArmSim, with the paper's surface as a profile along +y on a table
    /// at z = 0 existing for 2 <= y <= 3, gives the accelerations and force of the paper's
    /// own plant (`Sim`, an independent implementation of the same contact).
    #[test]
    fn planar_arm_on_the_paper_profile_matches_the_paper_plant() {
        let params = TwoLinkParams::paper();
        let planar = TwoLinkPlanar::new(params).unwrap();
        let paper = Sim::new(&SimConfig::paper()).unwrap();
        let env = EnvironmentConfig::paper();
        let plane = PlaneConfig {
            normal: [0.0, 0.0, 1.0],
            height_m: 0.0,
            stiffness_n_per_m: env.stiffness_n_per_m,
            damping_ns_per_m: 0.0,
            profile: Some(ProfileConfig {
                direction: [0.0, 1.0, 0.0],
                surface: env.surface,
                range_m: Some([env.y_min_m, env.y_max_m]),
            }),
        };
        let start = paper.q_rad();
        let sim = ArmSim::new(planar, &config(&[start[0], start[1]], Some(plane), 10)).unwrap();
        let mut contacts = 0;
        for (y, z) in [
            (2.1, -0.0005),
            (2.5, -0.006),
            (2.9, -0.0102),
            (2.3, 0.01),
            (1.9, -0.01),
        ] {
            let q2 = planar
                .inverse_kinematics([y, z], tdyn_model::Elbow::Up)
                .unwrap();
            for qd2 in [JointVec::<2>::new(0.0, 0.0), JointVec::<2>::new(0.2, -0.3)] {
                let tau2 = JointVec::<2>::new(150.0, -40.0);
                let theirs = paper.dynamics(&q2, &qd2, &tau2);
                let ours = sim.dynamics(
                    &joints(q2.as_slice()),
                    &joints(qd2.as_slice()),
                    &joints(tau2.as_slice()),
                );
                contacts += usize::from(theirs.f_n[1] < 0.0);
                assert!((ours.wrench[1] - theirs.f_n[0]).abs() < 1e-9);
                assert!(
                    (ours.wrench[2] - theirs.f_n[1]).abs() < 1e-9 * (1.0 + theirs.f_n[1].abs())
                );
                for i in 0..2 {
                    let (a, b) = (ours.qdd[i], theirs.qdd_rad_s2[i]);
                    assert!(
                        (a - b).abs() < 1e-9 * (1.0 + b.abs()),
                        "qdd {a} vs {b} at ({y}, {z})"
                    );
                }
            }
        }
        assert_eq!(contacts, 6, "three of the points are in contact");
    }

    #[test]
    fn config_errors_name_the_key_and_the_fix() {
        let msg = |arm: UrdfArm, cfg: ArmSimConfig| ArmSim::new(arm, &cfg).unwrap_err().to_string();
        let m = msg(panda(0.0), config(&[0.0; 6], None, 10));
        assert!(
            m.starts_with("start_q_rad: has 6 entries but the arm has 7 joints (panda_joint1"),
            "{m}"
        );
        let mut start = PANDA_READY;
        start[3] = 0.5;
        let m = msg(panda(0.0), config(&start, None, 10));
        assert!(
            m.starts_with("start_q_rad[3]: (joint `panda_joint4`) is 0.5, outside its limits"),
            "{m}"
        );
        let m = msg(
            panda(0.0),
            config(&PANDA_READY, Some(PlaneConfig::table(0.0, 1e6)), 1),
        );
        assert!(
            m.starts_with("substeps: 1 per period give an RK4 step")
                && m.contains("set substeps >="),
            "{m}"
        );
        let mut plane = PlaneConfig::table(0.0, 1e6);
        plane.profile = Some(ProfileConfig {
            direction: [0.0, 0.6, 0.8],
            surface: SurfaceConfig::paper(),
            range_m: None,
        });
        let m = msg(panda(0.0), config(&PANDA_READY, Some(plane), 100));
        assert!(
            m.starts_with("plane.profile.direction: is not in the plane"),
            "{m}"
        );
        plane.normal = [0.0; 3];
        let m = msg(panda(0.0), config(&PANDA_READY, Some(plane), 100));
        assert!(
            m.starts_with("plane.normal: is [0.0, 0.0, 0.0], a zero vector"),
            "{m}"
        );
    }

    /// How many substeps the shipped arms need on a 1e6 N/m table (reported, and the check
    /// agrees with itself: the needed count passes, one less fails).
    #[test]
    fn contact_resolution_check_gives_a_count_that_passes() {
        for (name, arm, start) in [
            (
                "panda",
                Box::new(panda(0.0)) as Box<dyn Arm>,
                &PANDA_READY[..],
            ),
            ("ur5", Box::new(ur5(0.0)), &UR5_START[..]),
        ] {
            let m = min_effective_mass_kg(&arm, &Vector3::z(), &joints(start));
            let plane = PlaneConfig::table(-1.0, 1e6);
            let err = ArmSim::new(arm, &config(start, Some(plane), 1)).unwrap_err();
            let needed: u32 = err
                .problem
                .split("substeps >= ")
                .nth(1)
                .unwrap()
                .split_whitespace()
                .next()
                .unwrap()
                .parse()
                .unwrap();
            eprintln!(
                "{name}: smallest effective tool mass along z {m:.3} kg, 1e6 N/m needs substeps >= {needed}"
            );
            let arm2: Box<dyn Arm> = if name == "panda" {
                Box::new(panda(0.0))
            } else {
                Box::new(ur5(0.0))
            };
            assert!(ArmSim::new(arm2, &config(start, Some(plane), needed)).is_ok());
            let arm3: Box<dyn Arm> = if name == "panda" {
                Box::new(panda(0.0))
            } else {
                Box::new(ur5(0.0))
            };
            assert!(ArmSim::new(arm3, &config(start, Some(plane), needed - 1)).is_err());
        }
    }

    #[test]
    fn step_allocates_nothing_after_construction() {
        let arm = panda(0.5);
        let q0 = joints(&PANDA_READY);
        let plane = table_above(&arm, &q0, 1e-4, 1e6, 100.0);
        let mut sim = ArmSim::new(arm, &config(&PANDA_READY, Some(plane), 40)).unwrap();
        assert!(sim.in_contact());
        let tau = sim.arm().gravity_torques(&q0);
        let before = allocations_on_this_thread();
        let mut sink = 0.0;
        for _ in 0..200 {
            sim.step(&tau);
            sink += sim.wrench()[2] + sim.energy_j() + sim.tool_pose().position_m[0];
            sink += sim.arm().terms(&sim.q(), &sim.qd()).mass[(0, 0)];
        }
        let after = allocations_on_this_thread();
        assert!(sink.is_finite());
        assert_eq!(after - before, 0, "allocations in 200 steps");
        // The counter counts this thread's allocations.
        let v = std::hint::black_box(Box::new([1u8; 16]));
        assert!(allocations_on_this_thread() > after && v.len() == 16);
    }
}
