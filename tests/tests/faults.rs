//! Process faults and bad samples, with the real binaries over real iceoryx2: a plant or a
//! controller killed with SIGKILL mid-run and restarted, NaN / out-of-range / backwards
//! samples injected by a test peer acting as the plant, and ctrl-c. Everything is counted in
//! cycles and sequence numbers; the timeouts only keep a hung child from hanging the suite.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tdyn_controller::RunRecord;
use tdyn_protocol::{
    ControllerMode, ControllerStatus, ForceSensor, JointState, JointTorque, PlantStatus, Sub,
    Topic, plant_flags, sensor_flags,
};
use tdyn_tests::{
    Proc, Sandbox, children_of, edit, paper_scenario, paper_start_q, pid_alive, read_plant_summary,
    test_bus, wait_until,
};

/// Safety timeout for anything that should take a few seconds.
const SAFETY: Duration = Duration::from_secs(60);

/// The paper scenario's watchdog and limits (asserted to be in the file below).
const STALE_CYCLES: usize = 5;
const HOLD_CYCLES: u64 = 20;
/// `tau_rate_max_nm_per_s * period_s` of the paper scenario [N m per cycle].
const TAU_STEP_MAX_NM: f64 = 1.5e5 * 0.001;
const SAFE_DAMPING: f64 = 60.0;

fn scenario_checked() -> String {
    let text = paper_scenario();
    for line in [
        "stale_cycles = 5 ",
        "recover_cycles = 50 ",
        "hold_cycles = 20 ",
        "tau_rate_max_nm_per_s = [1.5e5, 1.5e5]",
        "safe_damping_nms_per_rad = [60.0, 60.0]",
        "period_s = 0.001 ",
    ] {
        assert!(
            text.contains(line),
            "the constants of this test assume {line:?} in paper.toml"
        );
    }
    text
}

fn plant_cmd(sb: &Sandbox, scenario: &Path, extra: &[&str]) -> std::process::Command {
    let mut c = sb.command("plant-sim");
    c.arg("--scenario").arg(scenario).args(extra);
    c
}

fn controller_cmd(sb: &Sandbox, scenario: &Path, extra: &[&str]) -> std::process::Command {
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

fn ctrl_cycles(s: &mut Latest<ControllerStatus>) -> u64 {
    s.poll().map_or(0, |s| s.cycles)
}

fn wait_exit_ok(p: &mut Proc) {
    let st = p.wait(SAFETY);
    assert!(
        st.success(),
        "{} exited with {st}; log:\n{}",
        p.name,
        p.log()
    );
}

/// Largest change between two torques over the arm's two joints.
fn max_abs_step(a: &[f64], b: &[f64]) -> f64 {
    (a[0] - b[0]).abs().max((a[1] - b[1]).abs())
}

// -----------------------------------------------------------------------------------------

/// SIGKILL of the plant mid-run: the controller (own timer) goes safe within its stale
/// window, counted in cycles, with the stale reason logged once; it never publishes a
/// non-finite torque; a new plant on the same prefix starts despite the dead one's leftovers
/// and the controller returns to run mode after `recover_cycles` good cycles.
#[test]
fn plant_killed_controller_goes_safe_within_stale_window_and_resumes_with_new_plant() {
    let sb = Sandbox::new("plant_kill");
    // 4 s of task: the lift-off moves to 3.5-3.9 s (no segment may end after the task).
    let text = edit(&scenario_checked(), "duration_s = 6.0", "duration_s = 4.0")
        .replace("start_s = 4.5\nend_s = 5.0", "start_s = 3.5\nend_s = 3.9");
    assert!(
        text.contains("start_s = 3.5\nend_s = 3.9\nto_n"),
        "scenario edit applied"
    );
    let scenario = sb.write("s.toml", &text);
    let record = sb.dir.join("record.bin");
    let bus = test_bus(&sb, "test-peer");
    let mut status = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());

    let mut plant1 = sb.spawn(
        "plant1",
        plant_cmd(&sb, &scenario, &["--clock", "realtime"]),
    );
    let mut ctrl = sb.spawn(
        "controller",
        controller_cmd(
            &sb,
            &scenario,
            &["--tick", "timer", "--record", record.to_str().unwrap()],
        ),
    );
    wait_until("the controller's 1000th cycle", SAFETY, || {
        ctrl_cycles(&mut status) >= 1000
    });
    plant1.signal(libc::SIGKILL);
    let st = plant1.wait(SAFETY);
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&st),
        Some(libc::SIGKILL)
    );
    let at_kill = ctrl_cycles(&mut status);
    wait_until("1000 controller cycles without a plant", SAFETY, || {
        ctrl_cycles(&mut status) >= at_kill + 1000
    });
    assert!(
        ctrl.running(),
        "controller died with the plant:\n{}",
        ctrl.log()
    );
    let mut plant2 = sb.spawn(
        "plant2",
        plant_cmd(&sb, &scenario, &["--clock", "realtime"]),
    );
    // A second of the task in safe mode: it did not complete in run mode, and says so.
    let st = ctrl.wait(SAFETY);
    assert_eq!(st.code(), Some(5), "controller:\n{}", ctrl.log());
    assert!(
        ctrl.log().contains("did not complete in run mode"),
        "{}",
        ctrl.log()
    );
    assert!(
        plant2.running(),
        "the new plant did not keep running on the dead plant's prefix:\n{}",
        plant2.log()
    );
    plant2.signal(libc::SIGINT);
    wait_exit_ok(&mut plant2);
    assert!(
        !plant2.log().contains("ERROR"),
        "new plant: {}",
        plant2.log()
    );

    let rec = RunRecord::read(&record).expect("record");
    let rows = &rec.rows;
    assert_eq!(rec.rows_dropped, 0);
    let mode = |i: usize| ControllerMode::from_wire(u32::from(rows[i].mode));
    // Never a non-finite torque, never a step beyond the rate limit.
    for (i, r) in rows.iter().enumerate() {
        assert!(
            r.tau_nm.iter().all(|t| t.is_finite()),
            "row {i}: {:?}",
            r.tau_nm
        );
        if i > 0 {
            let step = max_abs_step(&r.tau_nm, &rows[i - 1].tau_nm);
            assert!(step <= TAU_STEP_MAX_NM + 1e-9, "row {i}: step {step} N m");
        }
    }
    // The new plant's states start again from seq 0: the first row whose state seq ran
    // backwards is the new plant's first state.
    let r_new = (1..rows.len())
        .find(|&i| rows[i].state_seq < rows[i - 1].state_seq)
        .expect("the new plant's states reached the controller");
    let old_last = rows[r_new - 1].state_seq;
    let i_fresh = rows[..r_new]
        .iter()
        .position(|r| r.state_seq == old_last)
        .unwrap();
    assert_eq!(
        mode(i_fresh),
        ControllerMode::Run,
        "running when the plant died"
    );
    let j_safe = (i_fresh..r_new)
        .find(|&i| mode(i) == ControllerMode::Safe)
        .expect("safe mode after the kill");
    let gap = j_safe - i_fresh;
    eprintln!(
        "plant kill: last fresh state at cycle {i_fresh} (seq {old_last}), safe at cycle {j_safe}: {gap} cycles ({:.1} ms of task time); new plant's first state at cycle {r_new}",
        (rows[j_safe].t_s - rows[i_fresh].t_s) * 1e3
    );
    assert!(
        (1..=STALE_CYCLES + 1).contains(&gap),
        "safe {gap} cycles after the last fresh state; stale window {STALE_CYCLES}"
    );
    assert!(
        rows[j_safe..r_new]
            .iter()
            .all(|r| r.mode == ControllerMode::Safe as u8),
        "safe until the new plant"
    );
    // Back to run after recover_cycles good cycles, on the new plant's states.
    let k_run = (r_new..rows.len())
        .find(|&i| mode(i) == ControllerMode::Run)
        .expect("run mode again with the new plant");
    eprintln!(
        "plant kill: run again at cycle {k_run}, {} cycles after the new plant's first state; {} safe cycles in all",
        k_run - r_new,
        rec.summary.safe_cycles
    );
    // The new plant's first state is the first good cycle: run again on the 50th.
    assert!(
        k_run - r_new + 1 >= 50,
        "resumed after {} good cycles < recover_cycles",
        k_run - r_new + 1
    );
    assert!(rows[k_run].state_seq < old_last, "resumed on the new plant");
    assert_eq!(
        mode(rows.len() - 1),
        ControllerMode::Run,
        "ends in run mode"
    );
    // The log: one line per safe-mode entry (not one per cycle), naming the stale input at
    // the cycle the record shows.
    let log = ctrl.log();
    let entries: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("entered safe mode"))
        .collect();
    assert_eq!(
        entries.len() as u64,
        rec.summary.safe_entries,
        "one log line per entry:\n{log}"
    );
    assert!(
        (entries.len() as u64) < rec.summary.safe_cycles,
        "not every cycle"
    );
    assert!(
        entries.iter().any(
            |l| l.contains(&format!("cycle {j_safe}: entered safe mode"))
                && l.contains("joint_state stale")
        ),
        "the kill's entry names the stale state:\n{log}"
    );
    // The reason is logged with its entry only, never per cycle. (A second stale entry can
    // happen on this shared VM when the host stalls the plant for the stale window; it is
    // logged once too.)
    let stale_entries = entries
        .iter()
        .filter(|l| l.contains("joint_state stale"))
        .count();
    assert_eq!(
        log.matches("joint_state stale").count(),
        stale_entries,
        "stale reason logged once per entry:\n{log}"
    );
}

// -----------------------------------------------------------------------------------------

/// Every joint_state sample the test peer saw, captured by a high-priority thread.
fn spawn_state_collector(
    sb: &Sandbox,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<Vec<JointState>> {
    let prefix = sb.prefix.clone();
    std::thread::spawn(move || {
        // Best effort: keep up with 1 kHz even when the machine is busy (we run as root in
        // CI; without the privilege the normal scheduler is used).
        let param = libc::sched_param { sched_priority: 10 };
        // SAFETY: sets the calling thread's own scheduling policy.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        let cfg = tdyn_protocol::BusConfig::with_root(&prefix, tdyn_tests::TEST_ROOT).unwrap();
        let bus = tdyn_protocol::Bus::open("test-collector", &cfg).unwrap();
        // The largest buffer the service allows (half a second at 1 kHz): a busy machine may
        // keep this thread from running for a while, and every state of the window is needed.
        let sub = bus
            .subscriber_with_buffer::<JointState>(JointState::MAX_BUFFER)
            .unwrap();
        let ev = bus.listener::<JointState>().unwrap();
        let mut states = Vec::with_capacity(100_000);
        while !stop.load(Ordering::Relaxed) {
            let _ = ev.wait(Duration::from_millis(5));
            sub.take_each(|s| states.push(*s)).unwrap();
        }
        states
    })
}

/// SIGKILL of the controller mid-run: the plant holds the last torque for `hold_cycles`
/// missed cycles, then applies its safe torque (zero plus damping) and says so; a new
/// controller takes over starting from the torque the plant applies, so the applied torque
/// never steps by more than the rate limit.
#[test]
fn controller_killed_plant_holds_then_brakes_and_new_controller_takes_over_smoothly() {
    let sb = Sandbox::new("ctrl_kill");
    let text = edit(
        &scenario_checked(),
        "status_every_cycles = 100   # plant_status at 10 Hz",
        "status_every_cycles = 1",
    );
    let scenario = sb.write("s.toml", &text);
    let summary_path = sb.dir.join("plant.bin");
    let record2 = sb.dir.join("record2.bin");
    let bus = test_bus(&sb, "test-peer");
    let mut pstatus = Latest::new(bus.subscriber::<PlantStatus>().unwrap());
    let mut cstatus = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let stop = Arc::new(AtomicBool::new(false));
    let collector = spawn_state_collector(&sb, stop.clone());

    let mut plant = sb.spawn(
        "plant",
        plant_cmd(
            &sb,
            &scenario,
            &[
                "--clock",
                "realtime",
                "--summary",
                summary_path.to_str().unwrap(),
            ],
        ),
    );
    let mut ctrl1 = sb.spawn(
        "controller1",
        controller_cmd(&sb, &scenario, &["--tick", "timer", "--forever"]),
    );
    wait_until("500 cycles of the first controller", SAFETY, || {
        ctrl_cycles(&mut cstatus) >= 500
    });
    wait_until(
        "the plant applying the controller's torques",
        SAFETY,
        || {
            pstatus
                .poll()
                .is_some_and(|s| s.flags & plant_flags::SAFE_TORQUE == 0)
        },
    );
    let before = pstatus.poll().unwrap();
    ctrl1.signal(libc::SIGKILL);
    let _ = ctrl1.wait(SAFETY);
    let mut saw_hold = false;
    let mut saw_safe_at = None;
    wait_until("1000 plant cycles in safe torque", SAFETY, || {
        let s = pstatus.poll().unwrap();
        saw_hold |= s.flags & plant_flags::HOLDING_TORQUE != 0;
        if s.flags & plant_flags::SAFE_TORQUE != 0 && saw_safe_at.is_none() {
            saw_safe_at = Some(s.cycles);
        }
        saw_safe_at.is_some_and(|c| s.cycles >= c + 1000)
    });
    // plant_status is polled, and the hold lasts `hold_cycles` periods: a loaded machine can
    // keep this thread away for all of them, so the hold is judged on the collected states
    // below (every state, from the largest buffer), not on the polled status.
    eprintln!("plant_status polled during the hold: HOLDING_TORQUE seen {saw_hold}");
    // The new controller.
    let mut ctrl2 = sb.spawn(
        "controller2",
        controller_cmd(
            &sb,
            &scenario,
            &[
                "--tick",
                "timer",
                "--forever",
                "--record",
                record2.to_str().unwrap(),
            ],
        ),
    );
    wait_until(
        "the plant applying the new controller's torques",
        SAFETY,
        || {
            pstatus
                .poll()
                .is_some_and(|s| s.flags & plant_flags::SAFE_TORQUE == 0)
        },
    );
    let after = pstatus.poll().unwrap();
    let c2_start = after.cycles;
    wait_until("500 plant cycles with the new controller", SAFETY, || {
        pstatus.poll().unwrap().cycles >= c2_start + 500
    });
    plant.signal(libc::SIGINT);
    wait_exit_ok(&mut plant);
    ctrl2.signal(libc::SIGINT);
    wait_exit_ok(&mut ctrl2);
    stop.store(true, Ordering::Relaxed);
    let states = collector.join().unwrap();

    // The plant's own counters: the kill's run of misses is the longest of the run; of it,
    // `hold_cycles` were held and the rest braked, which is the only safe time since the
    // snapshot taken before the kill.
    let sum = read_plant_summary(&summary_path);
    let run = after.max_consecutive_missed;
    eprintln!(
        "controller kill: missed run {run} cycles, safe cycles {} (of which {} before the first controller), safe entries {}, rejected {}",
        sum.safe_cycles, before.safe_cycles, sum.safe_entries, sum.rejected_torques
    );
    assert!(
        run > before.max_consecutive_missed && run > HOLD_CYCLES,
        "the kill's run of misses ({run}) is the longest"
    );
    assert_eq!(sum.max_consecutive_missed, run);
    // The kill's outage: held `hold_cycles`, then braked. A host stall of more than
    // `hold_cycles` periods elsewhere in the run (possible on this shared VM) would add its own
    // safe cycles and entry, so the exact count is checked when there was one engagement.
    assert!(sum.safe_entries >= 1, "a safe-torque engagement (the kill)");
    if sum.safe_entries == 1 {
        assert_eq!(
            sum.safe_cycles - before.safe_cycles,
            run - HOLD_CYCLES,
            "safe torque after exactly hold_cycles = {HOLD_CYCLES} held cycles"
        );
    } else {
        assert!(sum.safe_cycles - before.safe_cycles >= run - HOLD_CYCLES);
    }
    // Waiting for torques that do not come must not stall the plant's own clock (it did:
    // each wait overran the period to the next jiffy, so the plant ran at ~110 Hz and
    // skipped ~7 releases per cycle). Counted in releases, with a wide margin.
    assert!(
        sum.deadline_misses < sum.cycles / 2,
        "the plant skipped {} releases in {} cycles",
        sum.deadline_misses,
        sum.cycles
    );
    assert_eq!(sum.rejected_torques, 0);

    // The samples: flags and applied torque around the kill.
    let by_seq: std::collections::HashMap<u64, &JointState> =
        states.iter().map(|s| (s.seq, s)).collect();
    // One state per plant cycle; its seq counts the plant's periods, so a cycle that caught
    // up after a late wake-up (a loaded machine) advances it by more than one: the window is
    // counted in the states published, not in seq numbers.
    let first_safe_at = states
        .iter()
        .position(|s| s.seq > before.cycles && s.status & plant_flags::SAFE_TORQUE != 0)
        .expect("a state flagged SAFE_TORQUE after the kill");
    assert!(
        states.windows(2).all(|w| w[0].seq < w[1].seq),
        "the test peer saw every state once, in order"
    );
    let first_safe = states[first_safe_at].seq;
    let window: Vec<&JointState> = states[first_safe_at - HOLD_CYCLES as usize - 1..=first_safe_at]
        .iter()
        .collect();
    let last_fresh = window[0];
    assert_eq!(
        last_fresh.status & (plant_flags::HOLDING_TORQUE | plant_flags::SAFE_TORQUE),
        0,
        "state {} (the cycle of the last torque) is neither holding nor safe",
        last_fresh.seq
    );
    for s in &window[1..=HOLD_CYCLES as usize] {
        assert_ne!(
            s.status & plant_flags::HOLDING_TORQUE,
            0,
            "state {} holds",
            s.seq
        );
        assert_eq!(s.status & plant_flags::SAFE_TORQUE, 0, "state {}", s.seq);
        assert_eq!(
            s.tau_applied_nm[..2],
            last_fresh.tau_applied_nm[..2],
            "state {}: the last torque is held",
            s.seq
        );
    }
    // Safe torque = -damping * qd of the cycle it was applied in (state k carries the
    // torque applied after state k-1).
    let mut braked_pairs = 0;
    for s in states.iter().filter(|s| s.seq > first_safe) {
        let Some(prev) = by_seq.get(&(s.seq - 1)) else {
            continue;
        };
        if s.status & plant_flags::SAFE_TORQUE == 0 || prev.status & plant_flags::SAFE_TORQUE == 0 {
            break;
        }
        for j in 0..2 {
            assert_eq!(
                s.tau_applied_nm[j],
                -SAFE_DAMPING * prev.qd_rad_s[j],
                "state {}",
                s.seq
            );
        }
        braked_pairs += 1;
    }
    assert!(
        braked_pairs > 100,
        "only {braked_pairs} braked samples seen"
    );

    // Takeover: the new controller starts from the applied torque (seeded from the state its
    // first cycle answered) and moves at most the rate limit per cycle.
    let rec = RunRecord::read(&record2).expect("record of the new controller");
    let first_seq = rec.rows[0].state_seq;
    let seed = by_seq
        .get(&first_seq)
        .unwrap_or_else(|| panic!("the test peer missed joint_state {first_seq}"))
        .tau_applied_nm;
    let seed = [seed[0], seed[1]];
    let first_step = max_abs_step(&rec.rows[0].tau_nm, &seed);
    assert!(
        first_step <= TAU_STEP_MAX_NM + 1e-9,
        "first torque {:?} vs applied {seed:?}: step {first_step}",
        rec.rows[0].tau_nm
    );
    for i in 1..rec.rows.len() {
        let step = max_abs_step(&rec.rows[i].tau_nm, &rec.rows[i - 1].tau_nm);
        assert!(step <= TAU_STEP_MAX_NM + 1e-9, "row {i}: step {step}");
    }
    // What the arm felt: the first applied torque of the new controller is one of its rows r,
    // at most (r + 1) rate-limit steps from the torque applied when it started.
    let resumed = states
        .iter()
        .find(|s| s.seq > first_safe && s.status & plant_flags::SAFE_TORQUE == 0)
        .expect("a state after the takeover");
    let applied = [resumed.tau_applied_nm[0], resumed.tau_applied_nm[1]];
    let r = rec
        .rows
        .iter()
        .position(|row| row.tau_nm[..2] == applied)
        .expect("the plant applies one of the new controller's torques");
    let jump = by_seq
        .get(&(resumed.seq - 1))
        .map(|p| max_abs_step(&applied, &[p.tau_applied_nm[0], p.tau_applied_nm[1]]));
    eprintln!(
        "controller kill: first safe state {first_safe}; takeover at state {} with row {r} of the new controller; applied-torque step at takeover {jump:?} N m (limit {TAU_STEP_MAX_NM}); new controller's first step {first_step:.3} N m",
        resumed.seq
    );
    assert!(
        max_abs_step(&applied, &seed) <= TAU_STEP_MAX_NM * (r as f64 + 1.0) + 1e-9,
        "applied {applied:?} vs seed {seed:?}"
    );
    assert!(
        plant.log().contains("safe torque (zero plus damping)"),
        "the plant logs the safe torque:\n{}",
        plant.log()
    );
}

// -----------------------------------------------------------------------------------------

/// The test as the plant: publishes force_sensor then joint_state, waits for the torque
/// answering it and the controller_status of that cycle.
struct FakePlant {
    _bus: tdyn_protocol::Bus,
    state_pub: tdyn_protocol::Pub<JointState>,
    force_pub: tdyn_protocol::Pub<ForceSensor>,
    torque_sub: Sub<JointTorque>,
    torque_ev: tdyn_protocol::Listener,
    status_sub: Sub<ControllerStatus>,
    /// Controller cycles so far (= seq of the next torque).
    cycle: u64,
    /// Seq of the next good state.
    next_seq: u64,
    q0: [f64; 2],
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    state: JointState,
    force: ForceSensor,
}

impl FakePlant {
    fn new(sb: &Sandbox) -> FakePlant {
        let bus = test_bus(sb, "test-fake-plant");
        FakePlant {
            state_pub: bus.publisher::<JointState>().unwrap(),
            force_pub: bus.publisher::<ForceSensor>().unwrap(),
            torque_sub: bus.subscriber::<JointTorque>().unwrap(),
            torque_ev: bus.listener::<JointTorque>().unwrap(),
            status_sub: bus.subscriber::<ControllerStatus>().unwrap(),
            _bus: bus,
            cycle: 0,
            next_seq: 0,
            q0: paper_start_q(),
        }
    }

    /// A good sample with the next seq: the start pose at rest, pressing the desired 100 N.
    fn good(&mut self) -> Sample {
        let seq = self.next_seq;
        self.next_seq += 1;
        let mut state = JointState {
            seq,
            stamp_ns: seq * 1_000_000,
            dof: 2,
            status: plant_flags::SIMULATED | plant_flags::LOCKSTEP,
            ..JointState::default()
        };
        state.q_rad[..2].copy_from_slice(&self.q0);
        let mut force = ForceSensor {
            seq,
            stamp_ns: state.stamp_ns,
            components: 3,
            status: sensor_flags::VALID,
            ..ForceSensor::default()
        };
        force.force_n[2] = -100.0;
        Sample { state, force }
    }

    fn publish(&self, s: &Sample) -> (usize, usize) {
        let f = self.force_pub.publish(&s.force).unwrap();
        let q = self.state_pub.publish(&s.state).unwrap();
        (f, q)
    }

    /// Publishes the first sample once the controller's subscribers are there (a sample sent
    /// before is lost, and sending it twice would be a replay).
    fn connect(&mut self, ctrl: &mut Proc) -> (JointTorque, ControllerStatus) {
        let s = self.good();
        wait_until("the controller's subscribers", SAFETY, || {
            assert!(ctrl.running(), "controller exited:\n{}", ctrl.log());
            let (f, q) = self.publish(&s);
            std::thread::sleep(Duration::from_millis(20));
            f > 0 && q > 0
        });
        self.answer(&s)
    }

    /// One lockstep cycle with sample `s`.
    fn step(&mut self, s: &Sample) -> (JointTorque, ControllerStatus) {
        self.publish(s);
        self.answer(s)
    }

    fn answer(&mut self, s: &Sample) -> (JointTorque, ControllerStatus) {
        let mut torque = None;
        wait_until(
            &format!("the torque of cycle {}", self.cycle),
            SAFETY,
            || {
                self.torque_sub
                    .take_each(|t| {
                        if t.seq == self.cycle {
                            torque = Some(*t);
                        }
                    })
                    .unwrap();
                if torque.is_none() {
                    let _ = self.torque_ev.wait(Duration::from_millis(5));
                }
                torque.is_some()
            },
        );
        let t = torque.unwrap();
        assert_eq!(
            t.answers_seq, s.state.seq,
            "cycle {}: answers the newest state",
            self.cycle
        );
        assert!(
            t.tau_nm[..2].iter().all(|v| v.is_finite()),
            "cycle {}: torque {:?}",
            self.cycle,
            t.tau_nm
        );
        let mut status = None;
        let want = self.cycle + 1;
        wait_until(
            &format!("the status of cycle {}", self.cycle),
            SAFETY,
            || {
                if let Some(st) = self.status_sub.take_latest().unwrap()
                    && st.cycles >= want
                {
                    status = Some(st);
                }
                status.is_some()
            },
        );
        let st = status.unwrap();
        assert_eq!(st.cycles, want, "status of this very cycle");
        self.cycle += 1;
        (t, st)
    }
}

fn mode_of(t: &JointTorque) -> ControllerMode {
    ControllerMode::from_wire(t.mode)
}

/// Bad samples, injected by a test peer playing a lockstep plant for a controller with
/// `tick = "state"`: NaN and out-of-range joint positions, NaN and out-of-range forces, a
/// joint_state and a force_sensor seq running backwards. Each puts the torque answering it
/// in safe mode and is reported in controller_status (reason code) and once in the log;
/// `recover_cycles` good cycles later the controller runs again; every torque is finite.
/// Then ctrl-c: a final stopped torque and exit 0.
#[test]
fn injected_bad_samples_are_each_detected_reported_and_recovered_from() {
    const RECOVER: u64 = 10;
    let sb = Sandbox::new("inject");
    let text = edit(
        &edit(
            &scenario_checked(),
            "status_every_cycles = 100   # controller_status at 10 Hz",
            "status_every_cycles = 1",
        ),
        "recover_cycles = 50 ",
        &format!("recover_cycles = {RECOVER} "),
    );
    let scenario = sb.write("s.toml", &text);
    let mut fake = FakePlant::new(&sb);
    let mut ctrl = sb.spawn(
        "controller",
        controller_cmd(&sb, &scenario, &["--tick", "state"]),
    );
    let (t, st) = fake.connect(&mut ctrl);
    assert_eq!(mode_of(&t), ControllerMode::Run);
    assert_eq!(st.safe_entries, 0);
    for _ in 0..30 {
        let s = fake.good();
        let (t, st) = fake.step(&s);
        assert_eq!(mode_of(&t), ControllerMode::Run, "good samples: run mode");
        assert_eq!((st.safe_entries, st.safe_reason), (0, 0));
    }

    type Inject = fn(&mut FakePlant) -> Sample;
    let cases: [(&str, Inject, u32, &str); 6] = [
        (
            "NaN in q",
            |p| {
                let mut s = p.good();
                s.state.q_rad[1] = f64::NAN;
                s
            },
            3,
            "joint_state holds NaN or infinite values",
        ),
        (
            "q out of range",
            |p| {
                let mut s = p.good();
                s.state.q_rad[0] = 7.0;
                s
            },
            5,
            "joint position or velocity beyond controller.watchdog limits",
        ),
        (
            "NaN force",
            |p| {
                let mut s = p.good();
                s.force.force_n[2] = f64::NAN;
                s
            },
            4,
            "force_sensor holds NaN or infinite values",
        ),
        (
            "force out of range",
            |p| {
                let mut s = p.good();
                s.force.force_n[2] = -6000.0;
                s
            },
            6,
            "force beyond controller.watchdog.f_limit_n",
        ),
        (
            "joint_state seq backwards",
            |p| {
                let mut s = p.good();
                s.state.seq -= 5;
                s.force.seq -= 5;
                s
            },
            7,
            "sequence number ran backwards",
        ),
        (
            "force_sensor seq backwards",
            |p| {
                let mut s = p.good();
                s.force.seq -= 3;
                s
            },
            7,
            "sequence number ran backwards",
        ),
    ];
    let mut entries = 0;
    for (name, inject, reason, _) in cases {
        let s = inject(&mut fake);
        let (t, st) = fake.step(&s);
        entries += 1;
        assert_eq!(mode_of(&t), ControllerMode::Safe, "{name}: safe torque");
        assert_eq!(
            (st.mode, st.safe_reason, st.safe_entries),
            (ControllerMode::Safe as u32, reason, entries),
            "{name}: reported in controller_status"
        );
        for k in 1..=RECOVER {
            let s = fake.good();
            let (t, st) = fake.step(&s);
            let want = if k < RECOVER {
                ControllerMode::Safe
            } else {
                ControllerMode::Run
            };
            assert_eq!(mode_of(&t), want, "{name}: good cycle {k} after it");
            assert_eq!(st.safe_entries, entries, "{name}: no new entry");
        }
        for _ in 0..5 {
            let s = fake.good();
            assert_eq!(mode_of(&fake.step(&s).0), ControllerMode::Run, "{name}");
        }
    }

    // ctrl-c: the controller, waiting for the next state, publishes a stopped command.
    ctrl.signal(libc::SIGINT);
    let mut stopped = None;
    wait_until("the final stopped torque", SAFETY, || {
        fake.torque_sub
            .take_each(|t| {
                if mode_of(t) == ControllerMode::Stopped {
                    stopped = Some(*t);
                }
            })
            .unwrap();
        stopped.is_some() || !ctrl.running()
    });
    wait_exit_ok(&mut ctrl);
    fake.torque_sub
        .take_each(|t| {
            if mode_of(t) == ControllerMode::Stopped {
                stopped = Some(*t);
            }
        })
        .unwrap();
    let stopped = stopped.expect("a final torque with mode stopped");
    assert!(stopped.tau_nm[..2].iter().all(|v| v.is_finite()));

    let log = ctrl.log();
    let lines: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("entered safe mode"))
        .collect();
    assert_eq!(
        lines.len(),
        cases.len(),
        "one log line per injection:\n{log}"
    );
    for ((name, _, _, text), line) in cases.iter().zip(&lines) {
        assert!(line.contains(text), "{name}: logged as {line:?}");
    }
}

// -----------------------------------------------------------------------------------------

/// ctrl-c on a controller with its own timer against a real-time plant: it publishes a
/// final torque with mode stopped, writes its record and exits 0; the plant brakes.
#[test]
fn controller_ctrl_c_publishes_a_stopped_torque_and_exits_0() {
    let sb = Sandbox::new("ctrl_c");
    let scenario = sb.write("s.toml", &scenario_checked());
    let record = sb.dir.join("record.bin");
    let bus = test_bus(&sb, "test-peer");
    let torques = bus.subscriber::<JointTorque>().unwrap();
    let mut status = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let mut plant = sb.spawn("plant", plant_cmd(&sb, &scenario, &["--clock", "realtime"]));
    let mut ctrl = sb.spawn(
        "controller",
        controller_cmd(
            &sb,
            &scenario,
            &["--tick", "timer", "--record", record.to_str().unwrap()],
        ),
    );
    wait_until("300 controller cycles", SAFETY, || {
        ctrl_cycles(&mut status) >= 300
    });
    ctrl.signal(libc::SIGINT);
    let mut last = None;
    let drain = |last: &mut Option<JointTorque>| {
        torques.take_each(|t| *last = Some(*t)).unwrap();
    };
    wait_until("the controller's exit", SAFETY, || {
        drain(&mut last);
        !ctrl.running()
    });
    drain(&mut last);
    wait_exit_ok(&mut ctrl);
    let last = last.expect("torques seen");
    assert_eq!(
        mode_of(&last),
        ControllerMode::Stopped,
        "the last torque is the stopped command"
    );
    let rec = RunRecord::read(&record).expect("record written at ctrl-c");
    assert!(rec.rows.len() >= 300 && rec.rows.len() < 6000);
    assert_eq!(last.seq, rec.rows.len() as u64, "sent after the last cycle");
    wait_until("the plant noticing the stop", SAFETY, || {
        plant
            .log()
            .contains("the controller stopped and released the arm: safe torque")
    });
    plant.signal(libc::SIGINT);
    wait_exit_ok(&mut plant);
}

/// ctrl-c on `tdyn run` mid-run (real time, paper scenario): both children stop (their pids
/// are gone), run.csv and summary.json are still written, exit 0.
#[test]
fn tdyn_run_ctrl_c_stops_both_children_and_still_writes_outputs() {
    let sb = Sandbox::new("run_ctrl_c");
    let out = sb.dir.join("out");
    let bus = test_bus(&sb, "test-peer");
    let mut status = Latest::new(bus.subscriber::<ControllerStatus>().unwrap());
    let mut cmd = sb.command("tdyn");
    cmd.arg("run").arg("--quiet").arg("--out").arg(&out).args([
        "--prefix",
        &sb.prefix,
        "--plant-clock",
        "realtime",
    ]);
    let mut run = sb.spawn("tdyn", cmd);
    wait_until("1000 controller cycles", SAFETY, || {
        ctrl_cycles(&mut status) >= 1000
    });
    let kids = children_of(run.pid());
    let names: Vec<&str> = kids.iter().map(|(_, n)| n.as_str()).collect();
    assert!(
        names.contains(&"controller") && names.contains(&"plant-sim"),
        "children of tdyn run: {kids:?}"
    );
    run.signal(libc::SIGINT);
    wait_exit_ok(&mut run);
    for (pid, name) in &kids {
        assert!(
            !pid_alive(*pid),
            "{name} (pid {pid}) still runs after tdyn run exited"
        );
    }
    let log = run.log();
    assert!(
        !log.contains("did not stop"),
        "children stopped on SIGINT:\n{log}"
    );
    let csv = tdyn_tests::Csv::read(&out.join("run.csv"));
    assert!(
        csv.rows.len() >= 1000 && csv.rows.len() < 6000,
        "run.csv holds the cycles run before ctrl-c: {}",
        csv.rows.len()
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["rows"].as_u64(), Some(csv.rows.len() as u64));
    assert!(
        summary["plant"].is_object(),
        "the plant stopped cleanly and wrote its summary: {summary}"
    );
}
