//! `tdyn convert`: a controller's `--record` file (`RunRecord`) to MCAP, with the channels and
//! schemas of a live recording as far as the record holds the data.
//!
//! A record is the controller's view of each cycle, so the file has `/joint_states` and
//! `/joint_state` (the state the cycle used; `tau_applied_nm` and `effort` are the torque the
//! controller commanded, the record has no other), `/force_sensor` (the sensed wrench in world
//! axes, as the law used it), `/joint_torque` (`seq` = the cycle's index in the record,
//! `answers_seq` = the state it used) and `/controller_trace`. It has no statuses.
//! Log time and every stamp are the task time; the `tdyn` metadata says so, and carries the
//! record's header and loop summary.

use std::collections::BTreeMap;
use std::path::Path;

use tdyn_controller::RunRecord;
use tdyn_protocol::{ControllerTrace, ForceSensor, JointState, JointTorque, MAX_DOF, sensor_flags};

use crate::recording::{RecordError, Recording, RecordingOptions, RecordingSummary, Sample};

/// The four samples of record row `index`.
pub fn row_samples(rec: &RunRecord, index: usize) -> [Sample; 4] {
    let r = &rec.rows[index];
    let t_ns = (r.t_s * 1e9).round().max(0.0) as u64;
    let dof = rec.dof.min(MAX_DOF) as u32;
    let mode = u32::from(r.mode);
    let state = JointState {
        seq: r.state_seq,
        stamp_ns: t_ns,
        dof,
        q_rad: r.q_rad,
        qd_rad_s: r.qd_rad_s,
        tau_applied_nm: r.tau_nm,
        ..JointState::default()
    };
    let w = &r.wrench_world;
    let force = ForceSensor {
        seq: r.state_seq,
        stamp_ns: t_ns,
        components: 6,
        force_n: [w[0], w[1], w[2]],
        moment_nm: [w[3], w[4], w[5]],
        status: sensor_flags::VALID,
        ..ForceSensor::default()
    };
    let torque = JointTorque {
        seq: index as u64,
        stamp_ns: t_ns,
        answers_seq: r.state_seq,
        answers_stamp_ns: t_ns,
        dof,
        tau_nm: r.tau_nm,
        mode,
        flags: r.flags,
        ..JointTorque::default()
    };
    let trace = ControllerTrace {
        seq: index as u64,
        stamp_ns: t_ns,
        state_seq: r.state_seq,
        state_stamp_ns: t_ns,
        task_time_ns: t_ns,
        mode,
        axes: rec.axes.len().min(6) as u32,
        flags: r.flags,
        x: r.x_m,
        x_d: r.x_d_m,
        f: r.f_n,
        f_d: r.f_d_n,
        h_out: r.h_out,
        tool_position_m: r.tool_position_m,
        rot_err_rad: r.rot_err_rad,
        ..ControllerTrace::default()
    };
    [
        Sample::Force(force),
        Sample::JointState(state),
        Sample::Torque(torque),
        Sample::Trace(trace),
    ]
}

/// What a record's header and summary say, for the file's metadata.
fn record_metadata(rec: &RunRecord, source: &Path) -> BTreeMap<String, String> {
    let s = &rec.summary;
    BTreeMap::from([
        ("source".into(), format!("controller record {}", source.display())),
        (
            "stamps".into(),
            "task time [ns] (a record has no clock stamps); tau_applied_nm and effort are the commanded torque".into(),
        ),
        ("scenario".into(), rec.scenario.clone()),
        ("period_s".into(), rec.period_s.to_string()),
        ("tick".into(), rec.tick.clone()),
        ("plant_lockstep".into(), rec.plant_lockstep.to_string()),
        ("dof".into(), rec.dof.to_string()),
        ("axes".into(), rec.axes.join(",")),
        ("record_complete".into(), rec.complete.to_string()),
        ("rows_dropped".into(), rec.rows_dropped.to_string()),
        ("cycles".into(), s.cycles.to_string()),
        ("deadline_misses".into(), s.deadline_misses.to_string()),
        ("safe_entries".into(), s.safe_entries.to_string()),
    ])
}

/// Converts the record at `input` into a new MCAP file at `out`. `joint_names` and `arm` as
/// for a recording. Returns what was written.
pub fn convert(
    input: &Path,
    out: &Path,
    joint_names: &[String],
    arm: Option<crate::ArmModel>,
) -> Result<RecordingSummary, RecordError> {
    let rec = RunRecord::read(input)?;
    let mut opts = RecordingOptions {
        out: Some(out.to_path_buf()),
        joint_names: joint_names.to_vec(),
        arm,
        metadata: record_metadata(&rec, input),
        ..RecordingOptions::default()
    };
    opts.metadata
        .insert("rows".into(), rec.rows.len().to_string());
    let mut recording = Recording::create(&opts)?;
    for i in 0..rec.rows.len() {
        for s in row_samples(&rec, i) {
            recording.write(&s, false);
        }
    }
    recording.close(RecordingSummary::default())
}
