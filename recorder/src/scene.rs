//! The arm in 3-D and the controller's events, as Foxglove's own schemas (pure: no files, no
//! bus): what the 3D panel and the log panel of any Foxglove-protocol viewer draw.
//!
//! | channel | schema | from |
//! | --- | --- | --- |
//! | `/tf` | `foxglove.FrameTransforms` | each joint state through the arm's model: `world` to every link the joints move, and to `tool` |
//! | `/robot` | `foxglove.SceneUpdate` | the model's links as primitives (a line from each link's origin to the next, a sphere at each joint), in the links' frames |
//! | `/tool_pose` | `foxglove.PoseInFrame` | the tool's pose from the model at each joint state (frame `world`) |
//! | `/tool_pose_setpoint` | `foxglove.PoseInFrame` | the set-point of each controller cycle: the task's translational axes from `x_d`, the others where the tool is; orientation `exp(rot_err) R` |
//! | `/log` | `foxglove.Log` | events seen on the topics: controller mode changes, contact made and lost, safe-mode reasons, refused torques |
//!
//! The links are drawn from the model rather than a URDF's meshes: a model loaded from a URDF
//! may name meshes by `package://` paths a viewer cannot resolve, and the paper's arm has no
//! URDF at all.

use std::sync::Arc;

use foxglove::messages::{
    Color, FrameTransform, FrameTransforms, LinePrimitive, Log, Point3, Pose, PoseInFrame,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3 as FgVector3,
    line_primitive, log,
};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use tdyn_controller::core::safety::SafeReason;
use tdyn_model::{Arm, Joints, MAX_JOINTS, ToolPose};
use tdyn_protocol::{
    ControllerMode, ControllerStatus, ControllerTrace, JointState, MAX_DOF, PlantStatus,
    plant_flags,
};

/// Channel of the frame transforms.
pub const TF: &str = "/tf";
/// Channel of the links drawn as primitives.
pub const ROBOT: &str = "/robot";
/// Channel of the tool's pose.
pub const TOOL_POSE: &str = "/tool_pose";
/// Channel of the controller's set-point pose.
pub const TOOL_POSE_SETPOINT: &str = "/tool_pose_setpoint";
/// Channel of the events.
pub const LOG: &str = "/log";

/// The root frame of `/tf`.
pub const WORLD_FRAME: &str = "world";
/// The tool's frame in `/tf`.
pub const TOOL_FRAME: &str = "tool";

/// The arm a recording draws, with the controller's task axes (in the order of the trace's
/// arrays: `x`, `y`, `z`, `rx`, `ry`, `rz` or a subset; the paper's arm `y`, `z`).
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// Kinematics of the arm.
    pub arm: Arc<dyn Arm>,
    /// Task axis names, in trace order.
    pub axes: Vec<String>,
}

/// A stamp in nanoseconds as Foxglove's timestamp.
pub fn timestamp(stamp_ns: u64) -> Timestamp {
    Timestamp::new(
        (stamp_ns / 1_000_000_000) as u32,
        (stamp_ns % 1_000_000_000) as u32,
    )
}

fn quaternion(r: &Matrix3<f64>) -> Quaternion {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn vec3(v: &Vector3<f64>) -> FgVector3 {
    FgVector3 {
        x: v[0],
        y: v[1],
        z: v[2],
    }
}

fn pose(p: &ToolPose) -> Pose {
    Pose {
        position: Some(vec3(&p.position_m)),
        orientation: Some(quaternion(&p.rotation)),
    }
}

fn joints(s: &JointState) -> Joints {
    let mut q = Joints::zeros();
    for i in 0..(s.dof as usize).min(MAX_DOF).min(MAX_JOINTS) {
        q[i] = s.q_rad[i];
    }
    q
}

fn transform(stamp: Timestamp, child: &str, p: &ToolPose) -> FrameTransform {
    FrameTransform {
        timestamp: Some(stamp),
        parent_frame_id: WORLD_FRAME.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(vec3(&p.position_m)),
        rotation: Some(quaternion(&p.rotation)),
    }
}

impl ArmModel {
    /// `/tf` of joint state `s`: `world` to each link and to the tool. A non-finite joint
    /// position gives no transforms (a viewer would choke on NaN).
    pub fn frame_transforms(&self, s: &JointState) -> Option<FrameTransforms> {
        let q = joints(s);
        if !q.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mut links = [ToolPose::identity(); MAX_JOINTS];
        self.arm.link_poses(&q, &mut links);
        let stamp = timestamp(s.stamp_ns);
        let mut transforms: Vec<FrameTransform> = self
            .arm
            .link_names()
            .iter()
            .zip(&links[..self.arm.dof()])
            .map(|(name, p)| transform(stamp, name, p))
            .collect();
        transforms.push(transform(stamp, TOOL_FRAME, &self.arm.tool_pose(&q)));
        Some(FrameTransforms { transforms })
    }

    /// The tool's pose at joint state `s` (None for a non-finite state).
    pub fn tool(&self, s: &JointState) -> Option<ToolPose> {
        let q = joints(s);
        q.iter()
            .all(|v| v.is_finite())
            .then(|| self.arm.tool_pose(&q))
    }

    /// The links as primitives, each in its own frame: a line from the link's origin to the
    /// next link's (the last: to the tool) and a sphere at its joint; computed at `q = 0`
    /// (the offsets between consecutive frames of revolute joints do not depend on `q`).
    pub fn robot_scene(&self, stamp_ns: u64) -> SceneUpdate {
        let q = Joints::zeros();
        let mut links = [ToolPose::identity(); MAX_JOINTS];
        self.arm.link_poses(&q, &mut links);
        let tool = self.arm.tool_pose(&q);
        let n = self.arm.dof();
        let stamp = timestamp(stamp_ns);
        let color = |i: usize| {
            // Alternating greys, the tool's link orange: joints stay apart by eye.
            if i + 1 == n {
                Color {
                    r: 0.95,
                    g: 0.55,
                    b: 0.1,
                    a: 1.0,
                }
            } else if i.is_multiple_of(2) {
                Color {
                    r: 0.75,
                    g: 0.75,
                    b: 0.78,
                    a: 1.0,
                }
            } else {
                Color {
                    r: 0.45,
                    g: 0.47,
                    b: 0.5,
                    a: 1.0,
                }
            }
        };
        let entities = (0..n)
            .map(|i| {
                let next = if i + 1 < n {
                    links[i + 1].position_m
                } else {
                    tool.position_m
                };
                let seg = links[i].rotation.transpose() * (next - links[i].position_m);
                SceneEntity {
                    timestamp: Some(stamp),
                    frame_id: self.arm.link_names()[i].clone(),
                    id: format!("link{i}"),
                    frame_locked: true,
                    lines: vec![LinePrimitive {
                        r#type: line_primitive::Type::LineStrip as i32,
                        pose: Some(pose(&ToolPose::identity())),
                        thickness: 0.04,
                        scale_invariant: false,
                        points: vec![
                            Point3 {
                                x: 0.0,
                                y: 0.0,
                                z: 0.0,
                            },
                            Point3 {
                                x: seg[0],
                                y: seg[1],
                                z: seg[2],
                            },
                        ],
                        color: Some(color(i)),
                        ..Default::default()
                    }],
                    spheres: vec![SpherePrimitive {
                        pose: Some(pose(&ToolPose::identity())),
                        size: Some(FgVector3 {
                            x: 0.07,
                            y: 0.07,
                            z: 0.07,
                        }),
                        color: Some(color(i)),
                    }],
                    ..Default::default()
                }
            })
            .collect();
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }

    /// The set-point pose of controller cycle `t`, given the tool's pose `tool` at the state
    /// it used: translational task axes from `x_d`, the others at the tool; orientation
    /// `exp(rot_err) R` (the trace's `rot_err = log(R_d R^T)`). None when a value is not
    /// finite.
    pub fn setpoint(&self, t: &ControllerTrace, tool: &ToolPose) -> Option<ToolPose> {
        let mut p = tool.position_m;
        for (i, name) in self.axes.iter().enumerate().take(6) {
            let k = match name.as_str() {
                "x" => 0,
                "y" => 1,
                "z" => 2,
                _ => continue,
            };
            p[k] = t.x_d[i];
        }
        let rot_err = Vector3::from(t.rot_err_rad);
        let r = Rotation3::from_scaled_axis(rot_err).into_inner() * tool.rotation;
        (p.iter().all(|v| v.is_finite()) && r.iter().all(|v| v.is_finite())).then_some(ToolPose {
            position_m: p,
            rotation: r,
        })
    }
}

/// A pose as `foxglove.PoseInFrame` in the world frame.
pub fn pose_in_world(p: &ToolPose, stamp_ns: u64) -> PoseInFrame {
    PoseInFrame {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: WORLD_FRAME.to_string(),
        pose: Some(pose(p)),
    }
}

/// One event: level, source (`controller` or `plant`) and text.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Foxglove's log level.
    pub level: log::Level,
    /// Which process it concerns.
    pub name: &'static str,
    /// What happened.
    pub message: String,
}

impl Event {
    /// As `foxglove.Log` at `stamp_ns`.
    pub fn to_log(&self, stamp_ns: u64) -> Log {
        Log {
            timestamp: Some(timestamp(stamp_ns)),
            level: self.level as i32,
            message: self.message.clone(),
            name: self.name.to_string(),
            file: String::new(),
            line: 0,
        }
    }
}

/// The events of a robot, from its topics: what changed since the sample before. The first
/// sample of each kind sets the baseline (its mode is an event: the start).
#[derive(Debug, Clone, Default)]
pub struct Events {
    mode: Option<u32>,
    contact: Option<bool>,
    controller: Option<(u64, u64)>,
    plant: Option<(u64, u64)>,
}

fn info(name: &'static str, message: String) -> Event {
    Event {
        level: log::Level::Info,
        name,
        message,
    }
}

fn warning(name: &'static str, message: String) -> Event {
    Event {
        level: log::Level::Warning,
        name,
        message,
    }
}

impl Events {
    /// A controller cycle: its mode, if it changed.
    pub fn on_trace(&mut self, t: &ControllerTrace) -> Option<Event> {
        let before = self.mode.replace(t.mode);
        if before == Some(t.mode) {
            return None;
        }
        let to = ControllerMode::from_wire(t.mode);
        let text = match before {
            None => format!("controller mode {}", to.name()),
            Some(b) => format!(
                "controller mode {} -> {}",
                ControllerMode::from_wire(b).name(),
                to.name()
            ),
        };
        Some(if to == ControllerMode::Safe {
            warning("controller", text)
        } else {
            info("controller", text)
        })
    }

    /// A plant cycle: contact made or lost (the plant's `IN_CONTACT` flag).
    pub fn on_state(&mut self, s: &JointState) -> Option<Event> {
        let now = s.status & plant_flags::IN_CONTACT != 0;
        let before = self.contact.replace(now);
        match (before, now) {
            (Some(false), true) => Some(info("plant", "contact made".into())),
            (Some(true), false) => Some(info("plant", "contact lost".into())),
            _ => None,
        }
    }

    /// A controller status: safe-mode entries (with the reason) and contact lost while a force
    /// was commanded, since the status before.
    pub fn on_controller_status(&mut self, c: &ControllerStatus) -> Vec<Event> {
        let now = (c.safe_entries, c.contact_losses);
        let Some(before) = self.controller.replace(now) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        if now.0 > before.0 {
            let reason =
                SafeReason::from_code(c.safe_reason).map_or("unknown", SafeReason::describe);
            out.push(warning(
                "controller",
                format!("safe mode entered ({} time(s) in all): {reason}", now.0),
            ));
        }
        if now.1 > before.1 {
            out.push(warning(
                "controller",
                format!(
                    "contact lost while a force was commanded ({} more, {} in all)",
                    now.1 - before.1,
                    now.1
                ),
            ));
        }
        out
    }

    /// A plant status: torques refused since the status before.
    pub fn on_plant_status(&mut self, p: &PlantStatus) -> Vec<Event> {
        let now = (p.rejected_torques, p.foreign_torques);
        let Some(before) = self.plant.replace(now) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        if now.0 > before.0 {
            out.push(warning(
                "plant",
                format!(
                    "rejected {} invalid torque(s) (non-finite, wrong dof or protocol version)",
                    now.0 - before.0
                ),
            ));
        }
        if now.1 > before.1 {
            out.push(warning(
                "plant",
                format!(
                    "refused {} torque(s) of a controller other than the one commanding the arm",
                    now.1 - before.1
                ),
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tdyn_model::{TwoLinkParams, TwoLinkPlanar};

    fn paper() -> ArmModel {
        ArmModel {
            arm: Arc::new(TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap()),
            axes: vec!["y".into(), "z".into()],
        }
    }

    fn state(q: [f64; 2]) -> JointState {
        let mut s = JointState {
            dof: 2,
            stamp_ns: 1_500_000_000,
            ..JointState::default()
        };
        s.q_rad[0] = q[0];
        s.q_rad[1] = q[1];
        s
    }

    #[test]
    fn tf_has_every_link_and_the_tool_at_the_models_pose() {
        let m = paper();
        let s = state([0.3, 0.9]);
        let tf = m.frame_transforms(&s).unwrap();
        let names: Vec<&str> = tf
            .transforms
            .iter()
            .map(|t| t.child_frame_id.as_str())
            .collect();
        assert_eq!(names, ["link1", "link2", "tool"]);
        assert!(tf.transforms.iter().all(|t| t.parent_frame_id == "world"));
        let tool = m.arm.tool_pose(&joints(&s));
        let t = tf.transforms[2].translation.unwrap();
        assert_eq!(
            (t.x, t.y, t.z),
            (0.0, tool.position_m[1], tool.position_m[2])
        );
        // A rotation about x by q1 + q2 as a unit quaternion.
        let r = tf.transforms[2].rotation.unwrap();
        assert!((r.x - (0.6f64).sin()).abs() < 1e-12 && (r.w - (0.6f64).cos()).abs() < 1e-12);
        assert_eq!(
            tf.transforms[0].timestamp,
            Some(Timestamp::new(1, 500_000_000))
        );
        assert!(m.frame_transforms(&state([f64::NAN, 0.0])).is_none());
    }

    #[test]
    fn the_robot_scene_draws_each_link_to_the_next_in_its_own_frame() {
        let m = paper();
        let scene = m.robot_scene(0);
        assert_eq!(scene.entities.len(), 2);
        let l = TwoLinkParams::paper().link_length_m;
        for (i, e) in scene.entities.iter().enumerate() {
            assert_eq!(e.frame_id, format!("link{}", i + 1));
            let end = e.lines[0].points[1];
            // The planar arm's links lie along their own +y.
            assert!((end.y - l[i]).abs() < 1e-12 && end.x.abs() < 1e-12 && end.z.abs() < 1e-12);
        }
    }

    #[test]
    fn the_setpoint_takes_the_task_axes_from_x_d_and_the_rest_from_the_tool() {
        let m = paper();
        let tool = m.tool(&state([0.3, 0.9])).unwrap();
        let mut t = ControllerTrace {
            axes: 2,
            ..ControllerTrace::default()
        };
        t.x_d[0] = 0.5;
        t.x_d[1] = -0.2;
        t.rot_err_rad = [0.1, 0.0, 0.0];
        let sp = m.setpoint(&t, &tool).unwrap();
        assert_eq!(sp.position_m, Vector3::new(tool.position_m[0], 0.5, -0.2));
        let want =
            Rotation3::from_scaled_axis(Vector3::new(0.1, 0.0, 0.0)).into_inner() * tool.rotation;
        assert!((sp.rotation - want).norm() < 1e-15);
        t.x_d[1] = f64::INFINITY;
        assert!(m.setpoint(&t, &tool).is_none());
    }

    #[test]
    fn events_are_the_changes_one_entry_each() {
        let mut ev = Events::default();
        let trace = |mode: ControllerMode| ControllerTrace {
            mode: mode as u32,
            ..ControllerTrace::default()
        };
        assert!(
            ev.on_trace(&trace(ControllerMode::Waiting)).is_some(),
            "the start"
        );
        assert!(ev.on_trace(&trace(ControllerMode::Waiting)).is_none());
        let e = ev.on_trace(&trace(ControllerMode::Run)).unwrap();
        assert_eq!(e.message, "controller mode waiting -> run");
        let e = ev.on_trace(&trace(ControllerMode::Safe)).unwrap();
        assert_eq!(e.level, log::Level::Warning);

        let mut s = state([0.0, 0.0]);
        assert!(ev.on_state(&s).is_none(), "the baseline");
        s.status = plant_flags::IN_CONTACT;
        assert_eq!(ev.on_state(&s).unwrap().message, "contact made");
        assert!(ev.on_state(&s).is_none());
        s.status = 0;
        assert_eq!(ev.on_state(&s).unwrap().message, "contact lost");

        let mut c = ControllerStatus::default();
        assert!(ev.on_controller_status(&c).is_empty());
        c.safe_entries = 1;
        c.contact_losses = 2;
        assert_eq!(ev.on_controller_status(&c).len(), 2);
        assert!(ev.on_controller_status(&c).is_empty());

        let mut p = PlantStatus::default();
        assert!(ev.on_plant_status(&p).is_empty());
        p.foreign_torques = 5;
        let e = ev.on_plant_status(&p);
        assert_eq!(e.len(), 1);
        assert!(e[0].message.contains("refused 5"), "{:?}", e[0]);
        let log = e[0].to_log(2_000_000_001);
        assert_eq!(log.name, "plant");
        assert_eq!(log.timestamp, Some(Timestamp::new(2, 1)));
    }
}
