//! What each topic looks like in an MCAP file: its channel name, its schema, and the
//! encoding of one sample. Pure: no files, no bus.
//!
//! | channel | schema (encoding) | from |
//! | --- | --- | --- |
//! | `/joint_states` | `foxglove.JointStates` (protobuf) | joint_state: name, position `q`, velocity `qd`, effort = the torque the plant applied |
//! | `/joint_state` | `tdyn.v2.JointState` (JSON) | joint_state, every field (seq, stamps, flags, ids) |
//! | `/force_sensor` | `tdyn.v2.Wrench` (JSON) | force_sensor: `force` / `torque` as `{x, y, z}` (the tool on the environment, world axes), seq, status |
//! | `/joint_torque` | `tdyn.v2.JointTorque` (JSON) | joint_torque |
//! | `/controller_trace` | `tdyn.v2.ControllerTrace` (JSON) | controller_trace: set-points, task time, mode, sensed force, `H * fc` per task axis |
//! | `/controller_status` | `tdyn.v2.ControllerStatus` (JSON) | controller_status |
//! | `/plant_status` | `tdyn.v2.PlantStatus` (JSON) | plant_status |
//!
//! The joints are written twice: once in Foxglove's own joint schema (the 3D panel with a URDF,
//! plots by joint name) and once whole, because `foxglove.JointStates` has no room for the
//! sequence number that proves a recording complete. Arrays hold the entries in use only
//! (`dof` joints, `axes` task axes, in the order of the controller's task). Instance ids are
//! hexadecimal strings (a JSON number would lose bits in a viewer); a non-finite value is
//! written as `null` (JSON has no NaN).

use serde::Serialize;
use serde_json::{Value, json};
use tdyn_protocol::{
    ControllerMode, ControllerStatus, ControllerTrace, Figures, ForceSensor, JointState,
    JointTorque, MAX_DOF, PlantStatus,
};

/// Channel of the Foxglove joint schema.
pub const JOINT_STATES: &str = "/joint_states";
/// Channel of the whole joint_state payload.
pub const JOINT_STATE: &str = "/joint_state";
/// Channel of the force sensor (wrench schema).
pub const FORCE_SENSOR: &str = "/force_sensor";
/// Channel of the torque commands.
pub const JOINT_TORQUE: &str = "/joint_torque";
/// Channel of the controller's per-cycle trace (set-points and what it saw).
pub const CONTROLLER_TRACE: &str = "/controller_trace";
/// Channel of the controller's status.
pub const CONTROLLER_STATUS: &str = "/controller_status";
/// Channel of the plant's status.
pub const PLANT_STATUS: &str = "/plant_status";

/// Every channel a recording of a robot has, in a fixed order.
pub const CHANNELS: [&str; 7] = [
    JOINT_STATES,
    JOINT_STATE,
    FORCE_SENSOR,
    JOINT_TORQUE,
    CONTROLLER_TRACE,
    CONTROLLER_STATUS,
    PLANT_STATUS,
];

/// Schema names of the JSON channels.
pub mod names {
    /// `/joint_state`.
    pub const JOINT_STATE: &str = "tdyn.v2.JointState";
    /// `/force_sensor`.
    pub const WRENCH: &str = "tdyn.v2.Wrench";
    /// `/joint_torque`.
    pub const JOINT_TORQUE: &str = "tdyn.v2.JointTorque";
    /// `/controller_trace`.
    pub const CONTROLLER_TRACE: &str = "tdyn.v2.ControllerTrace";
    /// `/controller_status`.
    pub const CONTROLLER_STATUS: &str = "tdyn.v2.ControllerStatus";
    /// `/plant_status`.
    pub const PLANT_STATUS: &str = "tdyn.v2.PlantStatus";
}

/// The first `n` entries of `v`, at most all of them (a peer's bad count must not panic).
fn head(v: &[f64], n: u32) -> &[f64] {
    &v[..(n as usize).min(v.len())]
}

/// An instance id as the hexadecimal string the JSON carries.
pub fn id_hex(id: u64) -> String {
    format!("{id:016x}")
}

#[derive(Serialize)]
struct JointStateJson<'a> {
    seq: u64,
    stamp_ns: u64,
    version: u32,
    dof: u32,
    q_rad: &'a [f64],
    qd_rad_s: &'a [f64],
    tau_applied_nm: &'a [f64],
    status: u32,
    plant_id: String,
    controller_id: String,
}

/// `/joint_state` as JSON.
pub fn joint_state_json(s: &JointState) -> Vec<u8> {
    let dof = s.dof.min(MAX_DOF as u32);
    to_json(&JointStateJson {
        seq: s.seq,
        stamp_ns: s.stamp_ns,
        version: s.version,
        dof,
        q_rad: head(&s.q_rad, dof),
        qd_rad_s: head(&s.qd_rad_s, dof),
        tau_applied_nm: head(&s.tau_applied_nm, dof),
        status: s.status,
        plant_id: id_hex(s.plant_id),
        controller_id: id_hex(s.controller_id),
    })
}

#[derive(Serialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

impl From<[f64; 3]> for Xyz {
    fn from([x, y, z]: [f64; 3]) -> Xyz {
        Xyz { x, y, z }
    }
}

#[derive(Serialize)]
struct WrenchJson {
    seq: u64,
    stamp_ns: u64,
    version: u32,
    frame_id: &'static str,
    components: u32,
    force: Xyz,
    torque: Xyz,
    status: u32,
    plant_id: String,
}

/// `/force_sensor` as JSON: a wrench with ROS's field names (`force`, `torque`).
pub fn wrench_json(f: &ForceSensor) -> Vec<u8> {
    to_json(&WrenchJson {
        seq: f.seq,
        stamp_ns: f.stamp_ns,
        version: f.version,
        // SPEC section 6: the force sensor topic is in world axes.
        frame_id: "world",
        components: f.components,
        force: f.force_n.into(),
        torque: f.moment_nm.into(),
        status: f.status,
        plant_id: id_hex(f.plant_id),
    })
}

#[derive(Serialize)]
struct JointTorqueJson<'a> {
    seq: u64,
    stamp_ns: u64,
    answers_seq: u64,
    answers_stamp_ns: u64,
    version: u32,
    dof: u32,
    tau_nm: &'a [f64],
    mode: u32,
    mode_name: &'static str,
    flags: u32,
    controller_id: String,
}

/// `/joint_torque` as JSON.
pub fn joint_torque_json(t: &JointTorque) -> Vec<u8> {
    let dof = t.dof.min(MAX_DOF as u32);
    to_json(&JointTorqueJson {
        seq: t.seq,
        stamp_ns: t.stamp_ns,
        answers_seq: t.answers_seq,
        answers_stamp_ns: t.answers_stamp_ns,
        version: t.version,
        dof,
        tau_nm: head(&t.tau_nm, dof),
        mode: t.mode,
        mode_name: ControllerMode::from_wire(t.mode).name(),
        flags: t.flags,
        controller_id: id_hex(t.controller_id),
    })
}

#[derive(Serialize)]
struct TraceJson<'a> {
    seq: u64,
    stamp_ns: u64,
    state_seq: u64,
    state_stamp_ns: u64,
    task_time_s: f64,
    task_time_ns: u64,
    version: u32,
    mode: u32,
    mode_name: &'static str,
    axes: u32,
    flags: u32,
    x: &'a [f64],
    x_d: &'a [f64],
    f: &'a [f64],
    f_d: &'a [f64],
    h_out: &'a [f64],
    tool_position_m: Xyz,
    rot_err_rad: Xyz,
}

/// `/controller_trace` as JSON (`task_time_s` added for plots in seconds).
pub fn trace_json(t: &ControllerTrace) -> Vec<u8> {
    let axes = t.axes.min(6);
    to_json(&TraceJson {
        seq: t.seq,
        stamp_ns: t.stamp_ns,
        state_seq: t.state_seq,
        state_stamp_ns: t.state_stamp_ns,
        task_time_s: t.task_time_ns as f64 * 1e-9,
        task_time_ns: t.task_time_ns,
        version: t.version,
        mode: t.mode,
        mode_name: ControllerMode::from_wire(t.mode).name(),
        axes,
        flags: t.flags,
        x: head(&t.x, axes),
        x_d: head(&t.x_d, axes),
        f: head(&t.f, axes),
        f_d: head(&t.f_d, axes),
        h_out: head(&t.h_out, axes),
        tool_position_m: t.tool_position_m.into(),
        rot_err_rad: t.rot_err_rad.into(),
    })
}

#[derive(Serialize)]
struct FiguresJson {
    count: u64,
    min_us: f64,
    p50_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
}

impl From<&Figures> for FiguresJson {
    fn from(f: &Figures) -> FiguresJson {
        let us = |ns: u64| ns as f64 / 1e3;
        FiguresJson {
            count: f.count,
            min_us: us(f.min_ns),
            p50_us: us(f.p50_ns),
            p99_us: us(f.p99_ns),
            p999_us: us(f.p999_ns),
            max_us: us(f.max_ns),
        }
    }
}

#[derive(Serialize)]
struct ControllerStatusJson {
    seq: u64,
    stamp_ns: u64,
    version: u32,
    mode: u32,
    mode_name: &'static str,
    controller_id: String,
    pid: u32,
    tick: u32,
    task_time_ns: u64,
    task_duration_ns: u64,
    cycles: u64,
    deadline_misses: u64,
    max_consecutive_misses: u64,
    stale_cycles: u64,
    skipped_states: u64,
    safe_cycles: u64,
    safe_entries: u64,
    safe_reason: u32,
    flags: u32,
    torque_interventions: u64,
    bus_errors: u64,
    contact_losses: u64,
    phase_offset_ns: i64,
    wake_latency: FiguresJson,
    compute: FiguresJson,
    slack: FiguresJson,
    sample_age: FiguresJson,
}

/// `/controller_status` as JSON (timing figures in microseconds).
pub fn controller_status_json(s: &ControllerStatus) -> Vec<u8> {
    to_json(&ControllerStatusJson {
        seq: s.seq,
        stamp_ns: s.stamp_ns,
        version: s.version,
        mode: s.mode,
        mode_name: ControllerMode::from_wire(s.mode).name(),
        controller_id: id_hex(s.controller_id),
        pid: s.pid,
        tick: s.tick,
        task_time_ns: s.task_time_ns,
        task_duration_ns: s.task_duration_ns,
        cycles: s.cycles,
        deadline_misses: s.deadline_misses,
        max_consecutive_misses: s.max_consecutive_misses,
        stale_cycles: s.stale_cycles,
        skipped_states: s.skipped_states,
        safe_cycles: s.safe_cycles,
        safe_entries: s.safe_entries,
        safe_reason: s.safe_reason,
        flags: s.flags,
        torque_interventions: s.torque_interventions,
        bus_errors: s.bus_errors,
        contact_losses: s.contact_losses,
        phase_offset_ns: s.phase_offset_ns,
        wake_latency: (&s.wake_latency).into(),
        compute: (&s.compute).into(),
        slack: (&s.slack).into(),
        sample_age: (&s.sample_age).into(),
    })
}

#[derive(Serialize)]
struct PlantStatusJson {
    seq: u64,
    stamp_ns: u64,
    version: u32,
    flags: u32,
    plant_id: String,
    controller_id: String,
    pid: u32,
    cycles: u64,
    missed_torques: u64,
    max_consecutive_missed: u64,
    safe_cycles: u64,
    rejected_torques: u64,
    foreign_torques: u64,
    saturated_torques: u64,
    rate_limited_torques: u64,
    bus_errors: u64,
    deadline_misses: u64,
    end_to_end: FiguresJson,
    wake_latency: FiguresJson,
}

/// `/plant_status` as JSON (timing figures in microseconds).
pub fn plant_status_json(s: &PlantStatus) -> Vec<u8> {
    to_json(&PlantStatusJson {
        seq: s.seq,
        stamp_ns: s.stamp_ns,
        version: s.version,
        flags: s.flags,
        plant_id: id_hex(s.plant_id),
        controller_id: id_hex(s.controller_id),
        pid: s.pid,
        cycles: s.cycles,
        missed_torques: s.missed_torques,
        max_consecutive_missed: s.max_consecutive_missed,
        safe_cycles: s.safe_cycles,
        rejected_torques: s.rejected_torques,
        foreign_torques: s.foreign_torques,
        saturated_torques: s.saturated_torques,
        rate_limited_torques: s.rate_limited_torques,
        bus_errors: s.bus_errors,
        deadline_misses: s.deadline_misses,
        end_to_end: (&s.end_to_end).into(),
        wake_latency: (&s.wake_latency).into(),
    })
}

fn to_json<T: Serialize>(v: &T) -> Vec<u8> {
    // Only plain structs of numbers and strings: serializing them cannot fail (serde_json
    // writes a non-finite float as null).
    serde_json::to_vec(v).expect("a plain struct serializes")
}

/// The joints in Foxglove's joint schema: `names[i]` for joint i (the caller pads the list).
pub fn joint_states(s: &JointState, names: &[String]) -> foxglove::messages::JointStates {
    use foxglove::messages::{JointState as FgJoint, JointStates, Timestamp};
    let dof = (s.dof as usize).min(MAX_DOF);
    JointStates {
        timestamp: Some(Timestamp::new(
            (s.stamp_ns / 1_000_000_000) as u32,
            (s.stamp_ns % 1_000_000_000) as u32,
        )),
        joints: (0..dof)
            .map(|i| FgJoint {
                name: names
                    .get(i)
                    .cloned()
                    .unwrap_or_else(|| default_joint_name(i)),
                position: Some(s.q_rad[i]),
                velocity: Some(s.qd_rad_s[i]),
                acceleration: None,
                effort: Some(s.tau_applied_nm[i]),
            })
            .collect(),
    }
}

/// Name of joint `i` (0-based) when none are given: `q1`, `q2`, ... as in run.csv.
pub fn default_joint_name(i: usize) -> String {
    format!("q{}", i + 1)
}

// ---- JSON schemas --------------------------------------------------------------------------

fn integer(description: &str) -> Value {
    json!({"type": "integer", "description": description})
}
fn number(description: &str) -> Value {
    json!({"type": "number", "description": description})
}
fn string(description: &str) -> Value {
    json!({"type": "string", "description": description})
}
fn numbers(description: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "description": description})
}
fn xyz(description: &str) -> Value {
    json!({"type": "object", "description": description, "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}})
}
fn figures(description: &str) -> Value {
    json!({"type": "object", "description": description, "properties": {
        "count": {"type": "integer"}, "min_us": {"type": "number"}, "p50_us": {"type": "number"},
        "p99_us": {"type": "number"}, "p999_us": {"type": "number"}, "max_us": {"type": "number"}}})
}
fn object(title: &str, props: Vec<(&str, Value)>) -> Value {
    let map: serde_json::Map<String, Value> =
        props.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    json!({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
           "type": "object", "properties": map})
}

/// The JSON schema (as bytes) of the JSON channel `channel`, with its schema name.
pub fn json_schema(channel: &str) -> Option<(&'static str, Vec<u8>)> {
    let seq = || integer("sequence number of the sample (one per cycle or status)");
    let (name, v) = match channel {
        JOINT_STATE => (
            names::JOINT_STATE,
            object(
                names::JOINT_STATE,
                vec![
                    ("seq", seq()),
                    (
                        "stamp_ns",
                        integer(
                            "plant time of the sample [ns] (CLOCK_MONOTONIC; seq * period in lockstep)",
                        ),
                    ),
                    ("version", integer("protocol version")),
                    ("dof", integer("joints in use")),
                    ("q_rad", numbers("joint positions [rad], base to tool")),
                    ("qd_rad_s", numbers("joint velocities [rad/s]")),
                    (
                        "tau_applied_nm",
                        numbers("torque the plant applied over the last period [N m]"),
                    ),
                    (
                        "status",
                        integer("plant flag bits (tdyn_protocol::plant_flags)"),
                    ),
                    ("plant_id", string("plant instance id (hex)")),
                    (
                        "controller_id",
                        string("controller the plant is bound to (hex, 0: none)"),
                    ),
                ],
            ),
        ),
        FORCE_SENSOR => (
            names::WRENCH,
            object(
                names::WRENCH,
                vec![
                    ("seq", seq()),
                    (
                        "stamp_ns",
                        integer("time of the reading [ns], the joint state's clock"),
                    ),
                    ("version", integer("protocol version")),
                    ("frame_id", string("axes of force and torque: world")),
                    ("components", integer("3: force only, 6: force and moment")),
                    (
                        "force",
                        xyz(
                            "force the tool exerts on the environment [N], world axes (pushing down: z < 0)",
                        ),
                    ),
                    (
                        "torque",
                        xyz("moment about the tool origin [N m], world axes"),
                    ),
                    (
                        "status",
                        integer("sensor flag bits (1: valid, 2: saturated)"),
                    ),
                    ("plant_id", string("plant instance id (hex)")),
                ],
            ),
        ),
        JOINT_TORQUE => (
            names::JOINT_TORQUE,
            object(
                names::JOINT_TORQUE,
                vec![
                    ("seq", seq()),
                    (
                        "stamp_ns",
                        integer("controller time of the publish [ns], CLOCK_MONOTONIC"),
                    ),
                    (
                        "answers_seq",
                        integer("seq of the joint state this command answers"),
                    ),
                    (
                        "answers_stamp_ns",
                        integer("stamp of that joint state [ns]"),
                    ),
                    ("version", integer("protocol version")),
                    ("dof", integer("joints in use")),
                    ("tau_nm", numbers("joint torques [N m]")),
                    ("mode", integer("0 waiting, 1 run, 2 safe, 3 stopped")),
                    ("mode_name", string("the mode's name")),
                    (
                        "flags",
                        integer("command flag bits (tdyn_protocol::command_flags)"),
                    ),
                    ("controller_id", string("controller instance id (hex)")),
                ],
            ),
        ),
        CONTROLLER_TRACE => (
            names::CONTROLLER_TRACE,
            object(
                names::CONTROLLER_TRACE,
                vec![
                    ("seq", seq()),
                    ("stamp_ns", integer("controller time of the publish [ns]")),
                    (
                        "state_seq",
                        integer("seq of the joint state the cycle used"),
                    ),
                    ("state_stamp_ns", integer("stamp of that joint state [ns]")),
                    ("task_time_s", number("task time [s]")),
                    ("task_time_ns", integer("task time [ns]")),
                    ("version", integer("protocol version")),
                    ("mode", integer("0 waiting, 1 run, 2 safe, 3 stopped")),
                    ("mode_name", string("the mode's name")),
                    ("axes", integer("task axes in use")),
                    ("flags", integer("command flag bits of the cycle's torque")),
                    ("x", numbers("task-space position per task axis [m or rad]")),
                    ("x_d", numbers("desired position per task axis [m or rad]")),
                    (
                        "f",
                        numbers("sensed force per task axis, as the law used it [N or N m]"),
                    ),
                    ("f_d", numbers("desired force per task axis [N or N m]")),
                    ("h_out", numbers("compensator output H * fc per task axis")),
                    ("tool_position_m", xyz("tool position, world [m]")),
                    (
                        "rot_err_rad",
                        xyz("orientation error log(R_d R^T), world axes [rad]"),
                    ),
                ],
            ),
        ),
        CONTROLLER_STATUS => (
            names::CONTROLLER_STATUS,
            object(
                names::CONTROLLER_STATUS,
                vec![
                    ("seq", seq()),
                    ("stamp_ns", integer("CLOCK_MONOTONIC of the publish [ns]")),
                    ("version", integer("protocol version")),
                    ("mode", integer("0 waiting, 1 run, 2 safe, 3 stopped")),
                    ("mode_name", string("the mode's name")),
                    ("controller_id", string("controller instance id (hex)")),
                    ("pid", integer("process id")),
                    ("tick", integer("0 timer, 1 state, 2 phase-locked timer")),
                    ("task_time_ns", integer("task time [ns]")),
                    ("task_duration_ns", integer("length of the task [ns]")),
                    ("cycles", integer("cycles since start")),
                    (
                        "deadline_misses",
                        integer("cycles that ended after their deadline"),
                    ),
                    ("max_consecutive_misses", integer("longest run of misses")),
                    ("stale_cycles", integer("cycles without a new joint state")),
                    ("skipped_states", integer("joint states never used")),
                    ("safe_cycles", integer("cycles in safe mode")),
                    ("safe_entries", integer("times safe mode was entered")),
                    ("safe_reason", integer("reason of the last safe-mode entry")),
                    ("flags", integer("command flag bits seen since start")),
                    (
                        "torque_interventions",
                        integer("cycles with a clamped torque"),
                    ),
                    ("bus_errors", integer("failed publishes and waits")),
                    (
                        "contact_losses",
                        integer("contact lost while a force was commanded"),
                    ),
                    ("phase_offset_ns", integer("phase-locked tick offset [ns]")),
                    ("wake_latency", figures("wake-up latency since start [us]")),
                    ("compute", figures("compute time since start [us]")),
                    ("slack", figures("slack to the deadline since start [us]")),
                    (
                        "sample_age",
                        figures("age of the state at use since start [us]"),
                    ),
                ],
            ),
        ),
        PLANT_STATUS => (
            names::PLANT_STATUS,
            object(
                names::PLANT_STATUS,
                vec![
                    ("seq", seq()),
                    ("stamp_ns", integer("plant clock of the publish [ns]")),
                    ("version", integer("protocol version")),
                    ("flags", integer("plant flag bits of the current cycle")),
                    ("plant_id", string("plant instance id (hex)")),
                    ("controller_id", string("bound controller (hex, 0: none)")),
                    ("pid", integer("process id")),
                    ("cycles", integer("plant cycles since start")),
                    ("missed_torques", integer("cycles without a fresh torque")),
                    (
                        "max_consecutive_missed",
                        integer("longest run of missed torques"),
                    ),
                    ("safe_cycles", integer("cycles with the safe torque")),
                    ("rejected_torques", integer("invalid torques rejected")),
                    (
                        "foreign_torques",
                        integer("torques of another controller rejected"),
                    ),
                    (
                        "saturated_torques",
                        integer("commands clamped to the plant's torque limit"),
                    ),
                    (
                        "rate_limited_torques",
                        integer("commands clamped to its rate limit"),
                    ),
                    ("bus_errors", integer("failed publishes and waits")),
                    (
                        "deadline_misses",
                        integer("late wake-ups of the plant's clock"),
                    ),
                    (
                        "end_to_end",
                        figures("state stamp to the torque held, since start [us]"),
                    ),
                    (
                        "wake_latency",
                        figures("plant wake-up latency since start [us]"),
                    ),
                ],
            ),
        ),
        _ => return None,
    };
    Some((
        name,
        serde_json::to_vec_pretty(&v).expect("a JSON value serializes"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every key of `msg` is in `schema`'s properties and the other way round, recursively:
    /// the hand-written schemas cannot drift from what is written.
    fn same_keys(schema: &Value, msg: &Value, path: &str) {
        let props = schema["properties"].as_object().expect("properties");
        let obj = msg.as_object().expect("an object");
        let mut a: Vec<&String> = props.keys().collect();
        let mut b: Vec<&String> = obj.keys().collect();
        a.sort();
        b.sort();
        assert_eq!(a, b, "keys of {path}");
        for (k, v) in obj {
            if v.is_object() {
                same_keys(&props[k], v, &format!("{path}.{k}"));
            }
            let ty = props[k]["type"].as_str().unwrap();
            let ok = match ty {
                "integer" => v.is_u64() || v.is_i64(),
                "number" => v.is_number() || v.is_null(),
                "string" => v.is_string(),
                "array" => v.is_array(),
                "object" => v.is_object(),
                _ => false,
            };
            assert!(ok, "{path}.{k}: {v} is not {ty}");
        }
    }

    fn parse(b: &[u8]) -> Value {
        serde_json::from_slice(b).unwrap()
    }

    fn schema_of(channel: &str) -> Value {
        parse(&json_schema(channel).unwrap().1)
    }

    #[test]
    fn json_messages_match_their_schemas_key_for_key() {
        let js = JointState {
            seq: 7,
            dof: 2,
            plant_id: u64::MAX,
            ..JointState::default()
        };
        same_keys(
            &schema_of(JOINT_STATE),
            &parse(&joint_state_json(&js)),
            "JointState",
        );
        same_keys(
            &schema_of(FORCE_SENSOR),
            &parse(&wrench_json(&ForceSensor::default())),
            "Wrench",
        );
        same_keys(
            &schema_of(JOINT_TORQUE),
            &parse(&joint_torque_json(&JointTorque::default())),
            "JointTorque",
        );
        same_keys(
            &schema_of(CONTROLLER_TRACE),
            &parse(&trace_json(&ControllerTrace::default())),
            "ControllerTrace",
        );
        same_keys(
            &schema_of(CONTROLLER_STATUS),
            &parse(&controller_status_json(&ControllerStatus::default())),
            "ControllerStatus",
        );
        same_keys(
            &schema_of(PLANT_STATUS),
            &parse(&plant_status_json(&PlantStatus::default())),
            "PlantStatus",
        );
        assert!(json_schema(JOINT_STATES).is_none(), "a Foxglove schema");
    }

    #[test]
    fn arrays_hold_the_entries_in_use_and_values_survive_exactly() {
        let mut js = JointState {
            seq: 41,
            stamp_ns: 41_000_000,
            dof: 2,
            plant_id: 0xdead_beef_0000_0001,
            ..JointState::default()
        };
        js.q_rad[0] = 0.123_456_789_012_345_67;
        js.q_rad[1] = -2.5e-300;
        js.q_rad[2] = 99.0; // beyond dof: not written
        let v = parse(&joint_state_json(&js));
        assert_eq!(v["q_rad"].as_array().unwrap().len(), 2);
        assert_eq!(v["q_rad"][0].as_f64().unwrap(), js.q_rad[0]);
        assert_eq!(v["q_rad"][1].as_f64().unwrap(), js.q_rad[1]);
        assert_eq!(v["plant_id"], "deadbeef00000001");
        // A peer claiming more joints than a payload holds is cut at the payload's size.
        js.dof = 1000;
        let v = parse(&joint_state_json(&js));
        assert_eq!(v["q_rad"].as_array().unwrap().len(), MAX_DOF);
        // Non-finite values become null rather than breaking the JSON.
        let mut t = ControllerTrace {
            axes: 2,
            ..ControllerTrace::default()
        };
        t.f[1] = f64::NAN;
        let v = parse(&trace_json(&t));
        assert!(v["f"][1].is_null());
        assert_eq!(v["f"].as_array().unwrap().len(), 2);
    }

    #[test]
    fn force_is_a_wrench_in_world_axes() {
        let f = ForceSensor {
            force_n: [1.0, 2.0, -100.0],
            moment_nm: [0.5, 0.0, 0.0],
            components: 6,
            ..ForceSensor::default()
        };
        let v = parse(&wrench_json(&f));
        assert_eq!(v["force"]["z"], -100.0);
        assert_eq!(v["torque"]["x"], 0.5);
        assert_eq!(v["frame_id"], "world");
    }

    #[test]
    fn joint_states_carry_names_and_the_stamp() {
        let mut js = JointState {
            stamp_ns: 3_000_000_123,
            dof: 3,
            ..JointState::default()
        };
        js.q_rad[2] = 1.5;
        js.tau_applied_nm[0] = -4.0;
        let m = joint_states(&js, &["shoulder".to_string()]);
        assert_eq!(m.joints.len(), 3);
        assert_eq!(m.joints[0].name, "shoulder");
        assert_eq!(m.joints[2].name, "q3");
        assert_eq!(m.joints[2].position, Some(1.5));
        assert_eq!(m.joints[0].effort, Some(-4.0));
        assert_eq!(
            m.timestamp,
            Some(foxglove::messages::Timestamp::new(3, 123))
        );
    }
}
