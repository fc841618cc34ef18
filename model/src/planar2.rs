//! The paper's planar two-link arm (Sec. 5, Fig. 3), moving in the vertical y-z plane.
//!
//! Frames and angles (SPEC section 2): the base is at the origin, `z` points up, gravity acts
//! along `-z`; `q1` is the angle of link 1 measured from `+y` towards `+z`, `q2` the angle of
//! link 2 relative to link 1 (same sense). The task coordinates are the tip position
//! `x = [y, z]`:
//!
//! ```text
//! y = l1 cos q1 + l2 cos(q1 + q2)
//! z = l1 sin q1 + l2 sin(q1 + q2)
//! ```
//!
//! The dynamics are the textbook closed form for two rigid links with their centroids on the
//! link axes (e.g. Spong, Hutchinson & Vidyasagar, "Robot Modeling and Control", Sec. 7.4);
//! the unit tests check them against Lagrange's equations built independently from the
//! centroid velocities.

use std::sync::LazyLock;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

// `Arm` is not imported: its `gravity_torques` would clash with `Manipulator`'s in this
// module's tests, which call the planar one.
use crate::arm::{ArmTerms, JointLimits, Joints, MAX_JOINTS, ToolPose};
use crate::{JointVec, Manipulator, Mat, TaskVec};

/// Physical parameters of the two links, as read from the `[..arm]` table of a scenario.
///
/// Index 0 is link 1 (base to elbow), index 1 is link 2 (elbow to tip).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoLinkParams {
    /// Joint-to-joint (or joint-to-tip) length of each link \[m\], > 0.
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub link_length_m: [f64; 2],
    /// Distance of each link's centroid from its proximal joint, along the link \[m\], in
    /// `[0, link_length_m]`.
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub com_m: [f64; 2],
    /// Mass of each link \[kg\], >= 0.
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub mass_kg: [f64; 2],
    /// Moment of inertia of each link about its centroid, normal to the plane [kg m^2], >= 0.
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub inertia_kgm2: [f64; 2],
    /// Magnitude of gravity [m/s^2], >= 0; it acts along `-z`.
    pub gravity_mps2: f64,
}

impl TwoLinkParams {
    /// The arm of the paper's simulation with SPEC's values for what the paper leaves out:
    /// 2 m links, centroids at mid-length, 10 kg each, slender-rod inertia `m l^2 / 12`,
    /// `g = 9.81 m/s^2`.
    pub fn paper() -> Self {
        let length_m = 2.0;
        let mass_kg = 10.0;
        let inertia_kgm2 = mass_kg * length_m * length_m / 12.0;
        Self {
            link_length_m: [length_m; 2],
            com_m: [length_m / 2.0; 2],
            mass_kg: [mass_kg; 2],
            inertia_kgm2: [inertia_kgm2; 2],
            gravity_mps2: 9.81,
        }
    }

    /// Checks every value; the error names the offending key and says what to fix.
    pub fn validate(&self) -> Result<(), ParamsError> {
        for i in 0..2 {
            let l = self.link_length_m[i];
            finite(&format!("link_length_m[{i}]"), l)?;
            if l <= 0.0 {
                return Err(ParamsError::new(
                    format!("link_length_m[{i}]"),
                    format!("must be > 0 m, got {l}; give the link's joint-to-joint length"),
                ));
            }
        }
        for i in 0..2 {
            let c = self.com_m[i];
            let l = self.link_length_m[i];
            finite(&format!("com_m[{i}]"), c)?;
            if !(0.0..=l).contains(&c) {
                return Err(ParamsError::new(
                    format!("com_m[{i}]"),
                    format!(
                        "must lie on the link, in [0, {l}] m (link_length_m[{i}]), got {c}; \
                         give the centroid's distance from the link's proximal joint"
                    ),
                ));
            }
        }
        for i in 0..2 {
            let m = self.mass_kg[i];
            finite(&format!("mass_kg[{i}]"), m)?;
            if m < 0.0 {
                return Err(ParamsError::new(
                    format!("mass_kg[{i}]"),
                    format!("must be >= 0 kg, got {m}"),
                ));
            }
        }
        for i in 0..2 {
            let inertia = self.inertia_kgm2[i];
            finite(&format!("inertia_kgm2[{i}]"), inertia)?;
            if inertia < 0.0 {
                return Err(ParamsError::new(
                    format!("inertia_kgm2[{i}]"),
                    format!(
                        "must be >= 0 kg m^2, got {inertia}; give the inertia about the \
                         link's centroid (a slender rod has m l^2 / 12)"
                    ),
                ));
            }
        }
        finite("gravity_mps2", self.gravity_mps2)?;
        if self.gravity_mps2 < 0.0 {
            return Err(ParamsError::new(
                "gravity_mps2",
                format!(
                    "must be >= 0 m/s^2, got {}; give the magnitude (it acts along -z)",
                    self.gravity_mps2
                ),
            ));
        }
        // Non-negative masses and inertias can still leave M(q) singular (e.g. link 2 with no
        // mass): the dynamics would then have no solution, so reject it here rather than
        // producing NaN in the loop.
        let c = DynCoeffs::new(self);
        if c.d <= 0.0 || c.min_det() <= 0.0 {
            return Err(ParamsError::new(
                "inertia_kgm2",
                "together with mass_kg and com_m gives a singular mass matrix; give each link \
                 some inertia about its joint (mass beyond the joint or a centroid inertia > 0)",
            ));
        }
        Ok(())
    }
}

fn finite(key: &str, value: f64) -> Result<(), ParamsError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ParamsError::new(
            key,
            format!("must be a finite number, got {value}"),
        ))
    }
}

/// An invalid [`TwoLinkParams`] value.
///
/// `Display` starts with the key (relative to the arm's table), so a caller can prefix the
/// table path: `format!("plant.arm.{err}")`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key} {problem}")]
pub struct ParamsError {
    /// The offending key, e.g. `link_length_m[1]`.
    pub key: String,
    /// What is wrong and what to do, e.g. `must be > 0 m, got 0; ...`.
    pub problem: String,
}

impl ParamsError {
    fn new(key: impl Into<String>, problem: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            problem: problem.into(),
        }
    }
}

/// Which of the two inverse-kinematics branches to take.
///
/// With `q2` measured relative to link 1 in the `+y -> +z` sense, [`Elbow::Up`] is the
/// branch with `q2 < 0` (for a tip in front of the base, the elbow sits above the line from
/// base to tip), [`Elbow::Down`] the branch with `q2 > 0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Elbow {
    /// `q2 <= 0`: elbow above the base-tip line (the paper's start pose).
    Up,
    /// `q2 >= 0`: elbow below the base-tip line.
    Down,
}

/// Inverse kinematics has no solution.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The point lies outside the annulus the tip can reach.
    #[error(
        "tip ({y_m}, {z_m}) m is {distance_m} m from the base, outside the reach of the arm \
         ({min_reach_m} m to {max_reach_m} m); move the point within reach"
    )]
    Unreachable {
        /// Requested tip `y` \[m\].
        y_m: f64,
        /// Requested tip `z` \[m\].
        z_m: f64,
        /// Its distance from the base \[m\].
        distance_m: f64,
        /// `|l1 - l2|` \[m\].
        min_reach_m: f64,
        /// `l1 + l2` \[m\].
        max_reach_m: f64,
    },
    /// A coordinate is NaN or infinite.
    #[error("tip ({y_m}, {z_m}) m is not finite; give finite coordinates")]
    NonFinite {
        /// Requested tip `y` \[m\].
        y_m: f64,
        /// Requested tip `z` \[m\].
        z_m: f64,
    },
}

/// Coefficients of the closed-form dynamics, computed once from the parameters.
///
/// `M(q) = [[a + 2 b c2, d + b c2], [d + b c2, d]]`, Coriolis/centrifugal factor
/// `h = b s2`, gravity `g1 = gy1 c1 + gy2 c12`, `g2 = gy2 c12`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct DynCoeffs {
    a: f64,
    b: f64,
    d: f64,
    gy1: f64,
    gy2: f64,
}

impl DynCoeffs {
    fn new(p: &TwoLinkParams) -> Self {
        let [l1, _] = p.link_length_m;
        let [lc1, lc2] = p.com_m;
        let [m1, m2] = p.mass_kg;
        let [i1, i2] = p.inertia_kgm2;
        let g = p.gravity_mps2;
        Self {
            a: m1 * lc1 * lc1 + i1 + i2 + m2 * (l1 * l1 + lc2 * lc2),
            b: m2 * l1 * lc2,
            d: m2 * lc2 * lc2 + i2,
            gy1: (m1 * lc1 + m2 * l1) * g,
            gy2: m2 * lc2 * g,
        }
    }

    /// `min over q2 of det M(q2) = d (a - d) - b^2` (reached at `cos q2 = +-1`).
    fn min_det(&self) -> f64 {
        self.d * (self.a - self.d) - self.b * self.b
    }
}

/// The planar two-link arm: kinematics and rigid-body dynamics (see the module doc for frames).
///
/// Built only through [`TwoLinkPlanar::new`], so every instance has valid parameters and a
/// positive definite mass matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLinkPlanar {
    params: TwoLinkParams,
    coeffs: DynCoeffs,
}

impl TwoLinkPlanar {
    /// Validates the parameters and builds the model.
    pub fn new(params: TwoLinkParams) -> Result<Self, ParamsError> {
        params.validate()?;
        Ok(Self {
            params,
            coeffs: DynCoeffs::new(&params),
        })
    }

    /// The parameters this model was built from.
    pub fn params(&self) -> &TwoLinkParams {
        &self.params
    }

    /// Joint angles that put the tip at `tip_m = [y, z]` on the chosen elbow branch.
    ///
    /// `q1` is returned in `(-pi, pi]`, `q2` in `[-pi, pi]`. Points a hair (1e-12 relative)
    /// outside the reachable annulus are snapped onto it so that the boundary itself is
    /// reachable despite rounding.
    pub fn inverse_kinematics(
        &self,
        tip_m: [f64; 2],
        elbow: Elbow,
    ) -> Result<JointVec<2>, IkError> {
        let [y_m, z_m] = tip_m;
        if !(y_m.is_finite() && z_m.is_finite()) {
            return Err(IkError::NonFinite { y_m, z_m });
        }
        let [l1, l2] = self.params.link_length_m;
        let r2 = y_m * y_m + z_m * z_m;
        // Law of cosines for the elbow angle.
        let cos_q2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        const SNAP: f64 = 1e-12;
        if cos_q2.abs() > 1.0 + SNAP {
            return Err(IkError::Unreachable {
                y_m,
                z_m,
                distance_m: r2.sqrt(),
                min_reach_m: (l1 - l2).abs(),
                max_reach_m: l1 + l2,
            });
        }
        let q2_abs = cos_q2.clamp(-1.0, 1.0).acos();
        let q2 = match elbow {
            Elbow::Up => -q2_abs,
            Elbow::Down => q2_abs,
        };
        let q1 = wrap_pi(z_m.atan2(y_m) - (l2 * q2.sin()).atan2(l1 + l2 * q2.cos()));
        Ok(JointVec::<2>::new(q1, q2))
    }

    /// The smallest effective mass the tip can present along any task direction, over all
    /// configurations \[kg\]: `min over q, |n| = 1 of 1 / (n^T J M^-1 J^T n)`.
    ///
    /// Used to bound the natural frequency `sqrt(K_E / m)` of a stiff contact, and with it the
    /// integration step. Because `J(q1, q2) = R(q1) J(0, q2)` and `M` depends on `q2` only,
    /// the minimum is taken over `q2` alone, on a 0.1-degree grid (an estimate of the true
    /// minimum, accurate to well under a percent for smooth arms; callers keep a margin).
    pub fn min_tip_mass_kg(&self) -> f64 {
        const SAMPLES: usize = 3600;
        let mut max_mobility = 0.0_f64;
        for i in 0..=SAMPLES {
            let q2 =
                -core::f64::consts::PI + 2.0 * core::f64::consts::PI * i as f64 / SAMPLES as f64;
            let q = JointVec::<2>::new(0.0, q2);
            let j = self.jacobian(&q);
            let Some(m_inv) = self.mass_matrix(&q).try_inverse() else {
                continue;
            };
            // Task-space mobility J M^-1 J^T; its largest eigenvalue is the inverse of the
            // smallest effective mass at this pose.
            let mobility = j * m_inv * j.transpose();
            let half_trace = 0.5 * (mobility[(0, 0)] + mobility[(1, 1)]);
            let det = mobility.determinant();
            let lambda_max = half_trace + (half_trace * half_trace - det).max(0.0).sqrt();
            max_mobility = max_mobility.max(lambda_max);
        }
        if max_mobility > 0.0 {
            1.0 / max_mobility
        } else {
            f64::INFINITY
        }
    }
}

/// Wraps an angle into `(-pi, pi]`.
fn wrap_pi(angle_rad: f64) -> f64 {
    use core::f64::consts::{PI, TAU};
    let mut a = angle_rad % TAU;
    if a > PI {
        a -= TAU;
    } else if a <= -PI {
        a += TAU;
    }
    a
}

impl Manipulator<2> for TwoLinkPlanar {
    fn forward_kinematics(&self, q_rad: &JointVec<2>) -> TaskVec<2> {
        let [l1, l2] = self.params.link_length_m;
        let (s1, c1) = q_rad[0].sin_cos();
        let (s12, c12) = (q_rad[0] + q_rad[1]).sin_cos();
        TaskVec::<2>::new(l1 * c1 + l2 * c12, l1 * s1 + l2 * s12)
    }

    fn jacobian(&self, q_rad: &JointVec<2>) -> Mat<2> {
        let [l1, l2] = self.params.link_length_m;
        let (s1, c1) = q_rad[0].sin_cos();
        let (s12, c12) = (q_rad[0] + q_rad[1]).sin_cos();
        Mat::<2>::new(-l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12)
    }

    fn jacobian_dot_qd(&self, q_rad: &JointVec<2>, qd_rad_s: &JointVec<2>) -> TaskVec<2> {
        let [l1, l2] = self.params.link_length_m;
        let (s1, c1) = q_rad[0].sin_cos();
        let (s12, c12) = (q_rad[0] + q_rad[1]).sin_cos();
        let w1 = qd_rad_s[0];
        let w12 = qd_rad_s[0] + qd_rad_s[1];
        // Centripetal acceleration of the two link vectors, each pointing back along itself.
        TaskVec::<2>::new(
            -l1 * c1 * w1 * w1 - l2 * c12 * w12 * w12,
            -l1 * s1 * w1 * w1 - l2 * s12 * w12 * w12,
        )
    }

    fn mass_matrix(&self, q_rad: &JointVec<2>) -> Mat<2> {
        let DynCoeffs { a, b, d, .. } = self.coeffs;
        let c2 = q_rad[1].cos();
        let m12 = d + b * c2;
        Mat::<2>::new(a + 2.0 * b * c2, m12, m12, d)
    }

    fn bias_forces(&self, q_rad: &JointVec<2>, qd_rad_s: &JointVec<2>) -> JointVec<2> {
        let DynCoeffs { b, gy1, gy2, .. } = self.coeffs;
        let c1 = q_rad[0].cos();
        let c12 = (q_rad[0] + q_rad[1]).cos();
        let h = b * q_rad[1].sin();
        let (w1, w2) = (qd_rad_s[0], qd_rad_s[1]);
        JointVec::<2>::new(
            -h * (2.0 * w1 * w2 + w2 * w2) + gy1 * c1 + gy2 * c12,
            h * w1 * w1 + gy2 * c12,
        )
    }

    fn energy(&self, q_rad: &JointVec<2>, qd_rad_s: &JointVec<2>) -> f64 {
        let DynCoeffs { gy1, gy2, .. } = self.coeffs;
        let kinetic_j = 0.5 * qd_rad_s.dot(&(self.mass_matrix(q_rad) * qd_rad_s));
        // Potential of the centroid heights; gy1, gy2 are exactly the g * (mass * lever) sums.
        let potential_j = gy1 * q_rad[0].sin() + gy2 * (q_rad[0] + q_rad[1]).sin();
        kinetic_j + potential_j
    }
}

/// Joint names of the planar arm as an [`crate::arm::Arm`], those of `models/paper_two_link/two_link.urdf`.
static PLANAR_JOINT_NAMES: LazyLock<[String; 2]> =
    LazyLock::new(|| ["joint1".to_string(), "joint2".to_string()]);
static PLANAR_LINK_NAMES: LazyLock<[String; 2]> =
    LazyLock::new(|| ["link1".to_string(), "link2".to_string()]);

/// Rotation about world `x` by `angle_rad` (the planar arm's joints turn +y towards +z).
fn rot_x(angle_rad: f64) -> Matrix3<f64> {
    let (s, c) = angle_rad.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

fn planar(q: &Joints) -> JointVec<2> {
    JointVec::<2>::new(q[0], q[1])
}

/// The planar arm as the 3-D arm it is: it moves in the world y-z plane, both joint axes along
/// +x, the tool frame at the tip turned about x by `q1 + q2`. Task rows y and z of the 6-D
/// Jacobian are the planar 2x2 Jacobian, the angular x row is `[1, 1]`; every number comes
/// from the closed forms of [`Manipulator`], so both views agree exactly.
impl crate::arm::Arm for TwoLinkPlanar {
    fn dof(&self) -> usize {
        2
    }

    fn joint_names(&self) -> &[String] {
        &PLANAR_JOINT_NAMES[..]
    }

    fn limits(&self) -> JointLimits {
        let mut limits = JointLimits::unlimited();
        for i in 2..MAX_JOINTS {
            limits.lower[i] = 0.0;
            limits.upper[i] = 0.0;
            limits.velocity[i] = 0.0;
            limits.effort[i] = 0.0;
        }
        limits
    }

    fn terms(&self, q: &Joints, qd: &Joints) -> ArmTerms {
        let (q2, qd2) = (planar(q), planar(qd));
        let j = self.jacobian(&q2);
        let jdqd = self.jacobian_dot_qd(&q2, &qd2);
        let m = self.mass_matrix(&q2);
        let bias = self.bias_forces(&q2, &qd2);
        let gravity = Manipulator::gravity_torques(self, &q2);
        let mut out = ArmTerms::zeroed();
        out.tool = crate::arm::Arm::tool_pose(self, q);
        for c in 0..2 {
            out.jacobian[(1, c)] = j[(0, c)];
            out.jacobian[(2, c)] = j[(1, c)];
            out.jacobian[(3, c)] = 1.0;
            out.bias[c] = bias[c];
            out.gravity[c] = gravity[c];
            for r in 0..2 {
                out.mass[(r, c)] = m[(r, c)];
            }
        }
        out.jdot_qd[1] = jdqd[0];
        out.jdot_qd[2] = jdqd[1];
        out
    }

    fn tool_pose(&self, q: &Joints) -> ToolPose {
        let x = self.forward_kinematics(&planar(q));
        ToolPose {
            position_m: Vector3::new(0.0, x[0], x[1]),
            rotation: rot_x(q[0] + q[1]),
        }
    }

    fn gravity_torques(&self, q: &Joints) -> Joints {
        let g = Manipulator::gravity_torques(self, &planar(q));
        let mut out = Joints::zeros();
        out[0] = g[0];
        out[1] = g[1];
        out
    }

    fn potential_energy_j(&self, q: &Joints) -> f64 {
        self.energy(&planar(q), &JointVec::<2>::zeros())
    }

    fn link_names(&self) -> &[String] {
        &PLANAR_LINK_NAMES[..]
    }

    /// Link 1 turns about x at the origin; link 2 at the elbow, `l1` along link 1's +y.
    fn link_poses(&self, q: &Joints, out: &mut [ToolPose; MAX_JOINTS]) {
        let l1 = self.params.link_length_m[0];
        let (s1, c1) = q[0].sin_cos();
        out[0] = ToolPose {
            position_m: Vector3::zeros(),
            rotation: rot_x(q[0]),
        };
        out[1] = ToolPose {
            position_m: Vector3::new(0.0, l1 * c1, l1 * s1),
            rotation: rot_x(q[0] + q[1]),
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> TwoLinkPlanar {
        TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap()
    }

    /// A lopsided arm so that symmetric mistakes (l1 vs l2, m1 vs m2) cannot cancel.
    fn odd_arm() -> TwoLinkPlanar {
        TwoLinkPlanar::new(TwoLinkParams {
            link_length_m: [1.3, 0.7],
            com_m: [0.4, 0.55],
            mass_kg: [7.0, 2.5],
            inertia_kgm2: [0.9, 0.2],
            gravity_mps2: 9.81,
        })
        .unwrap()
    }

    fn poses() -> Vec<JointVec<2>> {
        vec![
            JointVec::<2>::new(0.3, -0.7),
            JointVec::<2>::new(1.03, -2.07),
            JointVec::<2>::new(-2.1, 0.4),
            JointVec::<2>::new(2.9, 3.0),
            JointVec::<2>::new(0.0, 0.0),
        ]
    }

    fn rates() -> Vec<JointVec<2>> {
        vec![
            JointVec::<2>::new(0.5, -1.2),
            JointVec::<2>::new(-2.0, 0.3),
            JointVec::<2>::new(0.0, 1.7),
        ]
    }

    fn unit(i: usize) -> JointVec<2> {
        let mut e = JointVec::<2>::zeros();
        e[i] = 1.0;
        e
    }

    /// Independent Lagrangian `T - V` from the centroid velocities and heights, written
    /// without using `mass_matrix` or `bias_forces`.
    fn lagrangian(arm: &TwoLinkPlanar, q: &JointVec<2>, qd: &JointVec<2>) -> f64 {
        let p = arm.params();
        let [l1, _] = p.link_length_m;
        let [lc1, lc2] = p.com_m;
        let [m1, m2] = p.mass_kg;
        let [i1, i2] = p.inertia_kgm2;
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        let (w1, w12) = (qd[0], qd[0] + qd[1]);
        // Centroid velocities: each link vector rotates at its absolute angular rate.
        let v1 = [-lc1 * s1 * w1, lc1 * c1 * w1];
        let v2 = [
            -l1 * s1 * w1 - lc2 * s12 * w12,
            l1 * c1 * w1 + lc2 * c12 * w12,
        ];
        let kinetic = 0.5 * m1 * (v1[0] * v1[0] + v1[1] * v1[1])
            + 0.5 * m2 * (v2[0] * v2[0] + v2[1] * v2[1])
            + 0.5 * i1 * w1 * w1
            + 0.5 * i2 * w12 * w12;
        let z1 = lc1 * s1;
        let z2 = l1 * s1 + lc2 * s12;
        let potential = p.gravity_mps2 * (m1 * z1 + m2 * z2);
        kinetic - potential
    }

    #[test]
    fn jacobian_matches_finite_difference_of_fk() {
        for arm in [arm(), odd_arm()] {
            for q in poses() {
                let j = arm.jacobian(&q);
                let h = 1e-6;
                for col in 0..2 {
                    let e = unit(col) * h;
                    let fd = (arm.forward_kinematics(&(q + e)) - arm.forward_kinematics(&(q - e)))
                        / (2.0 * h);
                    for row in 0..2 {
                        assert!(
                            (j[(row, col)] - fd[row]).abs() < 1e-8,
                            "J[{row},{col}] = {} vs fd {} at q = {q:?}",
                            j[(row, col)],
                            fd[row]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn jacobian_dot_qd_matches_finite_difference_along_motion() {
        for arm in [arm(), odd_arm()] {
            for q in poses() {
                for qd in rates() {
                    let h = 1e-6;
                    let jdot =
                        (arm.jacobian(&(q + qd * h)) - arm.jacobian(&(q - qd * h))) / (2.0 * h);
                    let fd = jdot * qd;
                    let got = arm.jacobian_dot_qd(&q, &qd);
                    assert!((got - fd).norm() < 1e-7, "{got:?} vs {fd:?}");
                }
            }
        }
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite() {
        for arm in [arm(), odd_arm()] {
            for i in 0..=360 {
                let q2 = -std::f64::consts::PI + std::f64::consts::PI * i as f64 / 180.0;
                let m = arm.mass_matrix(&JointVec::<2>::new(0.7, q2));
                assert_eq!(m[(0, 1)], m[(1, 0)]);
                assert!(
                    m[(0, 0)] > 0.0 && m.determinant() > 0.0,
                    "M = {m:?} at q2 = {q2}"
                );
            }
        }
    }

    #[test]
    fn kinetic_energy_matches_independent_centroid_derivation() {
        for arm in [arm(), odd_arm()] {
            for q in poses() {
                for qd in rates() {
                    let zero = JointVec::<2>::zeros();
                    let t_model = arm.energy(&q, &qd) - arm.energy(&q, &zero);
                    let t_indep = lagrangian(&arm, &q, &qd) - lagrangian(&arm, &q, &zero);
                    assert!((t_model - t_indep).abs() < 1e-10 * (1.0 + t_indep.abs()));
                    // And the potential, via the Lagrangian at rest (L = -V).
                    let v_model = arm.energy(&q, &zero);
                    let v_indep = -lagrangian(&arm, &q, &zero);
                    assert!((v_model - v_indep).abs() < 1e-10 * (1.0 + v_indep.abs()));
                }
            }
        }
    }

    /// `d/dt (dL/dqd) - dL/dq = tau` with `tau = M qdd + v` from the model, all derivatives of
    /// the independent Lagrangian taken by finite differences.
    #[test]
    fn dynamics_satisfy_lagrange_equations() {
        let qdds = [JointVec::<2>::new(1.5, -3.0), JointVec::<2>::new(-0.4, 0.0)];
        for arm in [arm(), odd_arm()] {
            for q in poses() {
                for qd in rates() {
                    for qdd in qdds {
                        let tau = arm.mass_matrix(&q) * qdd + arm.bias_forces(&q, &qd);
                        // L is quadratic in qd, so a central difference with any step is exact
                        // up to rounding; a unit step keeps rounding tiny.
                        let momentum = |q: &JointVec<2>, qd: &JointVec<2>| {
                            JointVec::<2>::from_fn(|i, _| {
                                (lagrangian(&arm, q, &(qd + unit(i)))
                                    - lagrangian(&arm, q, &(qd - unit(i))))
                                    / 2.0
                            })
                        };
                        // Momentum along q(t) = q + qd t + qdd t^2 / 2; 4th-order central
                        // difference in t.
                        let at =
                            |t: f64| momentum(&(q + qd * t + qdd * (0.5 * t * t)), &(qd + qdd * t));
                        let ht = 1e-3;
                        let dp_dt = (at(-2.0 * ht) - at(-ht) * 8.0 + at(ht) * 8.0 - at(2.0 * ht))
                            / (12.0 * ht);
                        let hq = 1e-5;
                        let dl_dq = JointVec::<2>::from_fn(|i, _| {
                            (lagrangian(&arm, &(q + unit(i) * hq), &qd)
                                - lagrangian(&arm, &(q - unit(i) * hq), &qd))
                                / (2.0 * hq)
                        });
                        let residual = dp_dt - dl_dq - tau;
                        assert!(
                            residual.norm() < 1e-6 * (1.0 + tau.norm()),
                            "residual {residual:?} for tau {tau:?} at q {q:?} qd {qd:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gravity_torques_are_potential_gradient() {
        let arm = arm();
        let zero = JointVec::<2>::zeros();
        for q in poses() {
            let h = 1e-6;
            let fd = JointVec::<2>::from_fn(|i, _| {
                (arm.energy(&(q + unit(i) * h), &zero) - arm.energy(&(q - unit(i) * h), &zero))
                    / (2.0 * h)
            });
            assert!((arm.gravity_torques(&q) - fd).norm() < 1e-6);
        }
    }

    #[test]
    fn inverse_kinematics_round_trips_on_both_branches() {
        for arm in [arm(), odd_arm()] {
            let reach = arm.params().link_length_m[0] + arm.params().link_length_m[1];
            for tip in [
                [2.05, 0.002],
                [2.95, -0.01],
                [-0.3, 0.8],
                [0.5 * reach, -0.5 * reach],
                [0.0, 0.99 * reach],
            ] {
                for elbow in [Elbow::Up, Elbow::Down] {
                    let Ok(q) = arm.inverse_kinematics(tip, elbow) else {
                        continue; // the odd arm has a hole around the base
                    };
                    let x = arm.forward_kinematics(&q);
                    assert!((x[0] - tip[0]).abs() < 1e-12 && (x[1] - tip[1]).abs() < 1e-12);
                    match elbow {
                        Elbow::Up => assert!(q[1] <= 0.0),
                        Elbow::Down => assert!(q[1] >= 0.0),
                    }
                }
            }
        }
    }

    #[test]
    fn inverse_kinematics_elbow_up_gives_negative_q2_at_paper_start() {
        let q = arm().inverse_kinematics([2.05, 0.002], Elbow::Up).unwrap();
        assert!(q[1] < 0.0, "q = {q:?}");
        // Elbow up: the elbow is above the tip.
        let elbow_z = 2.0 * q[0].sin();
        assert!(elbow_z > 0.002);
    }

    #[test]
    fn inverse_kinematics_rejects_unreachable_with_reach_in_message() {
        let err = arm().inverse_kinematics([4.5, 0.0], Elbow::Up).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("4.5") && msg.contains("0 m to 4 m"), "{msg}");
        let err = odd_arm()
            .inverse_kinematics([0.1, 0.0], Elbow::Up)
            .unwrap_err();
        assert!(matches!(err, IkError::Unreachable { .. }));
        assert!(
            arm()
                .inverse_kinematics([f64::NAN, 0.0], Elbow::Up)
                .is_err()
        );
        // The boundary itself is reachable.
        let q = arm().inverse_kinematics([4.0, 0.0], Elbow::Down).unwrap();
        assert!(q[1].abs() < 1e-6);
    }

    #[test]
    fn validate_names_the_key() {
        let mut p = TwoLinkParams::paper();
        p.link_length_m[1] = 0.0;
        let msg = p.validate().unwrap_err().to_string();
        assert!(
            msg.starts_with("link_length_m[1] must be > 0 m, got 0"),
            "{msg}"
        );

        let mut p = TwoLinkParams::paper();
        p.com_m[0] = 2.5;
        assert_eq!(p.validate().unwrap_err().key, "com_m[0]");

        let mut p = TwoLinkParams::paper();
        p.mass_kg[1] = -1.0;
        assert_eq!(p.validate().unwrap_err().key, "mass_kg[1]");

        let mut p = TwoLinkParams::paper();
        p.inertia_kgm2[0] = f64::NAN;
        let err = p.validate().unwrap_err();
        assert_eq!(err.key, "inertia_kgm2[0]");
        assert!(err.problem.contains("finite"));

        let mut p = TwoLinkParams::paper();
        p.gravity_mps2 = f64::INFINITY;
        assert_eq!(p.validate().unwrap_err().key, "gravity_mps2");

        let mut p = TwoLinkParams::paper();
        p.mass_kg[1] = 0.0;
        p.inertia_kgm2[1] = 0.0;
        assert!(TwoLinkPlanar::new(p).is_err());
    }

    #[test]
    fn paper_params_have_spec_values() {
        let p = TwoLinkParams::paper();
        assert_eq!(p.link_length_m, [2.0, 2.0]);
        assert_eq!(p.com_m, [1.0, 1.0]);
        assert_eq!(p.mass_kg, [10.0, 10.0]);
        assert!((p.inertia_kgm2[0] - 40.0 / 12.0).abs() < 1e-15);
        assert_eq!(p.gravity_mps2, 9.81);
        assert!(p.validate().is_ok());
    }

    #[test]
    fn min_tip_mass_bounds_the_effective_mass_at_sampled_poses() {
        let arm = arm();
        let m_min = arm.min_tip_mass_kg();
        // Paper arm: the minimum is at the stretched pose, normal to the arm: 35/12 kg.
        assert!((m_min - 35.0 / 12.0).abs() < 1e-9, "{m_min}");
        for q in poses() {
            let j = arm.jacobian(&q);
            let m_inv = arm.mass_matrix(&q).try_inverse().unwrap();
            for n in [[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]] {
                let n = TaskVec::<2>::new(n[0], n[1]);
                let m_eff = 1.0 / (n.transpose() * j * m_inv * j.transpose() * n)[(0, 0)];
                assert!(m_eff >= m_min * (1.0 - 1e-9));
            }
        }
    }

    #[test]
    fn elbow_serde_is_lowercase() {
        use serde::de::IntoDeserializer;
        use serde::de::value::{Error, StrDeserializer};
        let up: StrDeserializer<'_, Error> = "up".into_deserializer();
        assert_eq!(Elbow::deserialize(up).unwrap(), Elbow::Up);
        let down: StrDeserializer<'_, Error> = "down".into_deserializer();
        assert_eq!(Elbow::deserialize(down).unwrap(), Elbow::Down);
        let bad: StrDeserializer<'_, Error> = "Up".into_deserializer();
        assert!(Elbow::deserialize(bad).is_err());
    }
}
