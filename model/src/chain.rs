//! Kinematics and rigid-body dynamics of a serial chain, all in world coordinates.
//!
//! Every spatial quantity is expressed in world axes at the world origin (Featherstone's
//! notation, angular part first internally): a joint's motion subspace is `S = [u; p x u]`
//! for a revolute joint with world axis `u` through the point `p`, `S = [0; u]` for a
//! prismatic one. In these coordinates the composite inertia of a subtree is a plain sum and
//! `Sdot qd = v x (S qd)`, so one forward pass (poses, velocities, velocity-product
//! accelerations, body forces) and one backward pass (composite inertias and forces) give
//! the mass matrix (CRBA), the bias forces and gravity (RNEA), the tool Jacobian and
//! `Jdot qd`, with no coordinate transforms between bodies.
//!
//! A rigid body's spatial inertia about the world origin is stored as `(m, h = m c, I_O)`
//! (mass, first moment, rotational inertia about the origin), which adds component-wise.
//! Nothing here allocates: every array has [`MAX_JOINTS`] entries, of which `dof` are used.

use nalgebra::{Matrix3, Vector3};

use crate::arm::{ArmTerms, JointMatrix, Joints, MAX_JOINTS, ToolPose, Vec6};

/// How a joint moves its body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum JointKind {
    /// Rotation about the axis (URDF `revolute` and `continuous`).
    Revolute,
    /// Translation along the axis.
    Prismatic,
}

/// One moving joint and the rigid body it moves (its child link with everything fixed or
/// locked to it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Body {
    pub kind: JointKind,
    /// Rotation of the joint frame at `q = 0` in the previous body's frame (for the first
    /// body: in the world).
    pub rot_in_parent: Matrix3<f64>,
    /// Origin of the joint frame in the previous body's frame \[m\].
    pub pos_in_parent_m: Vector3<f64>,
    /// Unit joint axis in the body's own (joint) frame.
    pub axis: Vector3<f64>,
    /// Mass \[kg\].
    pub mass_kg: f64,
    /// Centre of mass in the body frame \[m\].
    pub com_m: Vector3<f64>,
    /// Rotational inertia about the centre of mass, body axes [kg m^2].
    pub inertia_com_kgm2: Matrix3<f64>,
}

impl Body {
    /// A massless revolute body at the origin (filler for unused entries).
    pub fn unused() -> Body {
        Body {
            kind: JointKind::Revolute,
            rot_in_parent: Matrix3::identity(),
            pos_in_parent_m: Vector3::zeros(),
            axis: Vector3::z(),
            mass_kg: 0.0,
            com_m: Vector3::zeros(),
            inertia_com_kgm2: Matrix3::zeros(),
        }
    }
}

/// A serial chain of up to [`MAX_JOINTS`] bodies with a tool frame on the last one.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Chain {
    pub dof: usize,
    pub bodies: [Body; MAX_JOINTS],
    /// Tool frame in the last body's frame.
    pub tool_rot_in_last: Matrix3<f64>,
    /// Tool origin in the last body's frame \[m\].
    pub tool_pos_in_last_m: Vector3<f64>,
    /// Gravitational acceleration, world axes [m/s^2].
    pub gravity_mps2: Vector3<f64>,
    /// Rotor inertia added to `M`'s diagonal [kg m^2 or kg].
    pub armature: Joints,
    /// Viscous friction, `bias += friction * qd` [N m s/rad or N s/m].
    pub friction: Joints,
}

/// Spatial inertia about the world origin: mass, first moment `m c`, inertia about the origin.
#[derive(Debug, Clone, Copy)]
struct Inertia {
    m: f64,
    h: Vector3<f64>,
    i: Matrix3<f64>,
}

impl Inertia {
    fn zero() -> Inertia {
        Inertia {
            m: 0.0,
            h: Vector3::zeros(),
            i: Matrix3::zeros(),
        }
    }

    fn add(&mut self, other: &Inertia) {
        self.m += other.m;
        self.h += other.h;
        self.i += other.i;
    }

    /// `I [w; v]`: the momentum `[moment about the origin; linear]` of a motion `[w; v]`.
    #[inline(always)]
    fn apply(&self, w: &Vector3<f64>, v: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        (self.i * w + self.h.cross(v), v * self.m - self.h.cross(w))
    }
}

/// World poses of the bodies and the tool at one configuration.
struct Frames {
    /// `world_from_body` rotation of each body.
    rot: [Matrix3<f64>; MAX_JOINTS],
    /// Origin of each body's joint frame, world \[m\].
    pos: [Vector3<f64>; MAX_JOINTS],
    /// Joint axis, world (unit).
    axis: [Vector3<f64>; MAX_JOINTS],
    tool: ToolPose,
}

/// `I + sin(a) [u]x + (1 - cos(a)) [u]x^2`: rotation by `a` about the unit axis `u`.
#[inline(always)]
fn axis_angle(u: &Vector3<f64>, angle_rad: f64) -> Matrix3<f64> {
    let (s, c) = angle_rad.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (u[0], u[1], u[2]);
    Matrix3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

/// `|c|^2 I - c c^T`: the inertia of a unit point mass at `c` about the origin.
#[inline(always)]
fn point_inertia(c: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() * c.norm_squared() - c * c.transpose()
}

impl Chain {
    fn frames(&self, q: &Joints) -> Frames {
        let mut f = Frames {
            rot: [Matrix3::identity(); MAX_JOINTS],
            pos: [Vector3::zeros(); MAX_JOINTS],
            axis: [Vector3::zeros(); MAX_JOINTS],
            tool: ToolPose::identity(),
        };
        let mut rot_prev = Matrix3::identity();
        let mut pos_prev = Vector3::zeros();
        for i in 0..self.dof {
            let b = &self.bodies[i];
            let rot_joint = rot_prev * b.rot_in_parent;
            let u = rot_joint * b.axis;
            let mut pos = pos_prev + rot_prev * b.pos_in_parent_m;
            let rot = match b.kind {
                // Rotating about the world axis after the fixed placement equals rotating
                // about the body axis before it: R(u, q) R0 = R0 R(a, q).
                JointKind::Revolute => axis_angle(&u, q[i]) * rot_joint,
                JointKind::Prismatic => {
                    pos += u * q[i];
                    rot_joint
                }
            };
            f.rot[i] = rot;
            f.pos[i] = pos;
            f.axis[i] = u;
            rot_prev = rot;
            pos_prev = pos;
        }
        f.tool = ToolPose {
            position_m: pos_prev + rot_prev * self.tool_pos_in_last_m,
            rotation: rot_prev * self.tool_rot_in_last,
        };
        f
    }

    /// Motion subspace of joint `i`, `(angular, linear at the world origin)`.
    #[inline(always)]
    fn subspace(&self, f: &Frames, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        let u = f.axis[i];
        match self.bodies[i].kind {
            JointKind::Revolute => (u, f.pos[i].cross(&u)),
            JointKind::Prismatic => (Vector3::zeros(), u),
        }
    }

    /// Spatial inertia of body `i` about the world origin.
    #[inline(always)]
    fn world_inertia(&self, f: &Frames, i: usize) -> Inertia {
        let b = &self.bodies[i];
        let r = &f.rot[i];
        let c = f.pos[i] + r * b.com_m;
        Inertia {
            m: b.mass_kg,
            h: c * b.mass_kg,
            i: r * b.inertia_com_kgm2 * r.transpose() + point_inertia(&c) * b.mass_kg,
        }
    }

    pub fn tool_pose(&self, q: &Joints) -> ToolPose {
        self.frames(q).tool
    }

    /// `world_from_body` of each body (its joint frame moved by `q`), in `out[..dof]`.
    pub fn link_poses(&self, q: &Joints, out: &mut [ToolPose; MAX_JOINTS]) {
        let f = self.frames(q);
        for (i, o) in out.iter_mut().enumerate().take(self.dof) {
            *o = ToolPose {
                position_m: f.pos[i],
                rotation: f.rot[i],
            };
        }
    }

    pub fn terms(&self, q: &Joints, qd: &Joints) -> ArmTerms {
        let n = self.dof;
        let f = self.frames(q);
        let p_tool = f.tool.position_m;
        let mut out = ArmTerms::zeroed();
        out.tool = f.tool;

        let mut s_w = [Vector3::zeros(); MAX_JOINTS];
        let mut s_v = [Vector3::zeros(); MAX_JOINTS];
        let mut inertia = [Inertia::zero(); MAX_JOINTS];
        let mut force_n = [Vector3::zeros(); MAX_JOINTS];
        let mut force_f = [Vector3::zeros(); MAX_JOINTS];

        // Forward: velocity v, velocity-product acceleration a (qdd = 0, no gravity) and the
        // force f = I a + v x* (I v) each body needs.
        let (mut v_w, mut v_v) = (Vector3::zeros(), Vector3::zeros());
        let (mut a_w, mut a_v) = (Vector3::zeros(), Vector3::zeros());
        for i in 0..n {
            let (sw, sv) = self.subspace(&f, i);
            s_w[i] = sw;
            s_v[i] = sv;
            // Jacobian column: the velocity of the tool origin, linear rows first.
            let lin = sv + sw.cross(&p_tool);
            out.jacobian.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            out.jacobian.fixed_view_mut::<3, 1>(3, i).copy_from(&sw);

            let (jw, jv) = (sw * qd[i], sv * qd[i]);
            v_w += jw;
            v_v += jv;
            // Sdot qd = v x (S qd), motion cross product.
            a_w += v_w.cross(&jw);
            a_v += v_w.cross(&jv) + v_v.cross(&jw);

            let inert = self.world_inertia(&f, i);
            let (hn, hf) = inert.apply(&v_w, &v_v);
            let (an, af) = inert.apply(&a_w, &a_v);
            // v x* (I v), force cross product.
            force_n[i] = an + v_w.cross(&hn) + v_v.cross(&hf);
            force_f[i] = af + v_w.cross(&hf);
            inertia[i] = inert;
        }

        // Jdot qd: classical acceleration of the tool origin from the last body's spatial
        // acceleration (a_w, a_v at the world origin): a = a_v + a_w x p + w x (v + w x p).
        if n > 0 {
            let v_tool = v_v + v_w.cross(&p_tool);
            let lin = a_v + a_w.cross(&p_tool) + v_w.cross(&v_tool);
            out.jdot_qd = Vec6::new(lin[0], lin[1], lin[2], a_w[0], a_w[1], a_w[2]);
        }

        // Backward: composite inertia (CRBA) and composite force (RNEA).
        let minus_g = -self.gravity_mps2;
        let mut composite = Inertia::zero();
        let (mut sum_n, mut sum_f) = (Vector3::zeros(), Vector3::zeros());
        for i in (0..n).rev() {
            composite.add(&inertia[i]);
            sum_n += force_n[i];
            sum_f += force_f[i];
            let coriolis = s_w[i].dot(&sum_n) + s_v[i].dot(&sum_f);
            // Gravity as a base acceleration of -g acting on the composite body.
            let g_n = composite.h.cross(&minus_g);
            let g_f = minus_g * composite.m;
            let gravity = s_w[i].dot(&g_n) + s_v[i].dot(&g_f);
            out.gravity[i] = gravity;
            out.bias[i] = coriolis + gravity + self.friction[i] * qd[i];

            let (fn_, ff) = composite.apply(&s_w[i], &s_v[i]);
            for j in 0..=i {
                let m_ji = s_w[j].dot(&fn_) + s_v[j].dot(&ff);
                out.mass[(j, i)] = m_ji;
                out.mass[(i, j)] = m_ji;
            }
            out.mass[(i, i)] += self.armature[i];
        }
        out
    }

    pub fn gravity_torques(&self, q: &Joints) -> Joints {
        let f = self.frames(q);
        let minus_g = -self.gravity_mps2;
        let mut out = Joints::zeros();
        let mut m = 0.0;
        let mut h = Vector3::zeros();
        for i in (0..self.dof).rev() {
            let b = &self.bodies[i];
            let c = f.pos[i] + f.rot[i] * b.com_m;
            m += b.mass_kg;
            h += c * b.mass_kg;
            let (sw, sv) = self.subspace(&f, i);
            out[i] = sw.dot(&h.cross(&minus_g)) + sv.dot(&(minus_g * m));
        }
        out
    }

    pub fn potential_energy_j(&self, q: &Joints) -> f64 {
        let f = self.frames(q);
        (0..self.dof)
            .map(|i| {
                let b = &self.bodies[i];
                -b.mass_kg * self.gravity_mps2.dot(&(f.pos[i] + f.rot[i] * b.com_m))
            })
            .sum()
    }

    /// The mass matrix alone (for checks at load time).
    pub fn mass_matrix(&self, q: &Joints) -> JointMatrix {
        self.terms(q, &Joints::zeros()).mass
    }
}
