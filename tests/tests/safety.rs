//! One owner per robot, resumption without jumps, a braked start, and peers that are lost or
//! half started, with the real binaries over real iceoryx2. Everything is counted (refusals,
//! rejected and clamped torques, the largest applied torque step, cycles); the timeouts only
//! keep a hung child from hanging the suite.

use std::path::{Path, PathBuf};
use std::time::Duration;

use tdyn_protocol::{ControllerStatus, JointTorque, PlantStatus, Sub};
use tdyn_tests::{
    Csv, Proc, Sandbox, edit, paper_scenario, read_plant_summary, run_with_timeout, test_bus,
    wait_until,
};

const SAFETY: Duration = Duration::from_secs(60);
/// `tau_rate_max_nm_per_s * period_s` of the paper scenario, controller and plant [N m].
const TAU_STEP_MAX_NM: f64 = 150.0;
/// `tau_max_nm` of the paper scenario's plant [N m].
const PLANT_TAU_MAX_NM: f64 = 1500.0;

fn checked_paper() -> String {
    let text = paper_scenario();
    for line in [
        "tau_rate_max_nm_per_s = [1.5e5, 1.5e5]",
        "tau_max_nm = [1500.0, 1500.0]   # the plant's own",
        "hold_cycles = 20 ",
    ] {
        assert!(
            text.contains(line),
            "the constants of this test assume {line:?} in paper.toml"
        );
    }
    text
}

fn plant(sb: &Sandbox, scenario: &Path, extra: &[&str]) -> std::process::Command {
    let mut c = sb.command("plant-sim");
    c.arg("--scenario").arg(scenario).args(extra);
    c
}

fn controller(sb: &Sandbox, scenario: &Path, extra: &[&str]) -> std::process::Command {
    let mut c = sb.command("controller");
    c.arg("--scenario").arg(scenario).args(extra);
    c
}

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
        if let Some(v) = self.sub.take_latest().expect("receive") {
            self.last = Some(v);
        }
        self.last
    }
}

fn exit_code(p: &mut Proc) -> Option<i32> {
    p.wait(SAFETY).code()
}

/// A second controller on a running robot's prefix is refused at start (exit 4) with a
/// message naming the running one's pid; a second plant likewise. The running pair carries
/// on, and the plant never sees a torque of another controller.
#[test]
fn a_second_controller_or_plant_is_refused_naming_the_running_one() {
    let sb = Sandbox::new("second_owner");
    let scenario = sb.write("s.toml", &checked_paper());
    let summary = sb.dir.join("plant.bin");
    let bus = test_bus(&sb, "test-peer");
    let mut status = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let mut plant1 = sb.spawn(
        "plant1",
        plant(
            &sb,
            &scenario,
            &[
                "--clock",
                "realtime",
                "--summary",
                summary.to_str().unwrap(),
            ],
        ),
    );
    let mut ctrl1 = sb.spawn(
        "controller1",
        controller(&sb, &scenario, &["--tick", "timer", "--forever"]),
    );
    wait_until("the first controller running", SAFETY, || {
        status.poll().is_some_and(|s| s.cycles > 200)
    });

    let mut ctrl2 = sb.spawn("controller2", controller(&sb, &scenario, &["--forever"]));
    assert_eq!(exit_code(&mut ctrl2), Some(4), "{}", ctrl2.log());
    let log = ctrl2.log();
    assert!(
        log.contains("another controller is running on prefix")
            && log.contains(&format!("pid {}", ctrl1.pid())),
        "the refusal names the running controller:\n{log}"
    );
    let mut plant2 = sb.spawn("plant2", plant(&sb, &scenario, &["--clock", "realtime"]));
    assert_eq!(exit_code(&mut plant2), Some(4), "{}", plant2.log());
    let log = plant2.log();
    assert!(
        log.contains("another plant is running on prefix")
            && log.contains(&format!("pid {}", plant1.pid())),
        "the refusal names the running plant:\n{log}"
    );
    // A foreign process cannot even publish a torque on the running robot: one publisher per
    // topic, the controller's.
    let err = bus.publisher::<JointTorque>().unwrap_err().to_string();
    assert!(err.contains("one publisher"), "{err}");

    let before = status.poll().unwrap().cycles;
    wait_until("the first controller carrying on", SAFETY, || {
        status.poll().is_some_and(|s| s.cycles > before + 200)
    });
    assert!(ctrl1.running() && plant1.running());
    ctrl1.signal(libc::SIGINT);
    assert_eq!(exit_code(&mut ctrl1), Some(0), "{}", ctrl1.log());
    plant1.signal(libc::SIGINT);
    assert_eq!(exit_code(&mut plant1), Some(0), "{}", plant1.log());
    let s = read_plant_summary(&summary);
    eprintln!(
        "second owner: controller and plant refused; plant {} cycles, {} foreign torques",
        s.cycles, s.foreign_torques
    );
    assert_eq!((s.foreign_torques, s.rejected_torques), (0, 0));
}

/// Any process that gets to command a plant (here a rogue that grabbed the torque topic
/// before any controller) is held to the plant's own limits: it asks for 5000 N m, then for
/// +-5000 N m in alternate cycles; the arm never feels more than the plant's saturation nor
/// a step beyond its rate limit, and every clamp is counted. The real controller then cannot start on the
/// robot (the topic has one publisher) and says so.
#[test]
fn whatever_a_rogue_publishes_the_plant_applies_within_its_own_limits() {
    let sb = Sandbox::new("rogue");
    let scenario = sb.write("s.toml", &checked_paper());
    let summary = sb.dir.join("plant.bin");
    let mut plant1 = sb.spawn(
        "plant",
        plant(
            &sb,
            &scenario,
            &[
                "--clock",
                "realtime",
                "--summary",
                summary.to_str().unwrap(),
            ],
        ),
    );
    let bus = test_bus(&sb, "test-rogue");
    let rogue = bus.publisher::<JointTorque>().unwrap();
    let mut pstatus = Latest::new(bus.subscriber::<PlantStatus>().unwrap());
    let mut k = 0u64;
    wait_until("the plant applying the rogue's torques", SAFETY, || {
        let mut t = JointTorque {
            seq: k,
            dof: 2,
            mode: tdyn_protocol::ControllerMode::Run as u32,
            controller_id: 0xbad,
            ..JointTorque::default()
        };
        let sign = if k < 1000 || k.is_multiple_of(2) {
            1.0
        } else {
            -1.0
        };
        t.tau_nm[..2].copy_from_slice(&[5000.0 * sign, -5000.0 * sign]);
        rogue.publish(&t).unwrap();
        k += 1;
        std::thread::sleep(Duration::from_millis(1));
        pstatus
            .poll()
            .is_some_and(|s| s.controller_id == 0xbad && s.cycles > 1500)
            && k > 1500
    });
    let mut ctrl = sb.spawn("controller", controller(&sb, &scenario, &[]));
    assert_eq!(exit_code(&mut ctrl), Some(4), "{}", ctrl.log());
    assert!(ctrl.log().contains("one publisher"), "{}", ctrl.log());
    plant1.signal(libc::SIGINT);
    assert_eq!(exit_code(&mut plant1), Some(0), "{}", plant1.log());
    let s = read_plant_summary(&summary);
    eprintln!(
        "rogue: {k} commands of +-5000 N m sent; plant {} cycles, {} saturated, {} rate limited, largest applied torque {:.1} N m, largest step {:.3} N m",
        s.cycles,
        s.saturated_torques,
        s.rate_limited_torques,
        s.max_abs_torque_nm,
        s.max_command_step_nm
    );
    assert!(s.rate_limited_torques > 100, "{s:?}");
    assert!(s.saturated_torques > 500, "{s:?}");
    assert!(
        s.max_abs_torque_nm <= PLANT_TAU_MAX_NM,
        "the arm felt {} N m",
        s.max_abs_torque_nm
    );
    assert!(
        s.max_command_step_nm <= TAU_STEP_MAX_NM * (1.0 + 1e-6),
        "the arm felt a step of {} N m",
        s.max_command_step_nm
    );
}

/// A controller stopped (SIGSTOP) for half a second: the plant holds, then brakes; when the
/// controller continues, its rate limit starts from the torque the plant applies, so the
/// torque the arm feels never steps by more than the rate limit (it used to jump 161 N m).
#[test]
fn a_stalled_controller_resumes_from_the_applied_torque() {
    let sb = Sandbox::new("stall");
    let scenario = sb.write("s.toml", &checked_paper());
    let summary = sb.dir.join("plant.bin");
    let record = sb.dir.join("record.bin");
    let bus = test_bus(&sb, "test-peer");
    let mut status = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let mut pstatus = Latest::new(bus.subscriber::<PlantStatus>().unwrap());
    let mut plant1 = sb.spawn(
        "plant",
        plant(
            &sb,
            &scenario,
            &[
                "--clock",
                "realtime",
                "--summary",
                summary.to_str().unwrap(),
            ],
        ),
    );
    let mut ctrl = sb.spawn(
        "controller",
        controller(
            &sb,
            &scenario,
            &[
                "--tick",
                "timer",
                "--forever",
                "--record",
                record.to_str().unwrap(),
            ],
        ),
    );
    // In contact, pressing: the torque the arm holds is far from the safe torque.
    wait_until("1500 controller cycles", SAFETY, || {
        status.poll().is_some_and(|s| s.cycles > 1500)
    });
    ctrl.signal(libc::SIGSTOP);
    wait_until("the plant in its safe torque", SAFETY, || {
        pstatus
            .poll()
            .is_some_and(|s| s.flags & tdyn_protocol::plant_flags::SAFE_TORQUE != 0)
    });
    std::thread::sleep(Duration::from_millis(500));
    ctrl.signal(libc::SIGCONT);
    let at = status.poll().unwrap().cycles;
    wait_until("1000 cycles after the stall", SAFETY, || {
        status.poll().is_some_and(|s| s.cycles > at + 1000)
    });
    ctrl.signal(libc::SIGINT);
    assert_eq!(exit_code(&mut ctrl), Some(0), "{}", ctrl.log());
    plant1.signal(libc::SIGINT);
    assert_eq!(exit_code(&mut plant1), Some(0), "{}", plant1.log());
    let s = read_plant_summary(&summary);
    let rec = tdyn_controller::RunRecord::read(&record).unwrap();
    eprintln!(
        "stall: plant safe entries {}, largest applied step {:.3} N m (limit {TAU_STEP_MAX_NM}), controller rate-limit restarts {}, plant clamps {}",
        s.safe_entries, s.max_command_step_nm, rec.summary.reseeds, s.rate_limited_torques
    );
    assert!(s.safe_entries >= 1);
    assert!(
        s.max_command_step_nm <= TAU_STEP_MAX_NM * (1.0 + 1e-6),
        "the arm felt a step of {} N m after the stall",
        s.max_command_step_nm
    );
    assert!(rec.summary.reseeds >= 2, "the start and the resumption");
}

/// The plant holds the arm on its brakes until a controller commands it: started 300 ms
/// after the plant, a controller sees the arm where it started, and the impact (the paper's
/// task, in real time) peaks where it does in lockstep, run after run.
#[test]
fn a_late_controller_finds_the_arm_at_rest_and_the_impact_is_the_same() {
    let sb = Sandbox::new("braked");
    // The paper's approach and impact only: 0.5 s, no moves.
    let full = edit(&checked_paper(), "duration_s = 6.0", "duration_s = 0.5");
    let text = full[..full.find("[[task.position]]").expect("the paper's moves")].to_string();
    let scenario = sb.write("s.toml", &text);
    let mut peaks = Vec::new();
    for run in 0..3 {
        let summary = sb.dir.join(format!("plant{run}.bin"));
        let record = sb.dir.join(format!("record{run}.bin"));
        let mut p = sb.spawn(
            &format!("plant{run}"),
            plant(
                &sb,
                &scenario,
                &[
                    "--clock",
                    "realtime",
                    "--summary",
                    summary.to_str().unwrap(),
                ],
            ),
        );
        std::thread::sleep(Duration::from_millis(300));
        let mut c = sb.spawn(
            &format!("controller{run}"),
            controller(
                &sb,
                &scenario,
                &["--tick", "state", "--record", record.to_str().unwrap()],
            ),
        );
        assert_eq!(exit_code(&mut c), Some(0), "{}", c.log());
        p.signal(libc::SIGINT);
        assert_eq!(exit_code(&mut p), Some(0), "{}", p.log());
        let s = read_plant_summary(&summary);
        let rec = tdyn_controller::RunRecord::read(&record).unwrap();
        let start = rec.rows[0].x_m;
        let peak = rec.rows.iter().map(|r| -r.f_n[1]).fold(0.0_f64, f64::max);
        eprintln!(
            "braked start {run}: {} cycles on the brakes, tip at ({:.6}, {:.6}) at the first cycle, impact peak {peak:.1} N",
            s.braked_cycles, start[0], start[1]
        );
        assert!(
            s.braked_cycles > 100,
            "the plant held the arm while waiting"
        );
        assert!(
            (start[0] - 2.05).abs() < 1e-9 && (start[1] - 0.002).abs() < 1e-9,
            "the arm did not move before the controller came: {start:?}"
        );
        peaks.push(peak);
    }
    // Lockstep: 216 N (README). Real time adds sample delay, not a fall before the start.
    for p in &peaks {
        assert!((200.0..240.0).contains(p), "impact peaks {peaks:?}");
    }
}

/// A lockstep plant killed mid-task: the controller goes safe at the lockstep timeout and ends
/// the run when the plant-lost window passes, with exit 4 and a message, instead of running
/// one cycle per timeout for hours.
#[test]
fn a_lost_lockstep_plant_ends_the_run_with_a_message() {
    let sb = Sandbox::new("lockstep_lost");
    let text = edit(
        &paper_scenario(),
        "lockstep_timeout_s = 2.0",
        "lockstep_timeout_s = 0.5\nplant_lost_s = 1.5",
    );
    let scenario = sb.write("s.toml", &text);
    let record = sb.dir.join("record.bin");
    let bus = test_bus(&sb, "test-peer");
    let mut status = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let mut p = sb.spawn("plant", plant(&sb, &scenario, &["--clock", "lockstep"]));
    let mut c = sb.spawn(
        "controller",
        controller(&sb, &scenario, &["--record", record.to_str().unwrap()]),
    );
    wait_until("1000 lockstep cycles", SAFETY, || {
        status.poll().is_some_and(|s| s.cycles > 1000)
    });
    p.signal(libc::SIGKILL);
    let _ = p.wait(SAFETY);
    assert_eq!(exit_code(&mut c), Some(4), "{}", c.log());
    let log = c.log();
    assert!(
        log.contains("the plant on prefix") && log.contains("is gone"),
        "{log}"
    );
    assert!(log.contains("entered safe mode"), "{log}");
    let rec = tdyn_controller::RunRecord::read(&record).unwrap();
    let after_kill = rec.rows.iter().filter(|r| r.mode == 2).count();
    eprintln!(
        "lockstep plant lost: {} rows, {after_kill} in safe mode after the kill; the run ended",
        rec.rows.len()
    );
    assert!(rec.complete && (1..10).contains(&after_kill));
}

/// A task whose force never stays valid (the watchdog's force limit below the push) ends in
/// safe mode: the controller says so and exits 5, and `tdyn run` passes that on.
#[test]
fn a_task_that_ends_in_safe_mode_exits_5() {
    let sb = Sandbox::new("safe_end");
    let text = edit(
        &paper_scenario(),
        "f_limit_n = [5000.0, 5000.0]",
        "f_limit_n = [5000.0, 50.0]",
    );
    let scenario = sb.write("s.toml", &text);
    let out = sb.dir.join("out");
    let mut cmd = sb.command("tdyn");
    cmd.args(["run", "--quiet", "--plant-clock", "lockstep", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&out);
    let o = run_with_timeout(cmd, SAFETY);
    let err = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(5), "{err}\n{stdout}");
    assert!(
        err.contains("did not complete in run mode") || stdout.contains("safe mode"),
        "{err}\n{stdout}"
    );
}

/// Beside CPU-bound work on every core, two lockstep runs of the tracking scenario (the one
/// that once lost its first force sample under load) give byte-identical results.
#[test]
fn lockstep_runs_are_byte_identical_on_a_loaded_machine() {
    let sb = Sandbox::new("loaded_lockstep");
    let scenario =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/position_tracking.toml");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let burners: Vec<_> = (0..5)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let run = |tag: &str| -> PathBuf {
        let out = sb.dir.join(tag);
        let mut cmd = sb.command("tdyn");
        cmd.args(["run", "--quiet", "--plant-clock", "lockstep", "--scenario"])
            .arg(&scenario)
            .arg("--out")
            .arg(&out)
            .args(["--prefix", &format!("{}-{tag}", sb.prefix)]);
        let o = run_with_timeout(cmd, SAFETY);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        out.join("run.csv")
    };
    let runs: Vec<PathBuf> = (0..3).map(|i| run(&format!("r{i}"))).collect();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for b in burners {
        b.join().unwrap();
    }
    let first = std::fs::read(&runs[0]).unwrap();
    for r in &runs[1..] {
        assert!(
            std::fs::read(r).unwrap() == first,
            "{} differs from {}",
            r.display(),
            runs[0].display()
        );
    }
    assert!(Csv::read(&runs[0]).rows.len() > 2000);
}

/// The logger and record threads run at normal priority and unpinned, whatever the loop gets
/// (they start before the real-time setup): read from /proc while a controller runs with
/// SCHED_FIFO on CPU 0.
#[test]
fn helper_threads_run_at_normal_priority_and_unpinned() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: needs root (SCHED_FIFO) to give the loop a real-time priority");
        return;
    }
    let sb = Sandbox::new("thread_rt");
    let text = format!(
        "{}\n[controller.rt]\npriority = 30\ncpu = 0\n",
        paper_scenario()
    );
    let scenario = sb.write("s.toml", &text);
    let record = sb.dir.join("record.bin");
    let bus = test_bus(&sb, "test-peer");
    let mut status = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let mut p = sb.spawn("plant", plant(&sb, &scenario, &["--clock", "realtime"]));
    let mut c = sb.spawn(
        "controller",
        controller(
            &sb,
            &scenario,
            &["--forever", "--record", record.to_str().unwrap()],
        ),
    );
    wait_until("the controller running", SAFETY, || {
        status.poll().is_some_and(|s| s.cycles > 300)
    });
    let threads = std::fs::read_dir(format!("/proc/{}/task", c.pid())).unwrap();
    let mut seen = Vec::new();
    for t in threads.flatten() {
        let dir = t.path();
        let comm = std::fs::read_to_string(dir.join("comm")).unwrap_or_default();
        let stat = std::fs::read_to_string(dir.join("stat")).unwrap_or_default();
        let fields: Vec<&str> = stat
            .rsplit_once(')')
            .map(|(_, r)| r.split_whitespace().collect())
            .unwrap_or_default();
        // After the name: field 3 is index 0, so policy (field 41) is index 38.
        let policy: u32 = fields.get(38).and_then(|p| p.parse().ok()).unwrap_or(99);
        let status = std::fs::read_to_string(dir.join("status")).unwrap_or_default();
        let cpus = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap_or("")
            .trim()
            .to_string();
        seen.push((comm.trim().to_string(), policy, cpus));
    }
    c.signal(libc::SIGINT);
    assert_eq!(exit_code(&mut c), Some(0), "{}", c.log());
    p.signal(libc::SIGINT);
    let _ = exit_code(&mut p);
    eprintln!("controller threads (name, policy, cpus): {seen:?}");
    let main = seen.iter().find(|(n, _, _)| n == "controller").unwrap();
    assert_eq!(
        (main.1, main.2.as_str()),
        (1, "0"),
        "the loop: SCHED_FIFO on CPU 0"
    );
    for name in ["tdyn-ctrl-log", "tdyn-ctrl-rec"] {
        let t = seen
            .iter()
            .find(|(n, _, _)| n == name)
            .unwrap_or_else(|| panic!("no thread {name}: {seen:?}"));
        assert_eq!(t.1, 0, "{name} runs SCHED_OTHER");
        assert_ne!(t.2, "0", "{name} is not pinned to the loop's CPU");
    }
}

/// Plants killed in their first milliseconds, over and over, may leave half-created
/// services; the next start on the same prefix detects and removes them and runs.
#[test]
fn plants_killed_while_starting_leave_nothing_that_blocks_the_prefix() {
    let sb = Sandbox::new("killed_start");
    let scenario = sb.write("s.toml", &paper_scenario());
    for k in 0..15u64 {
        let mut p = sb.spawn(
            &format!("short{k}"),
            plant(&sb, &scenario, &["--clock", "lockstep"]),
        );
        std::thread::sleep(Duration::from_micros(500 + 700 * k));
        p.signal(libc::SIGKILL);
        let _ = p.wait(SAFETY);
    }
    let out = sb.dir.join("out");
    let mut cmd = sb.command("tdyn");
    cmd.args([
        "run",
        "--quiet",
        "--plant-clock",
        "lockstep",
        "--prefix",
        &sb.prefix,
    ])
    .arg("--out")
    .arg(&out);
    let o = run_with_timeout(cmd, SAFETY);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "a run after the killed starts: {err}");
    assert!(!err.contains("HangsInCreation"), "{err}");
    eprintln!(
        "15 plants killed while starting; the next run: {}",
        if err.contains("half created") {
            "removed half-created services and ran"
        } else {
            "found nothing to remove and ran"
        }
    );
}
