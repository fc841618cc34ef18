//! Recording to MCAP: `tdyn run --mcap` on a lockstep paper run read back against run.csv,
//! a Panda run's arm in 3-D (`/tf` for every link, `/robot`, the tool's poses) and its events
//! (`/log`, one entry per event), `tdyn record` on a real-time robot stopped by ctrl-c and by
//! SIGKILL, a mistyped prefix, `tdyn convert` of the controller's record. Every file is read
//! back with the `mcap` crate.

mod mcap_read;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use mcap_read::{Msg, metadata, of, read};
use prost::Message as _;
use tdyn_tests::{Proc, Sandbox, run_with_timeout, wait_until};

/// Safety timeout of waits (a hung child must not hang the suite; not a timing bound).
const SAFETY: Duration = Duration::from_secs(60);

/// run.csv as text cells, by column name.
struct CsvText {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl CsvText {
    fn read(path: &Path) -> CsvText {
        let text = std::fs::read_to_string(path).unwrap();
        let mut lines = text.lines();
        let header = lines
            .next()
            .unwrap()
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect();
        CsvText { header, rows }
    }
    fn col(&self, name: &str) -> usize {
        self.header.iter().position(|h| h == name).unwrap()
    }
}

/// `command_flags::FINAL`: the controller's last command, which answers the last state again.
const FINAL: u64 = 1 << 5;

/// Messages of `topic` by the integer field `key` (each key once, except the controller's
/// final command).
fn by_key(msgs: &[Msg], topic: &str, key: &str) -> BTreeMap<u64, serde_json::Value> {
    let mut map = BTreeMap::new();
    for m in of(msgs, topic) {
        let v = m.json();
        let k = v[key]
            .as_u64()
            .unwrap_or_else(|| panic!("{topic}: no {key}"));
        if v["flags"].as_u64().is_some_and(|f| f & FINAL != 0) {
            continue;
        }
        assert!(
            map.insert(k, v).is_none(),
            "{topic}: {key} {k} written twice"
        );
    }
    map
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn recording_of_a_lockstep_run_has_every_state_and_the_values_of_run_csv() {
    let sb = Sandbox::new("rec_lockstep");
    let out = sb.dir.join("out");
    let mut cmd = sb.command("tdyn");
    cmd.args([
        "run",
        "--plant-clock",
        "lockstep",
        "--mcap",
        "--quiet",
        "--out",
    ])
    .arg(&out);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("run.mcap"), "{stdout}");
    let csv = CsvText::read(&out.join("run.csv"));
    let (msgs, complete) = read(&out.join("run.mcap"));
    assert!(complete, "the file reads to its footer");

    // Schemas the viewers understand, per channel.
    let schema_of = |topic: &str| {
        let m = of(&msgs, topic)[0];
        (
            m.schema.as_str(),
            m.schema_encoding.as_str(),
            m.encoding.as_str(),
        )
    };
    assert_eq!(
        schema_of("/joint_states"),
        ("foxglove.JointStates", "protobuf", "protobuf")
    );
    assert_eq!(
        schema_of("/force_sensor"),
        ("tdyn.v2.Wrench", "jsonschema", "json")
    );
    for (topic, schema) in [
        ("/joint_state", "tdyn.v2.JointState"),
        ("/joint_torque", "tdyn.v2.JointTorque"),
        ("/controller_trace", "tdyn.v2.ControllerTrace"),
        ("/controller_status", "tdyn.v2.ControllerStatus"),
        ("/plant_status", "tdyn.v2.PlantStatus"),
    ] {
        assert_eq!(schema_of(topic), (schema, "jsonschema", "json"), "{topic}");
    }

    // Every state seq from 0 to the last, each once; the same for the force.
    let states = by_key(&msgs, "/joint_state", "seq");
    let forces = by_key(&msgs, "/force_sensor", "seq");
    let last = *states.keys().last().unwrap();
    assert_eq!(states.len() as u64, last + 1, "a state seq is missing");
    assert_eq!(*states.keys().next().unwrap(), 0);
    assert_eq!(forces.len() as u64, last + 1, "a force seq is missing");
    let seq_col = csv.col("state_seq");
    let csv_last: u64 = csv.rows.last().unwrap()[seq_col].parse().unwrap();
    assert!(last >= csv_last, "state {csv_last} of run.csv not recorded");
    // The recorder's own count agrees: nothing missing on any topic.
    let meta = metadata(&out.join("run.mcap"));
    assert_eq!(
        meta["tdyn.summary"]["gaps"], "0",
        "{:?}",
        meta["tdyn.summary"]
    );
    assert_eq!(meta["tdyn"]["plant_clock"], "lockstep");
    // Log time: the plant's stamp (seq * period in lockstep) for the state and, on the same
    // timeline, for the controller's topics.
    for m in of(&msgs, "/joint_state").iter().take(50) {
        assert_eq!(m.log_time, m.json()["seq"].as_u64().unwrap() * 1_000_000);
    }
    for m in of(&msgs, "/controller_trace").iter().take(50) {
        assert_eq!(m.log_time, m.json()["state_stamp_ns"].as_u64().unwrap());
    }

    // Each row of run.csv, value for value, from the recording.
    let traces = by_key(&msgs, "/controller_trace", "state_seq");
    let torques = by_key(&msgs, "/joint_torque", "answers_seq");
    assert_eq!(traces.len(), csv.rows.len(), "one trace per control cycle");
    let c = |name: &str| csv.col(name);
    for row in &csv.rows {
        let k: u64 = row[seq_col].parse().unwrap();
        let (tr, tq, js, fs) = (&traces[&k], &torques[&k], &states[&k], &forces[&k]);
        let cells = [
            ("t_s", format!("{:.4}", f(&tr["task_time_s"]))),
            ("y_m", format!("{:.9}", f(&tr["x"][0]))),
            ("z_m", format!("{:.9}", f(&tr["x"][1]))),
            ("y_d_m", format!("{:.9}", f(&tr["x_d"][0]))),
            ("z_d_m", format!("{:.9}", f(&tr["x_d"][1]))),
            ("f_y_n", format!("{:.6}", f(&tr["f"][0]))),
            ("f_z_n", format!("{:.6}", f(&tr["f"][1]))),
            ("f_d_y_n", format!("{:.6}", f(&tr["f_d"][0]))),
            ("f_d_z_n", format!("{:.6}", f(&tr["f_d"][1]))),
            ("tau1_nm", format!("{:.6}", f(&tq["tau_nm"][0]))),
            ("tau2_nm", format!("{:.6}", f(&tq["tau_nm"][1]))),
            ("q1_rad", format!("{:.9}", f(&js["q_rad"][0]))),
            ("q2_rad", format!("{:.9}", f(&js["q_rad"][1]))),
            ("qd1_rad_s", format!("{:.9}", f(&js["qd_rad_s"][0]))),
            ("qd2_rad_s", format!("{:.9}", f(&js["qd_rad_s"][1]))),
            ("h_z", format!("{:.9}", f(&tr["h_out"][1]))),
            ("mode", tr["mode_name"].as_str().unwrap().to_string()),
        ];
        for (name, value) in cells {
            assert_eq!(row[c(name)], value, "state {k}, column {name}");
        }
        // The sensor's wrench is the force the law used (world y, z of the planar arm).
        assert_eq!(
            format!("{:.6}", f(&fs["force"]["z"])),
            row[c("f_z_n")],
            "state {k}, force_sensor z"
        );
        assert_eq!(tq["answers_seq"], k);
    }

    // The Foxglove joint schema carries the same joints, named as the arm's model names them.
    let first = of(&msgs, "/joint_states")[100];
    let js = foxglove::messages::JointStates::decode(first.data.as_slice()).unwrap();
    let seq = first.log_time / 1_000_000;
    assert_eq!(js.joints.len(), 2);
    assert_eq!(js.joints[0].name, "joint1");
    assert_eq!(js.joints[1].position.unwrap(), f(&states[&seq]["q_rad"][1]));
}

/// A real-time robot on the sandbox's prefix: plant-sim and a controller that runs until
/// stopped.
fn robot(sb: &Sandbox) -> (Proc, Proc) {
    let plant = sb.spawn("plant", sb.command("plant-sim"));
    let mut cmd = sb.command("controller");
    cmd.args(["--forever", "--tick", "state"]);
    (plant, sb.spawn("controller", cmd))
}

fn start_recorder(sb: &Sandbox, name: &str, out: &Path) -> Proc {
    let mut cmd = sb.command("tdyn");
    // The robot starts after the recorder: on a loaded machine it may take a while.
    cmd.args(["record", "--quiet", "--wait-for-robot", "120", "--out"])
        .arg(out);
    let rec = sb.spawn(name, cmd);
    wait_until("tdyn record to subscribe", SAFETY, || {
        rec.log().contains("recording prefix")
    });
    rec
}

/// Waits until the file at `path` holds at least `bytes` (the recorder ends a chunk every
/// second).
fn wait_for_size(path: &Path, bytes: u64) {
    wait_until("the recording to grow", SAFETY, || {
        std::fs::metadata(path).is_ok_and(|m| m.len() >= bytes)
    });
}

#[test]
fn tdyn_record_closes_the_file_at_ctrl_c_and_a_killed_one_leaves_a_readable_file() {
    let sb = Sandbox::new("rec_realtime");
    let clean = sb.dir.join("clean.mcap");
    let killed = sb.dir.join("killed.mcap");
    // Both recorders subscribe before the robot starts: from its first sample on.
    let mut rec = start_recorder(&sb, "record", &clean);
    let mut rec_killed = start_recorder(&sb, "record-killed", &killed);
    let (_plant, _ctrl) = robot(&sb);
    // Two chunks at least in the file that is then killed (one per second).
    wait_for_size(&killed, 1_000_000);
    let size_before_kill = std::fs::metadata(&killed).unwrap().len();
    rec_killed.signal(libc::SIGKILL);
    rec_killed.wait(SAFETY);
    wait_for_size(&clean, size_before_kill + 1_000_000);
    rec.signal(libc::SIGINT);
    let st = rec.wait(SAFETY);
    let log = rec.log();
    assert_eq!(st.code(), Some(0), "{log}");

    // ctrl-c: a complete file (footer, summary), every seq of every topic, and the summary
    // printed with each topic.
    let (msgs, complete) = read(&clean);
    assert!(complete, "{log}");
    for topic in [
        "joint_state",
        "force_sensor",
        "joint_torque",
        "controller_trace",
        "controller_status",
        "plant_status",
    ] {
        assert!(log.contains(topic), "{topic} not in the summary: {log}");
    }
    assert!(log.contains("every seq published is in the file"), "{log}");
    let meta = metadata(&clean);
    let summary = &meta["tdyn.summary"];
    assert_eq!(summary["gaps"], "0");
    assert_eq!(meta["tdyn"]["prefix"], sb.prefix);
    for topic in [
        "joint_state",
        "force_sensor",
        "joint_torque",
        "controller_trace",
    ] {
        let seqs: Vec<u64> = of(&msgs, &format!("/{topic}"))
            .iter()
            .map(|m| m.json()["seq"].as_u64().unwrap())
            .collect();
        assert!(seqs.len() > 1000, "{topic}: {} messages", seqs.len());
        // Consecutive, but for the seqs a real-time plant skips when its clock woke late
        // (it catches up): exactly as many as the recorder counted as skipped.
        let jumps: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum();
        assert_eq!(
            jumps.to_string(),
            summary[&format!("{topic}.skipped")],
            "{topic}: seqs missing that the recorder did not account for"
        );
    }
    assert_eq!(
        of(&msgs, "/joint_state")[0].json()["seq"],
        0,
        "from the first state"
    );
    // Real time: log time is the stamp (CLOCK_MONOTONIC) of each sample.
    for m in of(&msgs, "/joint_torque").iter().take(20) {
        assert_eq!(m.log_time, m.json()["stamp_ns"].as_u64().unwrap());
    }

    // SIGKILL: no footer, but every whole chunk reads, in order and without a hole.
    let (msgs, complete) = read(&killed);
    assert!(
        !complete,
        "a killed recorder cannot have written its footer"
    );
    let seqs: Vec<u64> = of(&msgs, "/joint_state")
        .iter()
        .map(|m| m.json()["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.len() >= 500, "{} states read", seqs.len());
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "in order, each once");
}

#[test]
fn tdyn_convert_turns_the_controllers_record_into_the_same_channels() {
    let sb = Sandbox::new("rec_convert");
    let out = sb.dir.join("out");
    let mut cmd = sb.command("tdyn");
    cmd.args(["run", "--plant-clock", "lockstep", "--quiet", "--out"])
        .arg(&out);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mcap = sb.dir.join("record.mcap");
    let mut cmd = sb.command("tdyn");
    cmd.arg("convert")
        .arg(out.join("record.bin"))
        .arg("--out")
        .arg(&mcap);
    let o = run_with_timeout(cmd, SAFETY);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = CsvText::read(&out.join("run.csv"));
    let (msgs, complete) = read(&mcap);
    assert!(complete);
    let traces = of(&msgs, "/controller_trace");
    assert_eq!(traces.len(), csv.rows.len());
    for (row, m) in csv.rows.iter().zip(&traces) {
        let tr = m.json();
        assert_eq!(row[csv.col("state_seq")], tr["state_seq"].to_string());
        assert_eq!(row[csv.col("z_m")], format!("{:.9}", f(&tr["x"][1])));
        assert_eq!(row[csv.col("f_z_n")], format!("{:.6}", f(&tr["f"][1])));
        assert_eq!(
            row[csv.col("t_s")],
            format!("{:.4}", m.log_time as f64 * 1e-9)
        );
    }
    assert_eq!(of(&msgs, "/joint_torque").len(), csv.rows.len());
    // The sensed wrench, world axes: its z is the paper's normal force.
    let forces = by_key(&msgs, "/force_sensor", "seq");
    for row in &csv.rows {
        let k: u64 = row[csv.col("state_seq")].parse().unwrap();
        assert_eq!(
            row[csv.col("f_z_n")],
            format!("{:.6}", f(&forces[&k]["force"]["z"])),
            "state {k}"
        );
    }
    assert_eq!(metadata(&mcap)["tdyn"]["axes"], "y,z");

    // Bad input: not a record, an existing output.
    let junk = sb.write("junk.bin", "not a record");
    for (input, target, what) in [
        (junk.as_path(), sb.dir.join("x.mcap"), "not a tdyn record"),
        (
            out.join("record.bin").as_path(),
            mcap.clone(),
            "exists already",
        ),
    ] {
        let mut cmd = sb.command("tdyn");
        cmd.arg("convert").arg(input).arg("--out").arg(&target);
        let o = run_with_timeout(cmd, SAFETY);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(what), "{err}");
    }
}

#[test]
fn tdyn_record_refuses_bad_input_with_exit_2_and_says_what_to_do() {
    let sb = Sandbox::new("rec_bad_input");
    let existing = sb.write("taken.mcap", "precious");
    let cases: [(&[&str], &str); 4] = [
        (&["record"], "give --out FILE.mcap"),
        (&["record", "--live", "8765"], "not ADDR:PORT"),
        (
            &["record", "--out", "/no/such/folder/x.mcap"],
            "its folder does not exist",
        ),
        (
            &["record", "--out", existing.to_str().unwrap()],
            "exists already",
        ),
    ];
    for (args, want) in cases {
        let mut cmd = sb.command("tdyn");
        cmd.args(args);
        let o = run_with_timeout(cmd, SAFETY);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read(&existing).unwrap(), b"precious");
}

#[test]
fn tdyn_record_of_a_mistyped_prefix_fails_naming_the_robots_running() {
    let sb = Sandbox::new("rec_nobody");
    let (_plant, _ctrl) = robot(&sb);
    // The robot publishes before the recorder looks (its prefix is then in use).
    let bus = tdyn_tests::test_bus(&sb, "rec-nobody-probe");
    let sub = bus.subscriber::<tdyn_protocol::ControllerStatus>().unwrap();
    wait_until("the controller's first status", SAFETY, || {
        sub.take_latest().ok().flatten().is_some()
    });
    let out = sb.dir.join("nobody.mcap");
    let mut cmd = sb.command("tdyn");
    cmd.args(["record", "--wait-for-robot", "1", "--duration", "600"])
        .args(["--prefix", &format!("{}-mistyped", sb.prefix), "--out"])
        .arg(&out);
    let o = run_with_timeout(cmd, SAFETY);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("nothing was published on it"), "{err}");
    assert!(
        err.contains(&format!("{:?}", sb.prefix)),
        "the running robot is named: {err}"
    );
    assert!(!out.exists(), "no empty file is left behind");
}

#[test]
fn recording_of_a_panda_run_has_every_links_transform_and_a_log_entry_per_event() {
    let sb = Sandbox::new("rec_panda");
    let out = sb.dir.join("out");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut cmd = sb.command("tdyn");
    cmd.args(["run", "--plant-clock", "lockstep", "--mcap", "--quiet"])
        .arg("--scenario")
        .arg(repo.join("deploy/scenarios/panda_press.toml"))
        .arg("--out")
        .arg(&out);
    let o = run_with_timeout(cmd, Duration::from_secs(300));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (msgs, complete) = read(&out.join("run.mcap"));
    assert!(complete);
    let arm = tdyn_model::UrdfArm::load(
        &tdyn_model::UrdfArmConfig::new("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp"),
        &repo,
    )
    .unwrap();
    let mut frames: Vec<String> = tdyn_model::Arm::link_names(&arm).to_vec();
    frames.push("tool".into());

    // One /tf per joint state, from the first: every link and the tool, under world.
    let states = of(&msgs, "/joint_state");
    let tfs = of(&msgs, "/tf");
    assert_eq!(tfs.len(), states.len(), "a transform per joint state");
    assert_eq!(
        tfs[0].log_time, states[0].log_time,
        "from the first state on"
    );
    assert_eq!(tfs[0].schema, "foxglove.FrameTransforms");
    for m in tfs.iter().step_by(97) {
        let tf = foxglove::messages::FrameTransforms::decode(m.data.as_slice()).unwrap();
        let names: Vec<&str> = tf
            .transforms
            .iter()
            .map(|t| t.child_frame_id.as_str())
            .collect();
        assert_eq!(names, frames, "at {}", m.log_time);
        assert!(tf.transforms.iter().all(|t| t.parent_frame_id == "world"));
    }
    // The tool's frame in /tf is where the trace says the tool is.
    let traces = of(&msgs, "/controller_trace");
    let mid = traces[traces.len() / 2];
    let tr = mid.json();
    let tf_then = tfs.iter().find(|m| m.log_time == mid.log_time).unwrap();
    let tf_then = foxglove::messages::FrameTransforms::decode(tf_then.data.as_slice()).unwrap();
    let tool = tf_then.transforms.last().unwrap().translation.unwrap();
    for (k, v) in [("x", tool.x), ("y", tool.y), ("z", tool.z)] {
        let want = f(&tr["tool_position_m"][k]);
        assert!((v - want).abs() < 1e-9, "tool {k}: tf {v} vs trace {want}");
    }
    // The links drawn as primitives, in the links' frames; the poses.
    let robot = of(&msgs, "/robot");
    assert!(!robot.is_empty());
    let scene = foxglove::messages::SceneUpdate::decode(robot[0].data.as_slice()).unwrap();
    let drawn: Vec<&str> = scene.entities.iter().map(|e| e.frame_id.as_str()).collect();
    assert_eq!(drawn, frames[..frames.len() - 1]);
    assert_eq!(of(&msgs, "/tool_pose").len(), states.len());
    assert_eq!(of(&msgs, "/tool_pose_setpoint").len(), traces.len());

    // One /log entry per event: each change of the controller's mode in the trace, each
    // contact made or lost in the plant's flags (IN_CONTACT, bit 4), each rise of the
    // statuses' safe entries, contact losses and refused torques.
    let mut want = Vec::new();
    let mut mode = None;
    for m in &traces {
        let now = m.json()["mode_name"].as_str().unwrap().to_string();
        if mode.as_ref() != Some(&now) {
            want.push(format!("mode {now}"));
            mode = Some(now);
        }
    }
    let mut contact = None;
    for m in &states {
        let now = m.json()["status"].as_u64().unwrap() & 16 != 0;
        if contact.is_some_and(|c| c != now) {
            want.push(if now { "contact made" } else { "contact lost" }.to_string());
        }
        contact = Some(now);
    }
    let rises = |topic: &str, keys: &[&str]| -> usize {
        let v: Vec<serde_json::Value> = of(&msgs, topic).iter().map(|m| m.json()).collect();
        v.windows(2)
            .map(|w| {
                keys.iter()
                    .filter(|k| w[1][**k].as_u64() > w[0][**k].as_u64())
                    .count()
            })
            .sum()
    };
    let status_events = rises("/controller_status", &["safe_entries", "contact_losses"])
        + rises("/plant_status", &["rejected_torques", "foreign_torques"]);
    let logs: Vec<foxglove::messages::Log> = of(&msgs, "/log")
        .iter()
        .map(|m| foxglove::messages::Log::decode(m.data.as_slice()).unwrap())
        .collect();
    assert!(
        want.iter().any(|w| w == "contact made"),
        "the press makes contact: {want:?}"
    );
    assert_eq!(
        logs.len(),
        want.len() + status_events,
        "{want:?} vs {logs:?}"
    );
    let mode_logs: Vec<&str> = logs
        .iter()
        .filter(|l| l.message.starts_with("controller mode"))
        .map(|l| l.message.as_str())
        .collect();
    assert_eq!(
        mode_logs.len(),
        want.iter().filter(|w| w.starts_with("mode")).count()
    );
    for (l, w) in mode_logs
        .iter()
        .zip(want.iter().filter(|w| w.starts_with("mode")))
    {
        assert!(l.ends_with(w.trim_start_matches("mode ")), "{l} vs {w}");
    }
    // Every channel counted in the summary the run printed and in the file.
    let meta = metadata(&out.join("run.mcap"));
    let total: usize = meta["tdyn.summary"]["messages"].parse().unwrap();
    assert_eq!(
        total,
        msgs.len(),
        "the summary counts every message in the file"
    );
    assert!(
        stdout.contains(&format!("{} messages", msgs.len())),
        "{stdout}"
    );

    // The layout beside it is made for the Panda: seven joints by name, six task axes.
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run-layout.json")).unwrap())
            .unwrap();
    let joints = layout["configById"]["Plot!joints"]["paths"]
        .as_array()
        .unwrap();
    assert_eq!(joints.len(), 7);
    assert_eq!(joints[0]["label"], "panda_joint1");
}
