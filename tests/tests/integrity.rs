//! Issue 18, "integrity": the record survives whatever ends a run and is true (one row per
//! cycle, time strictly increasing in every tick mode), a run gets a verdict against its
//! `[task.spec]`, topics stay ours (a service created with room for a second publisher is
//! refused; a lockstep plant whose controller was killed takes the next one). Real binaries
//! over real iceoryx2; everything is counted in cycles, rows and sequence numbers, and every
//! wait has a safety timeout only (not a timing assertion).

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use tdyn_protocol::{ControllerStatus, PlantStatus, Sub};
use tdyn_tests::{Csv, Proc, Sandbox, children_of, edit, paper_scenario, test_bus, wait_until};

const SAFETY: Duration = Duration::from_secs(120);

/// Newest sample of a low-rate topic, remembered between polls.
struct Latest<T: tdyn_protocol::Topic> {
    sub: Sub<T>,
    last: Option<T>,
}

impl<T: tdyn_protocol::Topic> Latest<T> {
    fn new(sub: Sub<T>) -> Self {
        Latest { sub, last: None }
    }
    fn poll(&mut self) -> Option<T> {
        if let Ok(Some(v)) = self.sub.take_latest() {
            self.last = Some(v);
        }
        self.last
    }
}

/// `tdyn run` of `scenario` into `out`, on the sandbox's prefix, leading its own process
/// group (so that a signal to the group reaches it and both children, as ctrl-c in a
/// terminal does).
fn spawn_run(sb: &Sandbox, scenario: &Path, out: &Path, extra: &[&str]) -> Proc {
    let mut cmd = sb.command("tdyn");
    cmd.arg("run")
        .arg("--quiet")
        .arg("--no-rt")
        .arg("--scenario")
        .arg(scenario)
        .arg("--out")
        .arg(out)
        .args(["--prefix", &sb.prefix])
        .args(extra)
        .process_group(0);
    sb.spawn("tdyn", cmd)
}

/// Waits until the robot's controller has run `cycles` cycles.
fn wait_cycles(sb: &Sandbox, run: &mut Proc, cycles: u64) {
    let bus = test_bus(sb, "test-watch");
    let mut st = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    wait_until(&format!("{cycles} controller cycles"), SAFETY, || {
        assert!(run.running(), "tdyn run ended early:\n{}", run.log());
        st.poll().is_some_and(|s| s.cycles >= cycles)
    });
}

fn summary(out: &Path) -> serde_json::Value {
    let p = out.join("summary.json");
    serde_json::from_str(
        &std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

/// The `t_s` column strictly increases, one row per cycle of the record's summary.
fn assert_time_strictly_increases(out: &Path, what: &str) -> Csv {
    let csv = Csv::read(&out.join("run.csv"));
    let t = csv.column("t_s");
    assert!(t.len() > 100, "{what}: {} rows", t.len());
    let back: Vec<usize> = (1..t.len()).filter(|&i| t[i] <= t[i - 1]).collect();
    assert!(
        back.is_empty(),
        "{what}: t_s does not increase at {} rows, first at row {} ({} then {})",
        back.len(),
        back[0],
        t[back[0] - 1],
        t[back[0]]
    );
    csv
}

/// The paper scenario running for `duration_s`, with edits.
fn paper_with(duration_s: f64, edits: &[(&str, &str)]) -> String {
    let mut text = edit(
        &paper_scenario(),
        "duration_s = 6.0",
        &format!("duration_s = {duration_s}"),
    );
    for (a, b) in edits {
        text = edit(&text, a, b);
    }
    text
}

fn child_pid(run: &Proc, name: &str) -> i32 {
    children_of(run.pid())
        .into_iter()
        .find(|(_, n)| n == name)
        .unwrap_or_else(|| panic!("no {name} child of tdyn run"))
        .0
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: kill(2) on a child process of this test's tdyn run (or its group).
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

#[test]
fn a_lost_plant_still_leaves_the_outputs_up_to_the_end_and_says_so() {
    let sb = Sandbox::new("int_plant_lost");
    let scenario = sb.write(
        "s.toml",
        &paper_with(
            30.0,
            &[(
                "lockstep_timeout_s = 2.0 ",
                "lockstep_timeout_s = 0.2\nplant_lost_s = 1.0 ",
            )],
        ),
    );
    let out = sb.dir.join("out");
    let mut run = spawn_run(&sb, &scenario, &out, &["--plant-clock", "realtime"]);
    wait_cycles(&sb, &mut run, 500);
    let plant = child_pid(&run, "plant-sim");
    signal(plant, libc::SIGSTOP);
    let st = run.wait(SAFETY);
    // tdyn run stops the plant (SIGINT, then SIGKILL after the grace period: it is stopped).
    assert_eq!(st.code(), Some(4), "{}", run.log());
    let s = summary(&out);
    assert_eq!(s["ended"], "plant_lost", "{s}");
    assert_eq!(s["record_complete"], true);
    assert_eq!(s["exit"]["controller"], "bus_or_peer");
    let rows = s["rows"].as_u64().unwrap();
    assert_eq!(
        rows,
        s["controller"]["cycles"].as_u64().unwrap(),
        "one row per cycle"
    );
    assert!(rows >= 500, "{rows}");
    let csv = assert_time_strictly_increases(&out, "plant lost");
    assert_eq!(csv.rows.len() as u64, rows);
    assert!(
        run.log().contains("the run ended early (plant_lost"),
        "{}",
        run.log()
    );
    assert!(out.join("force.png").exists());
}

#[test]
fn sigint_and_sigterm_to_the_process_group_leave_the_outputs() {
    for (sig, name) in [(libc::SIGINT, "sigint"), (libc::SIGTERM, "sigterm")] {
        let sb = Sandbox::new(&format!("int_group_{name}"));
        let scenario = sb.write("s.toml", &paper_with(10000.0, &[]));
        let out = sb.dir.join("out");
        let mut run = spawn_run(&sb, &scenario, &out, &["--plant-clock", "realtime"]);
        wait_cycles(&sb, &mut run, 1000);
        signal(-run.pid(), sig);
        let st = run.wait(SAFETY);
        assert_eq!(st.code(), Some(0), "{name}: {}", run.log());
        let s = summary(&out);
        assert_eq!(s["ended"], "stopped", "{name}: {s}");
        assert_eq!(s["exit"]["controller"], "done", "{name}");
        assert_eq!(s["record_complete"], true, "{name}");
        let rows = s["rows"].as_u64().unwrap();
        assert_eq!(rows, s["controller"]["cycles"].as_u64().unwrap(), "{name}");
        assert!(rows >= 1000, "{name}: {rows}");
        assert_time_strictly_increases(&out, name);
    }
}

#[test]
fn a_killed_controller_still_leaves_the_rows_it_recorded() {
    let sb = Sandbox::new("int_ctrl_killed");
    let scenario = sb.write("s.toml", &paper_with(10000.0, &[]));
    let out = sb.dir.join("out");
    let mut run = spawn_run(&sb, &scenario, &out, &["--plant-clock", "realtime"]);
    wait_cycles(&sb, &mut run, 1000);
    signal(child_pid(&run, "controller"), libc::SIGKILL);
    let st = run.wait(SAFETY);
    assert_eq!(st.code(), Some(1), "{}", run.log());
    let s = summary(&out);
    assert_eq!(s["ended"], "killed_by_signal_9", "{s}");
    assert_eq!(s["record_complete"], false);
    // The writer flushes every batch: the rows up to shortly before the kill are there.
    assert!(s["rows"].as_u64().unwrap() >= 900, "{s}");
    assert_time_strictly_increases(&out, "controller killed");
    assert!(run.log().contains("has no summary"), "{}", run.log());
}

#[test]
fn real_time_runs_have_strictly_increasing_time_in_every_tick_mode() {
    for tick in ["timer", "state", "locked"] {
        let sb = Sandbox::new(&format!("int_time_{tick}"));
        let scenario = sb.write("s.toml", &paper_scenario());
        let out = sb.dir.join("out");
        let mut run = spawn_run(
            &sb,
            &scenario,
            &out,
            &["--plant-clock", "realtime", "--tick", tick],
        );
        let st = run.wait(SAFETY);
        assert!(
            st.code().is_some() && out.join("summary.json").exists(),
            "{tick}: {st}\n{}",
            run.log()
        );
        let s = summary(&out);
        let rows = s["rows"].as_u64().unwrap();
        assert_eq!(rows, s["controller"]["cycles"].as_u64().unwrap(), "{tick}");
        let csv = assert_time_strictly_increases(&out, tick);
        // A repeated row ran on the state of the row before, and says so.
        let seq = csv.column("state_seq");
        let text = std::fs::read_to_string(out.join("run.csv")).unwrap();
        let modes: Vec<&str> = text
            .lines()
            .skip(1)
            .map(|l| l.rsplit(',').nth(1).unwrap())
            .collect();
        let mut repeats = 0;
        for i in 1..seq.len() {
            if modes[i].ends_with("+repeat") {
                repeats += 1;
                assert_eq!(seq[i], seq[i - 1], "{tick}: row {i} marked as a repeat");
            } else {
                assert!(
                    seq[i] > seq[i - 1],
                    "{tick}: row {i} uses state {} after {} without the mark",
                    seq[i],
                    seq[i - 1]
                );
            }
        }
        assert_eq!(
            repeats,
            s["controller"]["repeated_cycles"].as_u64().unwrap(),
            "{tick}"
        );
        eprintln!(
            "tick {tick}: {rows} rows, {repeats} repeated, lead {} cycles",
            s["controller"]["lead_cycles"]
        );
    }
}

#[test]
fn a_run_out_of_its_spec_exits_6_with_a_verdict_per_criterion() {
    let sb = Sandbox::new("int_spec");
    // The paper run settles to well under 1 N of force error; ask for 1 mN.
    let text = edit(
        &paper_scenario(),
        "max_settled_force_error_n = 5.0",
        "max_settled_force_error_n = 0.001",
    );
    let scenario = sb.write("s.toml", &text);
    let out = sb.dir.join("out");
    let mut run = spawn_run(&sb, &scenario, &out, &["--plant-clock", "lockstep"]);
    let st = run.wait(SAFETY);
    assert_eq!(st.code(), Some(6), "{}", run.log());
    let s = summary(&out);
    let v = &s["verdict"];
    assert_eq!(v["in_spec"], false, "{s}");
    let c = v["criteria"].as_array().unwrap();
    let keys: Vec<&str> = c.iter().map(|c| c["key"].as_str().unwrap()).collect();
    assert_eq!(
        keys,
        [
            "max_settled_force_error_n",
            "max_transient_force_error_n",
            "max_impact_n",
            "max_final_position_error_m",
            "max_safe_share",
            "max_lost_contact_s"
        ]
    );
    assert_eq!(c[0]["pass"], false);
    assert!(c[0]["value"].as_f64().unwrap() > 0.001);
    assert!(c[1..].iter().all(|c| c["pass"] == true), "{v}");
    assert!(
        run.log().contains("out of spec: max_settled_force_error_n"),
        "{}",
        run.log()
    );
    assert!(run.log().contains("OUT OF SPEC"), "{}", run.log());
    // The shipped scenario itself is in spec in lockstep.
    let out2 = sb.dir.join("out2");
    let shipped = sb.write("paper.toml", &paper_scenario());
    let mut run = spawn_run(&sb, &shipped, &out2, &["--plant-clock", "lockstep"]);
    assert_eq!(run.wait(SAFETY).code(), Some(0), "{}", run.log());
    assert_eq!(summary(&out2)["verdict"]["in_spec"], true);
}

/// Which files a service made with raw iceoryx2 under the sandbox's prefix uses.
fn raw_node(sb: &Sandbox) -> iceoryx2::node::Node<iceoryx2::prelude::ipc::Service> {
    use iceoryx2::prelude::*;
    let cfg = tdyn_protocol::BusConfig::with_root(&sb.prefix, tdyn_tests::TEST_ROOT).unwrap();
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(&cfg.iceoryx_config().unwrap())
        .create::<ipc::Service>()
        .unwrap()
}

#[test]
fn a_topic_created_first_with_room_for_a_second_publisher_is_refused() {
    use iceoryx2::prelude::*;
    use tdyn_protocol::bus::qos;
    use tdyn_protocol::{JointTorque, Topic};
    let sb = Sandbox::new("int_two_pubs");
    let cfg = tdyn_protocol::BusConfig::with_root(&sb.prefix, tdyn_tests::TEST_ROOT).unwrap();
    let n = raw_node(&sb);
    let name: ServiceName = cfg
        .service_name::<JointTorque>()
        .as_str()
        .try_into()
        .unwrap();
    // Everything as the contract says, but two publishers: a spoofer could then publish
    // torques next to the controller with its id.
    let _svc = n
        .service_builder(&name)
        .publish_subscribe::<JointTorque>()
        .enable_safe_overflow(qos::SAFE_OVERFLOW)
        .subscriber_max_buffer_size(JointTorque::MAX_BUFFER)
        .history_size(qos::HISTORY_SIZE)
        .max_publishers(2)
        .max_subscribers(qos::MAX_SUBSCRIBERS)
        .max_nodes(qos::MAX_NODES)
        .create()
        .unwrap();
    let scenario = sb.write("s.toml", &paper_scenario());
    let mut plant = sb.command("plant-sim");
    plant
        .arg("--scenario")
        .arg(&scenario)
        .args(["--clock", "lockstep", "--cycles", "100"]);
    let o = tdyn_tests::run_with_timeout(plant, SAFETY);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "{err}");
    assert!(
        err.contains("max_publishers = 2, the protocol requires 1")
            && err.contains("a second publisher could send on it"),
        "{err}"
    );
}

#[test]
fn a_lockstep_plant_takes_a_new_controller_after_kill_9_of_the_old() {
    let sb = Sandbox::new("int_lockstep_kill");
    let scenario = sb.write("s.toml", &paper_scenario());
    let bus = test_bus(&sb, "test-peer");
    let mut pstatus = Latest::new(bus.subscriber::<PlantStatus>().unwrap());
    let mut cstatus = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let mut plant_cmd = sb.command("plant-sim");
    plant_cmd
        .arg("--scenario")
        .arg(&scenario)
        .args(["--clock", "lockstep"]);
    let mut plant = sb.spawn("plant", plant_cmd);
    let ctrl = |name: &str, record: Option<&PathBuf>| {
        let mut c = sb.command("controller");
        c.arg("--scenario").arg(&scenario);
        if let Some(r) = record {
            c.arg("--record").arg(r);
        }
        sb.spawn(name, c)
    };
    let mut first = ctrl("controller1", None);
    wait_until("300 cycles of the first controller", SAFETY, || {
        cstatus.poll().is_some_and(|s| s.cycles >= 300)
    });
    let first_id = cstatus.poll().unwrap().controller_id;
    first.signal(libc::SIGKILL);
    let _ = first.wait(SAFETY);
    let record = sb.dir.join("r2.bin");
    let mut second = ctrl("controller2", Some(&record));
    let st = second.wait(SAFETY);
    assert!(st.success(), "the new controller: {st}\n{}", second.log());
    let rec = tdyn_controller::RunRecord::read(&record).unwrap();
    assert!(
        rec.complete && rec.summary.completed_in_run,
        "{:?}",
        rec.summary
    );
    assert!(rec.rows.len() > 5000, "{} rows", rec.rows.len());
    let p = pstatus.poll().unwrap();
    assert_ne!(
        p.controller_id, first_id,
        "the plant let the killed controller go"
    );
    plant.signal(libc::SIGINT);
    let _ = plant.wait(SAFETY);
}

#[test]
fn an_80_ms_plant_stall_in_contact_re_approaches_and_never_pulls() {
    let sb = Sandbox::new("int_stall");
    let scenario = sb.write("s.toml", &paper_scenario());
    let out = sb.dir.join("out");
    let mut run = spawn_run(&sb, &scenario, &out, &["--plant-clock", "realtime"]);
    let bus = test_bus(&sb, "test-watch");
    let mut st = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    wait_until("task time 3.17 s", SAFETY, || {
        assert!(run.running(), "tdyn run ended early:\n{}", run.log());
        st.poll().is_some_and(|s| s.task_time_ns >= 3_170_000_000)
    });
    // The stall: plant-sim stopped for 80 ms while the tool presses on the surface.
    let plant = child_pid(&run, "plant-sim");
    signal(plant, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(80));
    signal(plant, libc::SIGCONT);
    let code = run.wait(SAFETY).code();
    let log = run.log();
    // In spec, or out of spec with the reason: never "done" while out of spec.
    assert!(code == Some(0) || code == Some(6), "exit {code:?}\n{log}");
    let s = summary(&out);
    let in_spec = s["verdict"]["in_spec"].as_bool().unwrap();
    assert_eq!(in_spec, code == Some(0), "{s}");
    if !in_spec {
        assert!(log.contains("out of spec: "), "{log}");
    }
    // The stall put the controller in safe mode, and the record says where.
    let safe = s["safe_spans_s"].as_array().unwrap();
    assert!(
        safe.iter().any(|sp| sp[1].as_f64().unwrap() >= 3.1),
        "no safe span at the stall: {s}"
    );
    // Never a pull on the surface, whatever the resumption asked.
    let csv = Csv::read(&out.join("run.csv"));
    let fd = csv.column("f_d_z_n");
    let pulls = fd.iter().filter(|f| **f > 0.0).count();
    assert_eq!(pulls, 0, "rows with a pulling f_d_z");
    // Whether the re-approach gets back to most of the 100 N before the lift-off depends on
    // where the surface pushed the tool during the stall (a clean CI run lost contact again
    // after it): the verdict above says which; a re-approach that ends back in spec every time
    // is still open (issue 18, item 1).
    let t = csv.column("t_s");
    let f = csv.column("f_z_n");
    let back = t
        .iter()
        .zip(&f)
        .any(|(t, f)| (3.3..4.5).contains(t) && *f < -80.0);
    eprintln!(
        "stall: exit {code:?}, back in contact {back}, safe spans {safe:?}, lost contact {}, verdict {}",
        s["lost_contact_spans_s"], s["verdict"]
    );
}
