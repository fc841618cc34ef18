//! protocol/PROTOCOL.md states the wire contract a bridge in any language follows; this test
//! reads its tables and holds every number to the code and to the services iceoryx2 really
//! creates: each payload's type name, size, alignment and every field's offset and size; the
//! topics' names, events and buffers; the publish-subscribe and event settings; the flag bits,
//! modes and safe-mode reasons. A change on either side that forgets the other fails here.

use std::collections::BTreeMap;
use std::path::Path;

use tdyn_controller::core::safety::SafeReason;
use tdyn_protocol::bus::{event_facts, expected_type, pubsub_facts, qos};
use tdyn_protocol::names::Topic;
use tdyn_protocol::{
    Bus, BusConfig, ControllerMode, ControllerStatus, ControllerTrace, Figures, ForceSensor,
    JointState, JointTorque, MAX_DOF, PROTOCOL_VERSION, PlantStatus, command_flags, plant_flags,
    sensor_flags,
};
use tdyn_tests::{Sandbox, TEST_ROOT};

fn doc() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocol/PROTOCOL.md"))
        .expect("protocol/PROTOCOL.md")
}

/// The cells of a Markdown table row, trimmed, without backticks.
fn cells(line: &str) -> Vec<String> {
    line.trim()
        .trim_matches('|')
        .split('|')
        .map(|c| c.trim().replace('`', ""))
        .collect()
}

/// The rows of the first table after the first line that starts with `marker` (header and
/// separator skipped).
fn table_after(doc: &str, marker: &str) -> Vec<Vec<String>> {
    let mut lines = doc.lines().skip_while(|l| !l.starts_with(marker));
    assert!(
        lines.next().is_some(),
        "PROTOCOL.md has no line starting with {marker:?}"
    );
    lines
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(cells)
        .collect()
}

/// A payload's section: (type name, size, alignment) from its heading, and its field rows.
struct Section {
    type_name: String,
    size: usize,
    align: usize,
    fields: Vec<(usize, usize, String, String)>,
}

fn section(doc: &str, name: &str) -> Section {
    let marker = format!("### {name}: type name `");
    let heading = doc
        .lines()
        .find(|l| l.starts_with(&marker))
        .unwrap_or_else(|| panic!("PROTOCOL.md has no section {marker:?}"));
    let rest = &heading[marker.len()..];
    let (type_name, rest) = rest.split_once('`').expect("type name in backticks");
    let number_after = |key: &str| -> usize {
        rest.split(key)
            .nth(1)
            .and_then(|t| t.split_whitespace().next())
            .map_or_else(
                || panic!("{heading:?}: no {key:?}"),
                |n| n.trim_end_matches(',').parse().expect("a number"),
            )
    };
    let fields = table_after(doc, heading)
        .into_iter()
        .map(|c| {
            (
                c[0].parse()
                    .unwrap_or_else(|_| panic!("{name}: offset {:?}", c[0])),
                c[1].parse()
                    .unwrap_or_else(|_| panic!("{name}: size {:?}", c[1])),
                c[2].clone(),
                c[3].clone(),
            )
        })
        .collect();
    Section {
        type_name: type_name.to_string(),
        size: number_after("size "),
        align: number_after("alignment "),
        fields,
    }
}

/// Offset, size and name of each field, in declaration order.
macro_rules! layout {
    ($t:ty { $($f:ident),* $(,)? }) => {{
        let v = <$t>::default();
        vec![$((core::mem::offset_of!($t, $f), core::mem::size_of_val(&v.$f), stringify!($f))),*]
    }};
}

fn check_payload<T: Topic>(doc: &str, name: &str, code: Vec<(usize, usize, &str)>) {
    let s = section(doc, name);
    let (type_name, size, align) = expected_type::<T>();
    assert_eq!(s.type_name, type_name, "{name}: type name");
    assert_eq!(s.size, size, "{name}: size");
    assert_eq!(s.align, align, "{name}: alignment");
    check_fields(name, &s, size, code);
}

fn check_fields(name: &str, s: &Section, size: usize, code: Vec<(usize, usize, &str)>) {
    // The macro's list is complete: fields back to back from 0 to the size, no padding.
    let mut end = 0;
    for (offset, len, field) in &code {
        assert_eq!(
            *offset, end,
            "{name}.{field}: a gap before it (padding, or a field missing from this test)"
        );
        end = offset + len;
    }
    assert_eq!(
        end, size,
        "{name}: fields end at {end}, the struct has {size} bytes"
    );
    let documented: Vec<(usize, usize, &str)> = s
        .fields
        .iter()
        .map(|(o, l, f, _)| (*o, *l, f.as_str()))
        .collect();
    assert_eq!(
        documented, code,
        "{name}: PROTOCOL.md's table (offset, size, field) differs from the struct"
    );
    // The type column agrees with the size: f64[8] is 64 bytes, and so on.
    for (o, l, f, ty) in &s.fields {
        let expected = match ty.as_str() {
            "u64" | "i64" => 8,
            "u32" => 4,
            "Figures" => size_of::<Figures>(),
            t => {
                let n: usize = t
                    .strip_prefix("f64[")
                    .and_then(|r| r.strip_suffix(']'))
                    .and_then(|n| n.parse().ok())
                    .unwrap_or_else(|| panic!("{name}.{f}: unknown type {t:?}"));
                8 * n
            }
        };
        assert_eq!(*l, expected, "{name}.{f} at {o}: type {ty} but size {l}");
    }
}

#[test]
fn protocol_doc_states_every_payload_layout() {
    let doc = doc();
    assert!(doc.starts_with(&format!(
        "# The tdyn wire protocol, version {PROTOCOL_VERSION}"
    )));
    assert!(doc.contains(&format!("`MAX_DOF` = {MAX_DOF}")));
    check_payload::<JointState>(
        &doc,
        "JointState",
        layout!(JointState {
            seq,
            stamp_ns,
            version,
            dof,
            q_rad,
            qd_rad_s,
            tau_applied_nm,
            status,
            reserved,
            plant_id,
            controller_id
        }),
    );
    check_payload::<ForceSensor>(
        &doc,
        "ForceSensor",
        layout!(ForceSensor {
            seq,
            stamp_ns,
            version,
            components,
            force_n,
            moment_nm,
            status,
            reserved,
            plant_id
        }),
    );
    check_payload::<JointTorque>(
        &doc,
        "JointTorque",
        layout!(JointTorque {
            seq,
            stamp_ns,
            answers_seq,
            answers_stamp_ns,
            version,
            dof,
            tau_nm,
            mode,
            flags,
            controller_id
        }),
    );
    check_payload::<ControllerStatus>(
        &doc,
        "ControllerStatus",
        layout!(ControllerStatus {
            seq,
            stamp_ns,
            version,
            mode,
            controller_id,
            pid,
            tick,
            task_time_ns,
            task_duration_ns,
            cycles,
            deadline_misses,
            max_consecutive_misses,
            stale_cycles,
            skipped_states,
            safe_cycles,
            safe_entries,
            safe_reason,
            flags,
            torque_interventions,
            bus_errors,
            contact_losses,
            phase_offset_ns,
            wake_latency,
            compute,
            slack,
            sample_age
        }),
    );
    check_payload::<PlantStatus>(
        &doc,
        "PlantStatus",
        layout!(PlantStatus {
            seq,
            stamp_ns,
            version,
            flags,
            plant_id,
            controller_id,
            pid,
            reserved,
            cycles,
            missed_torques,
            max_consecutive_missed,
            safe_cycles,
            rejected_torques,
            foreign_torques,
            saturated_torques,
            rate_limited_torques,
            bus_errors,
            deadline_misses,
            end_to_end,
            wake_latency
        }),
    );
    check_payload::<ControllerTrace>(
        &doc,
        "ControllerTrace",
        layout!(ControllerTrace {
            seq,
            stamp_ns,
            state_seq,
            state_stamp_ns,
            task_time_ns,
            version,
            mode,
            axes,
            flags,
            x,
            x_d,
            f,
            f_d,
            h_out,
            tool_position_m,
            rot_err_rad
        }),
    );
    let figures = section(&doc, "Figures");
    assert_eq!(figures.type_name, "tdyn.v2.Figures");
    assert_eq!(
        (figures.size, figures.align),
        (size_of::<Figures>(), align_of::<Figures>())
    );
    check_fields(
        "Figures",
        &figures,
        size_of::<Figures>(),
        layout!(Figures {
            count,
            min_ns,
            p50_ns,
            p99_ns,
            p999_ns,
            max_ns
        }),
    );
}

/// Topic name -> (payload type, event, tdyn's reader buffer, max buffer) of the code.
fn topics() -> BTreeMap<&'static str, (&'static str, bool, usize, usize)> {
    fn t<T: Topic>() -> (&'static str, (&'static str, bool, usize, usize)) {
        (
            T::NAME,
            (expected_type::<T>().0, T::NOTIFY, T::BUFFER, T::MAX_BUFFER),
        )
    }
    BTreeMap::from([
        t::<JointState>(),
        t::<ForceSensor>(),
        t::<JointTorque>(),
        t::<ControllerStatus>(),
        t::<PlantStatus>(),
        t::<ControllerTrace>(),
    ])
}

#[test]
fn protocol_doc_states_the_services_tdyn_creates() {
    let doc = doc();
    let code = topics();
    let rows = table_after(&doc, "Topics (one publisher each");
    let documented: BTreeMap<&str, (&str, bool, usize, usize)> = rows
        .iter()
        .map(|c| {
            assert_eq!(
                c[1],
                format!("<prefix>/{}", c[0]),
                "service name of {}",
                c[0]
            );
            (
                c[0].as_str(),
                (
                    c[2].as_str(),
                    c[5] == "yes",
                    c[6].parse().unwrap(),
                    c[7].parse().unwrap(),
                ),
            )
        })
        .collect();
    assert_eq!(
        documented, code,
        "PROTOCOL.md's topics table differs from protocol/src/names.rs"
    );

    // The settings as iceoryx2 stores them for services that tdyn created.
    let sb = Sandbox::new("protocol_doc");
    let cfg = BusConfig::with_root(&sb.prefix, TEST_ROOT).unwrap();
    let bus = Bus::open("protocol-doc", &cfg).unwrap();
    let _ports = (
        bus.publisher::<JointState>().unwrap(),
        bus.publisher::<ForceSensor>().unwrap(),
        bus.publisher::<JointTorque>().unwrap(),
        bus.publisher::<ControllerStatus>().unwrap(),
        bus.publisher::<PlantStatus>().unwrap(),
        bus.publisher::<ControllerTrace>().unwrap(),
    );
    let settings: BTreeMap<String, String> = table_after(&doc, "Publish-subscribe settings")
        .into_iter()
        .map(|c| (c[0].clone(), c[1].clone()))
        .collect();
    for (topic, (type_name, notify, _, max_buffer)) in &code {
        let service = format!("{}/{topic}", cfg.prefix);
        let f = pubsub_facts(&cfg, &service).unwrap_or_else(|| panic!("{service} exists"));
        assert_eq!(f.payload_type, *type_name, "{service}");
        assert_eq!(f.subscriber_max_buffer_size, *max_buffer, "{service}");
        let live = BTreeMap::from([
            (
                "enable_safe_overflow".to_string(),
                f.safe_overflow.to_string(),
            ),
            ("history_size".to_string(), f.history_size.to_string()),
            ("max_publishers".to_string(), f.max_publishers.to_string()),
            ("max_subscribers".to_string(), f.max_subscribers.to_string()),
            ("max_nodes".to_string(), f.max_nodes.to_string()),
            (
                "subscriber_max_borrowed_samples".to_string(),
                f.subscriber_max_borrowed_samples.to_string(),
            ),
            (
                "user header".to_string(),
                format!(
                    "none: type {}, size {}, alignment {}",
                    f.user_header_type, f.user_header_size, f.user_header_alignment
                ),
            ),
            (
                "publisher max_loaned_samples".to_string(),
                qos::PUBLISHER_MAX_LOANED_SAMPLES.to_string(),
            ),
        ]);
        assert_eq!(
            settings, live,
            "{service}: PROTOCOL.md's publish-subscribe settings differ from the service"
        );
        let event = event_facts(&cfg, &service);
        assert_eq!(
            event.is_some(),
            *notify,
            "{service}: an event service exactly when the topic notifies"
        );
        if let Some(e) = event {
            let opt = |v: Option<usize>| v.map_or("none".to_string(), |v| v.to_string());
            let live = BTreeMap::from([
                ("max_notifiers".to_string(), e.max_notifiers.to_string()),
                ("max_listeners".to_string(), e.max_listeners.to_string()),
                ("max_nodes".to_string(), e.max_nodes.to_string()),
                (
                    "event_id_max_value".to_string(),
                    e.event_id_max_value.to_string(),
                ),
                (
                    "deadline".to_string(),
                    e.deadline_ns
                        .map_or("none".to_string(), |d| format!("{d} ns")),
                ),
                (
                    "notifier_created_event".to_string(),
                    opt(e.notifier_created_event),
                ),
                (
                    "notifier_dropped_event".to_string(),
                    opt(e.notifier_dropped_event),
                ),
                (
                    "notifier_dead_event".to_string(),
                    opt(e.notifier_dead_event),
                ),
            ]);
            let documented: BTreeMap<String, String> = table_after(&doc, "Event settings")
                .into_iter()
                .map(|c| (c[0].clone(), c[1].clone()))
                .collect();
            assert_eq!(
                documented, live,
                "{service}: PROTOCOL.md's event settings differ from the service"
            );
        }
    }
    // The file prefix rule, with the example the document gives.
    let lab = BusConfig::with_root("lab/arm1", TEST_ROOT).unwrap();
    assert!(doc.contains(&format!("prefix `lab/arm1` gives `{}`", lab.file_prefix())));
}

/// (bit, name) rows of the table after `marker`.
fn bits(doc: &str, marker: &str) -> Vec<(u32, String)> {
    table_after(doc, marker)
        .into_iter()
        .map(|c| (c[0].parse().unwrap(), c[1].clone()))
        .collect()
}

#[test]
fn protocol_doc_states_every_flag_mode_and_reason() {
    let doc = doc();
    let code_bits = |named: &[(&str, u32)]| -> Vec<(u32, String)> {
        named
            .iter()
            .map(|(n, v)| (v.trailing_zeros(), n.to_string()))
            .collect()
    };
    use plant_flags as p;
    assert_eq!(
        bits(&doc, "Plant flags"),
        code_bits(&[
            ("SIMULATED", p::SIMULATED),
            ("HOLDING_TORQUE", p::HOLDING_TORQUE),
            ("SAFE_TORQUE", p::SAFE_TORQUE),
            ("DIVERGED", p::DIVERGED),
            ("IN_CONTACT", p::IN_CONTACT),
            ("LOCKSTEP", p::LOCKSTEP),
            ("BRAKED", p::BRAKED),
            ("LIMITED", p::LIMITED),
        ])
    );
    assert_eq!(
        bits(&doc, "Sensor flags"),
        code_bits(&[
            ("VALID", sensor_flags::VALID),
            ("SATURATED", sensor_flags::SATURATED)
        ])
    );
    use command_flags as c;
    assert_eq!(
        bits(&doc, "Command flags"),
        code_bits(&[
            ("NEAR_SINGULAR", c::NEAR_SINGULAR),
            ("SATURATED", c::SATURATED),
            ("RATE_LIMITED", c::RATE_LIMITED),
            ("LATE", c::LATE),
            ("FORCE_STALE", c::FORCE_STALE),
            ("FINAL", c::FINAL),
            ("RESEEDED", c::RESEEDED),
            ("REPEATED_STATE", c::REPEATED_STATE),
        ])
    );
    let modes = bits(&doc, "Controller modes");
    assert_eq!(modes.len(), 4);
    for (v, name) in modes {
        assert_eq!(ControllerMode::from_wire(v).name(), name, "mode {v}");
        assert_eq!(ControllerMode::from_wire(v) as u32, v);
    }
    let reasons = bits(&doc, "Safe-mode reasons");
    assert_eq!(reasons.len(), 10);
    for (v, name) in reasons {
        let r =
            SafeReason::from_code(v).unwrap_or_else(|| panic!("reason {v} is not a SafeReason"));
        assert_eq!(format!("{r:?}"), name, "reason {v}");
    }
    assert!(
        SafeReason::from_code(11).is_none(),
        "a reason PROTOCOL.md does not list"
    );
}

/// The answers PROTOCOL.md gives a bridge writer (issue 18), each next to the code or test
/// that makes it true: the wording is pinned here, the behaviour by the tests named.
#[test]
fn protocol_doc_answers_the_bridge_writers_questions() {
    let doc = doc();
    let flat = doc.split_whitespace().collect::<Vec<_>>().join(" ");
    let has = |s: &str| assert!(flat.contains(s), "PROTOCOL.md does not say: {s}");
    // Which services a plant creates, with which settings (a reader of controller_status too).
    has(
        "it **publishes** joint_state (and notifies its event service), force_sensor and plant_status, and **subscribes** to joint_torque",
    );
    has("with the same settings (max buffer 16)");
    // tdyn refuses a service of other settings (integrity.rs: two publishers refused).
    has("**refuses one that differs from the tables below in any setting**");
    // Waiting torques, id 0, replays (keeper.rs unit tests).
    has("`controller_id` 0 names no controller");
    has(
        "A torque with `mode` = 0 (`waiting`) is refused the same way: it neither binds the plant nor takes it off its brakes",
    );
    has("whose `seq` is not larger than the last one the plant took from it");
    // The lockstep plant lets a silent controller go (integrity.rs: kill -9, a new one runs).
    let secs = tdyn_plant_sim::bridge::clock::LOCKSTEP_RELEASE_NS / 1_000_000_000;
    has(&format!(
        "no torque of the bound controller for {secs} s while the plant waits"
    ));
    // The safe torque and the plant's limits; LIMITED is set.
    has("The safe torque `-D qd` is clamped to the torque limit too");
    has("| 7 | `LIMITED` | the plant clamped this period's command");
    // The claim file's exact form.
    has("one line of text `pid <pid> (<program>), holding since unix time <s>`");
    // NaN beyond dof, wrong force shape, repeats.
    has("tdyn's readers ignore them (a NaN there is neither checked nor used)");
    has("is refused whenever it comes");
    has(
        "controller ignores a repeat of the same seq and stamp (of the state and of the force alike",
    );
    // What a bridge does with the status fields.
    has("fill every field of plant_status");
    // Repeated rows and task time.
    has("sets `REPEATED_STATE` in its torque, trace and record row");
}
