//! Serial arms loaded from URDF files: [`UrdfArmConfig`] (the scenario's arm table),
//! [`UrdfArm::load`], and the [`Arm`] implementation the control law and the plant call.
//!
//! What the loader builds from the URDF (parsed with `urdf-rs`; `<visual>` and `<collision>`
//! are ignored, so mesh files need not exist):
//!
//! - The chain is the path of joints from `base_link` down to `tool_link`. Its `revolute`,
//!   `continuous` and `prismatic` joints are the arm's joints, in path order (at most
//!   [`MAX_JOINTS`]); its `fixed` joints are folded away (frame offsets combined, the child
//!   link's inertia added to its parent's).
//! - Links that hang off the chain (a gripper's fingers, a sensor on its own joint) are locked
//!   at joint position 0, whatever their joint type, and folded into the chain link they
//!   attach to, so their mass counts. Pinocchio's `buildReducedModel` with those joints
//!   locked at 0 gives the same model (that is how the golden values are made).
//! - Links not below `base_link` (the base itself, things fixed to it, links above it) are
//!   ground and carry no dynamics. Joints between the URDF root and `base_link` are taken at
//!   position 0: the world frame is the URDF root's frame (SPEC section 6), moved by the
//!   optional `base_xyz_m` / `base_rpy_rad` mount.
//! - The tool frame is `tool_link`'s frame. Joint limits come from `<limit>` (a `continuous`
//!   joint has no position limits; a missing or zero velocity or effort limit is infinite).
//!   The URDF's `<dynamics damping friction>` are not used: give friction in the config.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Cholesky, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::arm::{Arm, ArmTerms, JointLimits, Joints, MAX_JOINTS, ToolPose};
use crate::chain::{Body, Chain, JointKind};

/// The arm table of a scenario: which URDF, which chain in it, and what the URDF lacks.
///
/// Arrays indexed by joint follow the chain's order from base to tool, and are either empty
/// (the default for every joint) or exactly one entry per joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfArmConfig {
    /// The URDF file; a relative path is taken from the scenario file's folder.
    pub urdf: PathBuf,
    /// The link the chain starts from (fixed to the world).
    pub base_link: String,
    /// The link whose frame is the tool frame (task frame, wrench reference point).
    pub tool_link: String,
    /// Gravitational acceleration in world axes [m/s^2].
    #[serde(default = "default_gravity")]
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub gravity_mps2: [f64; 3],
    /// Rotor inertia of each joint, added to the mass matrix's diagonal [kg m^2, or kg for a
    /// prismatic joint], >= 0. Empty: none.
    #[serde(default)]
    pub armature_kgm2: Vec<f64>,
    /// Viscous friction of each joint, `bias += friction * qd` [N m s/rad, or N s/m for a
    /// prismatic joint], >= 0. Empty: none.
    #[serde(default)]
    pub friction_nms_per_rad: Vec<f64>,
    /// Scale of the mass and inertia of each moving body (the links a joint moves, with all
    /// that is folded into them), > 0. Empty: 1. The plant uses it to make its truth differ
    /// from the controller's estimate.
    #[serde(default)]
    pub mass_scale: Vec<f64>,
    /// Position of the URDF root in the world \[m\]. Default: the origin.
    #[serde(default)]
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub base_xyz_m: [f64; 3],
    /// Orientation of the URDF root in the world, roll-pitch-yaw as in URDF \[rad\].
    #[serde(default)]
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub base_rpy_rad: [f64; 3],
}

fn default_gravity() -> [f64; 3] {
    [0.0, 0.0, -9.81]
}

impl UrdfArmConfig {
    /// A config with the defaults for everything but the file and the two links.
    pub fn new(urdf: impl Into<PathBuf>, base_link: &str, tool_link: &str) -> UrdfArmConfig {
        UrdfArmConfig {
            urdf: urdf.into(),
            base_link: base_link.to_string(),
            tool_link: tool_link.to_string(),
            gravity_mps2: default_gravity(),
            armature_kgm2: Vec::new(),
            friction_nms_per_rad: Vec::new(),
            mass_scale: Vec::new(),
            base_xyz_m: [0.0; 3],
            base_rpy_rad: [0.0; 3],
        }
    }
}

/// Why an arm could not be loaded. Each message names the config key or the URDF element
/// and says what to fix; `Display` of [`UrdfError::Config`] starts with the key (relative to
/// the arm table), so a caller can prefix the table path.
#[derive(Debug, thiserror::Error)]
pub enum UrdfError {
    /// The URDF file could not be read.
    #[error(
        "urdf: cannot read {}: {source}; check the path (a relative path is taken from the \
         scenario file's folder)", path.display()
    )]
    Read {
        /// The path as resolved.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a URDF `urdf-rs` can parse.
    #[error("urdf: {} is not a valid URDF: {message}; fix the XML", path.display())]
    Parse {
        /// The path as resolved.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A config value is wrong.
    #[error("{key} {problem}")]
    Config {
        /// The key, relative to the arm table, e.g. `armature_kgm2`.
        key: String,
        /// What is wrong and what to do.
        problem: String,
    },
    /// The URDF's content does not make a usable arm.
    #[error("urdf {}: {element} {problem}", path.display())]
    Model {
        /// The URDF file.
        path: PathBuf,
        /// The element, e.g. ``joint `panda_joint1` <origin xyz>``.
        element: String,
        /// What is wrong and what to do.
        problem: String,
    },
}

/// A serial arm loaded from a URDF: kinematics and dynamics in fixed-capacity types.
///
/// Built by [`UrdfArm::load`]; after that nothing allocates (every [`Arm`] method works on
/// stack arrays of [`MAX_JOINTS`] entries).
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfArm {
    chain: Chain,
    joint_names: Vec<String>,
    body_links: Vec<String>,
    limits: JointLimits,
    base_link: String,
    tool_link: String,
}

/// A rigid transform: `rot` and `pos` of a child frame in its parent.
#[derive(Debug, Clone, Copy)]
struct Pose {
    rot: Matrix3<f64>,
    pos: Vector3<f64>,
}

impl Pose {
    fn identity() -> Pose {
        Pose {
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
        }
    }

    fn then(&self, child: &Pose) -> Pose {
        Pose {
            rot: self.rot * child.rot,
            pos: self.pos + self.rot * child.pos,
        }
    }
}

/// URDF roll-pitch-yaw: `Rz(yaw) Ry(pitch) Rx(roll)`.
fn rpy_matrix(rpy: [f64; 3]) -> Matrix3<f64> {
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

/// Mass properties accumulated about a body's origin: `(m, m c, I_O)`, additive.
#[derive(Debug, Clone, Copy)]
struct MassSum {
    m: f64,
    h: Vector3<f64>,
    i: Matrix3<f64>,
}

fn point_inertia(c: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() * c.norm_squared() - c * c.transpose()
}

struct Loader<'a> {
    path: &'a Path,
    robot: &'a urdf_rs::Robot,
}

impl Loader<'_> {
    fn model_err(&self, element: impl Into<String>, problem: impl Into<String>) -> UrdfError {
        UrdfError::Model {
            path: self.path.to_path_buf(),
            element: element.into(),
            problem: problem.into(),
        }
    }

    fn finite(&self, element: &str, values: &[f64]) -> Result<(), UrdfError> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(self.model_err(
                element,
                format!("has a value that is not a finite number: {values:?}; give finite numbers"),
            ))
        }
    }

    fn joint_origin(&self, joint: &urdf_rs::Joint) -> Result<Pose, UrdfError> {
        let o = &joint.origin;
        self.finite(&format!("joint `{}` <origin xyz>", joint.name), &o.xyz.0)?;
        self.finite(&format!("joint `{}` <origin rpy>", joint.name), &o.rpy.0)?;
        Ok(Pose {
            rot: rpy_matrix(o.rpy.0),
            pos: Vector3::from(o.xyz.0),
        })
    }

    /// The link's inertial in a frame where the link sits at `pose`.
    fn link_mass(&self, link: &urdf_rs::Link, pose: &Pose) -> Result<MassSum, UrdfError> {
        let inertial = &link.inertial;
        let name = &link.name;
        self.finite(
            &format!("link `{name}` <inertial><origin xyz>"),
            &inertial.origin.xyz.0,
        )?;
        self.finite(
            &format!("link `{name}` <inertial><origin rpy>"),
            &inertial.origin.rpy.0,
        )?;
        let m = inertial.mass.value;
        self.finite(&format!("link `{name}` <inertial><mass>"), &[m])?;
        if m < 0.0 {
            return Err(self.model_err(
                format!("link `{name}` <inertial><mass>"),
                format!("is {m} kg; give a mass >= 0"),
            ));
        }
        let t = &inertial.inertia;
        let tensor = Matrix3::new(
            t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz,
        );
        self.finite(
            &format!("link `{name}` <inertial><inertia>"),
            tensor.as_slice(),
        )?;
        let frame = pose.then(&Pose {
            rot: rpy_matrix(inertial.origin.rpy.0),
            pos: Vector3::from(inertial.origin.xyz.0),
        });
        let c = frame.pos;
        Ok(MassSum {
            m,
            h: c * m,
            i: frame.rot * tensor * frame.rot.transpose() + point_inertia(&c) * m,
        })
    }
}

fn list(names: &[&str]) -> String {
    names
        .iter()
        .map(|n| format!("`{n}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn per_joint(
    key: &str,
    values: &[f64],
    joint_names: &[String],
    default: f64,
    ok: impl Fn(f64) -> bool,
    requirement: &str,
) -> Result<Joints, UrdfError> {
    let dof = joint_names.len();
    let mut out = Joints::zeros();
    if values.is_empty() {
        for i in 0..dof {
            out[i] = default;
        }
        return Ok(out);
    }
    if values.len() != dof {
        return Err(UrdfError::Config {
            key: key.to_string(),
            problem: format!(
                "has {} entries but the chain has {dof} joints ({}); give one value per joint \
                 in that order, or leave it out",
                values.len(),
                joint_names.join(", ")
            ),
        });
    }
    for (i, &v) in values.iter().enumerate() {
        if !(v.is_finite() && ok(v)) {
            return Err(UrdfError::Config {
                key: format!("{key}[{i}]"),
                problem: format!(
                    "(joint `{}`) is {v}; it must be a finite number {requirement}",
                    joint_names[i]
                ),
            });
        }
        out[i] = v;
    }
    Ok(out)
}

impl UrdfArm {
    /// Reads `cfg.urdf` (relative to `base_dir`, the scenario file's folder) and builds the
    /// arm. Allocates; call it at start-up, never in the loop.
    pub fn load(cfg: &UrdfArmConfig, base_dir: &Path) -> Result<UrdfArm, UrdfError> {
        let path = if cfg.urdf.is_absolute() {
            cfg.urdf.clone()
        } else {
            base_dir.join(&cfg.urdf)
        };
        let text = std::fs::read_to_string(&path).map_err(|source| UrdfError::Read {
            path: path.clone(),
            source,
        })?;
        UrdfArm::from_urdf_str(&text, &path, cfg)
    }

    /// Builds the arm from URDF text (`cfg.urdf` is not read; `path` only names the source in
    /// messages).
    pub fn from_urdf_str(
        text: &str,
        path: &Path,
        cfg: &UrdfArmConfig,
    ) -> Result<UrdfArm, UrdfError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| UrdfError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let loader = Loader {
            path,
            robot: &robot,
        };
        build(&loader, cfg)
    }

    /// Joint names, base to tool (as [`Arm::joint_names`]).
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// The URDF link each joint moves (the body's main link; fixed and locked links are folded
    /// into it), base to tool.
    pub fn body_links(&self) -> &[String] {
        &self.body_links
    }

    /// The base link's name.
    pub fn base_link(&self) -> &str {
        &self.base_link
    }

    /// The tool link's name.
    pub fn tool_link(&self) -> &str {
        &self.tool_link
    }

    /// Total moving mass \[kg\] (all links below the base, mass scale applied).
    pub fn moving_mass_kg(&self) -> f64 {
        self.chain.bodies[..self.chain.dof]
            .iter()
            .map(|b| b.mass_kg)
            .sum()
    }
}

fn config_err(key: &str, problem: String) -> UrdfError {
    UrdfError::Config {
        key: key.to_string(),
        problem,
    }
}

fn build(loader: &Loader<'_>, cfg: &UrdfArmConfig) -> Result<UrdfArm, UrdfError> {
    let robot = loader.robot;
    for (key, v) in [
        ("gravity_mps2", cfg.gravity_mps2),
        ("base_xyz_m", cfg.base_xyz_m),
        ("base_rpy_rad", cfg.base_rpy_rad),
    ] {
        if !v.iter().all(|x| x.is_finite()) {
            return Err(config_err(
                key,
                format!("is {v:?}; give three finite numbers"),
            ));
        }
    }

    // Links and the joint above each (a tree: each link is the child of at most one joint).
    let link_index: HashMap<&str, usize> = robot
        .links
        .iter()
        .enumerate()
        .map(|(i, l)| (l.name.as_str(), i))
        .collect();
    let link_names: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
    let mut parent_joint: HashMap<&str, usize> = HashMap::new();
    let mut child_joints: HashMap<&str, Vec<usize>> = HashMap::new();
    for (j, joint) in robot.joints.iter().enumerate() {
        for (role, link) in [("parent", &joint.parent.link), ("child", &joint.child.link)] {
            if !link_index.contains_key(link.as_str()) {
                return Err(loader.model_err(
                    format!("joint `{}` <{role} link>", joint.name),
                    format!("names `{link}`, which is not a link of the URDF; fix the name"),
                ));
            }
        }
        if let Some(&other) = parent_joint.get(joint.child.link.as_str()) {
            return Err(loader.model_err(
                format!("link `{}`", joint.child.link),
                format!(
                    "is the child of two joints, `{}` and `{}`; a URDF must be a tree",
                    robot.joints[other].name, joint.name
                ),
            ));
        }
        parent_joint.insert(joint.child.link.as_str(), j);
        child_joints
            .entry(joint.parent.link.as_str())
            .or_default()
            .push(j);
    }
    for (key, name) in [("base_link", &cfg.base_link), ("tool_link", &cfg.tool_link)] {
        if !link_index.contains_key(name.as_str()) {
            return Err(config_err(
                key,
                format!(
                    "= `{name}` is not a link of {}; its links are {}",
                    loader.path.display(),
                    list(&link_names)
                ),
            ));
        }
    }

    // The path from the tool up to the base.
    let mut path_joints = Vec::new();
    let mut link = cfg.tool_link.as_str();
    let mut walked = vec![link];
    while link != cfg.base_link {
        let Some(&j) = parent_joint.get(link) else {
            return Err(config_err(
                "tool_link",
                format!(
                    "= `{}` is not below base_link `{}`: going up from the tool passes {} and \
                     reaches the root; pick a base_link on that path",
                    cfg.tool_link,
                    cfg.base_link,
                    list(&walked)
                ),
            ));
        };
        path_joints.push(j);
        link = robot.joints[j].parent.link.as_str();
        walked.push(link);
    }
    path_joints.reverse();

    // The world: the root's frame, mounted by the config; joints above the base at q = 0.
    let mut root_from_base = Pose::identity();
    let mut link = cfg.base_link.as_str();
    while let Some(&j) = parent_joint.get(link) {
        root_from_base = loader.joint_origin(&robot.joints[j])?.then(&root_from_base);
        link = robot.joints[j].parent.link.as_str();
    }
    let world_from_root = Pose {
        rot: rpy_matrix(cfg.base_rpy_rad),
        pos: Vector3::from(cfg.base_xyz_m),
    };
    let world_from_base = world_from_root.then(&root_from_base);

    // The chain's moving joints.
    use urdf_rs::JointType;
    let mut moving: Vec<usize> = Vec::new();
    for &j in &path_joints {
        let joint = &robot.joints[j];
        match joint.joint_type {
            JointType::Fixed => {}
            JointType::Revolute | JointType::Continuous | JointType::Prismatic => {
                if let Some(mimic) = &joint.mimic {
                    return Err(loader.model_err(
                        format!("joint `{}` <mimic>", joint.name),
                        format!(
                            "couples it to `{}`; a mimic joint on the chain from base to tool \
                             is not supported: pick a tool_link that does not need it",
                            mimic.joint
                        ),
                    ));
                }
                moving.push(j);
            }
            ref other => {
                return Err(loader.model_err(
                    format!("joint `{}` type", joint.name),
                    format!(
                        "is {other:?}, which a serial arm cannot have on its chain; only \
                         revolute, continuous, prismatic and fixed joints are supported"
                    ),
                ));
            }
        }
    }
    if moving.is_empty() {
        return Err(config_err(
            "tool_link",
            format!(
                "= `{}` is fixed to base_link `{}` (no moving joint between them); pick a tool \
                 link below the arm's joints",
                cfg.tool_link, cfg.base_link
            ),
        ));
    }
    if moving.len() > MAX_JOINTS {
        let names: Vec<&str> = moving
            .iter()
            .map(|&j| robot.joints[j].name.as_str())
            .collect();
        return Err(config_err(
            "tool_link",
            format!(
                "= `{}` is {} moving joints below base_link `{}` ({}), more than the {MAX_JOINTS} \
                 tdyn supports; pick a base_link or tool_link closer together",
                cfg.tool_link,
                moving.len(),
                cfg.base_link,
                list(&names)
            ),
        ));
    }
    let dof = moving.len();
    let segment_of_joint: HashMap<usize, usize> = moving
        .iter()
        .enumerate()
        .map(|(k, &j)| (j, k + 1))
        .collect();

    // Walk the tree below the base: each link gets its segment (0 = ground, k = moved by
    // chain joint k-1) and its pose in that segment's frame.
    let mut bodies = [Body::unused(); MAX_JOINTS];
    let mut placements = [Pose::identity(); MAX_JOINTS];
    let mut mass = vec![
        MassSum {
            m: 0.0,
            h: Vector3::zeros(),
            i: Matrix3::zeros(),
        };
        dof + 1
    ];
    let mut members: Vec<Vec<&str>> = vec![Vec::new(); dof + 1];
    let mut tool_pose = None;
    let mut stack = vec![(cfg.base_link.as_str(), 0_usize, Pose::identity())];
    while let Some((name, segment, pose)) = stack.pop() {
        let link = &robot.links[link_index[name]];
        if segment > 0 {
            let m = loader.link_mass(link, &pose)?;
            let acc = &mut mass[segment];
            acc.m += m.m;
            acc.h += m.h;
            acc.i += m.i;
            members[segment].push(name);
        }
        if name == cfg.tool_link {
            tool_pose = Some((segment, pose));
        }
        for &j in child_joints.get(name).map(Vec::as_slice).unwrap_or(&[]) {
            let joint = &robot.joints[j];
            let origin = loader.joint_origin(joint)?;
            let child = joint.child.link.as_str();
            if let Some(&k) = segment_of_joint.get(&j) {
                let axis = Vector3::from(joint.axis.xyz.0);
                loader.finite(
                    &format!("joint `{}` <axis xyz>", joint.name),
                    axis.as_slice(),
                )?;
                let norm = axis.norm();
                if norm < 1e-9 {
                    return Err(loader.model_err(
                        format!("joint `{}` <axis xyz>", joint.name),
                        format!(
                            "is {:?}, a zero vector; give the joint's axis",
                            joint.axis.xyz.0
                        ),
                    ));
                }
                placements[k - 1] = pose.then(&origin);
                bodies[k - 1].kind = match joint.joint_type {
                    JointType::Prismatic => JointKind::Prismatic,
                    _ => JointKind::Revolute,
                };
                bodies[k - 1].axis = axis / norm;
                stack.push((child, k, Pose::identity()));
            } else {
                // Fixed, or off the chain: locked at position 0, so only the origin moves it.
                stack.push((child, segment, pose.then(&origin)));
            }
        }
    }
    let Some((tool_segment, tool_in_last)) = tool_pose else {
        unreachable!("the tool is below the base, so the walk reaches it");
    };
    debug_assert_eq!(tool_segment, dof);

    let joint_names: Vec<String> = moving
        .iter()
        .map(|&j| robot.joints[j].name.clone())
        .collect();
    let body_links: Vec<String> = moving
        .iter()
        .map(|&j| robot.joints[j].child.link.clone())
        .collect();
    let scale = per_joint(
        "mass_scale",
        &cfg.mass_scale,
        &joint_names,
        1.0,
        |v| v > 0.0,
        "> 0 (1 keeps the URDF's mass)",
    )?;
    let armature = per_joint(
        "armature_kgm2",
        &cfg.armature_kgm2,
        &joint_names,
        0.0,
        |v| v >= 0.0,
        ">= 0",
    )?;
    let friction = per_joint(
        "friction_nms_per_rad",
        &cfg.friction_nms_per_rad,
        &joint_names,
        0.0,
        |v| v >= 0.0,
        ">= 0",
    )?;

    for k in 0..dof {
        let acc = mass[k + 1];
        if acc.m <= 0.0 {
            return Err(loader.model_err(
                format!("link `{}` <inertial>", body_links[k]),
                format!(
                    "is missing or has zero mass, and so has everything fixed to it ({}), yet \
                     joint `{}` moves it; give the link its <inertial> (mass, origin, inertia)",
                    list(&members[k + 1]),
                    joint_names[k]
                ),
            ));
        }
        let c = acc.h / acc.m;
        let body = &mut bodies[k];
        body.mass_kg = acc.m * scale[k];
        body.com_m = c;
        body.inertia_com_kgm2 = (acc.i - point_inertia(&c) * acc.m) * scale[k];
        let placement = if k == 0 {
            world_from_base.then(&placements[0])
        } else {
            placements[k]
        };
        body.rot_in_parent = placement.rot;
        body.pos_in_parent_m = placement.pos;
    }

    let mut limits = JointLimits::unlimited();
    for (i, &j) in moving.iter().enumerate() {
        let joint = &robot.joints[j];
        let l = &joint.limit;
        let element = format!("joint `{}` <limit>", joint.name);
        if [l.lower, l.upper, l.velocity, l.effort]
            .iter()
            .any(|v| v.is_nan())
        {
            return Err(loader.model_err(element, "has a NaN; give numbers"));
        }
        if joint.joint_type != JointType::Continuous {
            if l.lower > l.upper {
                return Err(loader.model_err(
                    element,
                    format!("has lower = {} > upper = {}; swap them", l.lower, l.upper),
                ));
            }
            limits.lower[i] = l.lower;
            limits.upper[i] = l.upper;
        }
        let positive_or_inf = |v: f64| if v > 0.0 { v } else { f64::INFINITY };
        limits.velocity[i] = positive_or_inf(l.velocity);
        limits.effort[i] = positive_or_inf(l.effort);
    }
    for i in dof..MAX_JOINTS {
        limits.lower[i] = 0.0;
        limits.upper[i] = 0.0;
        limits.velocity[i] = 0.0;
        limits.effort[i] = 0.0;
    }

    let chain = Chain {
        dof,
        bodies,
        tool_rot_in_last: tool_in_last.rot,
        tool_pos_in_last_m: tool_in_last.pos,
        gravity_mps2: Vector3::from(cfg.gravity_mps2),
        armature,
        friction,
    };

    // A body can have mass yet move none (a point mass on its own axis, nothing beyond): then
    // M is singular everywhere and forward dynamics has no solution. Check two poses.
    for (label, q) in [
        ("0", Joints::zeros()),
        ("mid-range", mid_range(&limits, dof)),
    ] {
        if Cholesky::new(chain.mass_matrix(&q)).is_none() {
            return Err(loader.model_err(
                "the <inertial> elements",
                format!(
                    "give a mass matrix that is not positive definite at q = {label} (joints {}); \
                     some joint moves no inertia: give the links it moves a mass off its axis \
                     and an inertia about it, or add armature_kgm2",
                    joint_names.join(", ")
                ),
            ));
        }
    }

    Ok(UrdfArm {
        chain,
        joint_names,
        body_links,
        limits,
        base_link: cfg.base_link.clone(),
        tool_link: cfg.tool_link.clone(),
    })
}

/// Mid-point of each joint's range (0 where a joint has no finite range).
fn mid_range(limits: &JointLimits, dof: usize) -> Joints {
    let mut q = Joints::zeros();
    for i in 0..dof {
        let mid = 0.5 * (limits.lower[i] + limits.upper[i]);
        q[i] = if mid.is_finite() { mid } else { 0.0 };
    }
    q
}

impl Arm for UrdfArm {
    fn dof(&self) -> usize {
        self.chain.dof
    }

    fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    fn limits(&self) -> JointLimits {
        self.limits
    }

    fn terms(&self, q: &Joints, qd: &Joints) -> ArmTerms {
        self.chain.terms(q, qd)
    }

    fn tool_pose(&self, q: &Joints) -> ToolPose {
        self.chain.tool_pose(q)
    }

    fn gravity_torques(&self, q: &Joints) -> Joints {
        self.chain.gravity_torques(q)
    }

    fn potential_energy_j(&self, q: &Joints) -> f64 {
        self.chain.potential_energy_j(q)
    }

    fn link_names(&self) -> &[String] {
        &self.body_links
    }

    fn link_poses(&self, q: &Joints, out: &mut [ToolPose; MAX_JOINTS]) {
        self.chain.link_poses(q, out)
    }
}
