//! The phase-locked timer (`tick = "locked"`) with the real binaries: a real-time plant whose
//! clock runs 100 ppm fast (`plant.clock_ppm`, a drive's crystal), and a plant that stops for
//! a while. Releases and states are counted from the controller's run record (the state seq
//! each cycle used) and checked against what the processes report about their own lateness;
//! the phase (how old the state is when the cycle uses it) tells a locked clock from a free
//! one, which drifts through the whole period in 12 s at 100 ppm.

use std::path::{Path, PathBuf};
use std::time::Duration;

use tdyn_controller::RunRecord;
use tdyn_plant_sim::bridge::PlantSummary;
use tdyn_rt::LockState;
use tdyn_tests::{Sandbox, edit, paper_scenario, read_plant_summary};

const PERIOD_NS: u64 = 1_000_000;

/// The paper scenario, 12 s long, with `tick` and the plant's clock `ppm` fast.
fn scenario(sb: &Sandbox, tick: &str, ppm: f64) -> PathBuf {
    let text = edit(&paper_scenario(), "duration_s = 6.0", "duration_s = 12.0");
    // Whatever tick the shipped scenario has: the first `tick = ` line is [controller]'s.
    let shipped = text
        .lines()
        .find(|l| l.starts_with("tick = "))
        .expect("the paper scenario names its tick")
        .to_string();
    let text = edit(&text, &shipped, &format!("tick = \"{tick}\""));
    let text = edit(
        &text,
        "substeps = 10",
        &format!("clock_ppm = {ppm:.1}\nsubsteps = 10"),
    );
    sb.write(&format!("{tick}.toml"), &text)
}

struct Run {
    rec: RunRecord,
    plant: PlantSummary,
    log: String,
}

/// Runs plant-sim and the controller on `scenario` until the task ends; the plant is stopped
/// after the controller.
fn run(sb: &Sandbox, scenario: &Path, during: impl FnOnce(&tdyn_tests::Proc)) -> Run {
    let rec_path = sb.dir.join("record.bin");
    let plant_path = sb.dir.join("plant.bin");
    let mut plant_cmd = sb.command("plant-sim");
    plant_cmd
        .arg("--scenario")
        .arg(scenario)
        .arg("--summary")
        .arg(&plant_path);
    let mut plant = sb.spawn("plant", plant_cmd);
    let mut ctrl_cmd = sb.command("controller");
    ctrl_cmd
        .arg("--scenario")
        .arg(scenario)
        .arg("--record")
        .arg(&rec_path);
    let mut ctrl = sb.spawn("controller", ctrl_cmd);
    during(&plant);
    let st = ctrl.wait(Duration::from_secs(90));
    assert!(st.success(), "controller failed:\n{}", ctrl.log());
    plant.signal(libc::SIGINT);
    plant.wait(Duration::from_secs(30));
    Run {
        rec: RunRecord::read(&rec_path).unwrap_or_else(|e| panic!("{e}\n{}", ctrl.log())),
        plant: read_plant_summary(&plant_path),
        log: ctrl.log(),
    }
}

/// Over the rows from `from` to `to`: releases, releases that used the state of the release
/// before (no new state came), and states no release used.
fn counts(rec: &RunRecord, from: usize, to: usize) -> (u64, u64, u64) {
    let seqs: Vec<u64> = rec.rows[from..to].iter().map(|r| r.state_seq).collect();
    let (mut repeated, mut unanswered) = (0, 0);
    for w in seqs.windows(2) {
        match w[1].checked_sub(w[0]) {
            Some(0) => repeated += 1,
            Some(d) => unanswered += d - 1,
            None => panic!("state seq went backwards: {} after {}", w[1], w[0]),
        }
    }
    (seqs.len() as u64 - 1, repeated, unanswered)
}

#[test]
fn locked_tick_holds_a_plant_whose_clock_runs_100_ppm_fast() {
    let sb = Sandbox::new("lock_100ppm");
    let r = run(&sb, &scenario(&sb, "locked", 100.0), |_| {});
    let s = &r.rec.summary;
    let lock = s.lock.as_ref().expect("the locked tick reports its lock");
    assert_eq!(r.rec.tick, "locked");
    let first = lock.first_lock_after_releases.expect("it locked");
    assert!(
        first < 1_000,
        "locked only after {first} releases:\n{}",
        r.log
    );
    assert_eq!(lock.state, LockState::Locked, "{lock:?}");
    // It measured the plant's clock: 100 ppm fast.
    assert!(
        (lock.plant_offset_ppm - 100.0).abs() < 10.0,
        "plant clock estimated at {:+.1} ppm",
        lock.plant_offset_ppm
    );
    assert!(
        lock.locked_releases * 100 >= lock.releases * 95,
        "locked in only {} of {} releases",
        lock.locked_releases,
        lock.releases
    );
    assert!(
        lock.max_step_ns <= 10_000,
        "a step beyond the bound: {lock:?}"
    );
    assert!(r.rec.rows_dropped == 0 && r.rec.rows.len() > 11_000);

    // 10 s after the lock: each release used the state after the one before. A release
    // without a new state, or a state no release used, must be the host's: a state later
    // than the lock's grace (counted by the lock), a release of either clock that came a
    // period or more late (counted by each process), nothing else.
    let from = 1_000;
    let (releases, repeated, unanswered) = counts(&r.rec, from, from + 10_000);
    assert_eq!(releases, 9_999);
    let late = lock.late_missed + s.deadline_misses;
    eprintln!(
        "100 ppm: lock after {first} releases, plant {:+.1} ppm, locked {}/{}, late states waited {} (not come {}), controller misses {}, plant misses {}; over 10 s: {releases} releases, {repeated} without a new state, {unanswered} states unanswered; sample age p50 {} us p99.9 {} us",
        lock.plant_offset_ppm,
        lock.locked_releases,
        lock.releases,
        lock.late_waited,
        lock.late_missed,
        s.deadline_misses,
        r.plant.deadline_misses,
        s.sample_age.p50_ns / 1000,
        s.sample_age.p999_ns / 1000
    );
    assert!(
        repeated <= late,
        "{repeated} releases found no new state, but only {late} are explained by late states ({}) and late releases ({})",
        lock.late_missed,
        s.deadline_misses
    );
    assert!(
        unanswered <= late + r.plant.deadline_misses,
        "{unanswered} states unanswered, but only {late} + {} (the plant's late periods) are explained",
        r.plant.deadline_misses
    );
    // The learned lead: the loop was awake before its state in most locked releases, so that
    // the state's arrival released the cycle (the lead covers about 99 % of the measured
    // lateness of the wake-ups against the states; half leaves room for a loaded host).
    assert!(
        lock.lead_ns > 0 && lock.released_by_state * 2 >= lock.locked_releases,
        "released by the state in only {} of {} locked releases (lead {} us)",
        lock.released_by_state,
        lock.locked_releases,
        lock.lead_ns / 1000
    );
    // The phase held: the state a cycle uses is fresh, not anywhere in the period (a free
    // clock drifts through the whole period in these 12 s; see the next test).
    let age = s.sample_age;
    assert!(
        age.p50_ns < PERIOD_NS / 4,
        "sample age p50 {} us: the release does not sit just after the state",
        age.p50_ns / 1000
    );
}

#[test]
fn a_free_timer_drifts_through_the_period_against_the_same_plant() {
    // The same plant and task with the unlocked timer: what the lock prevents, so that the
    // test above can tell a locked clock from a free one.
    let sb = Sandbox::new("free_100ppm");
    let r = run(&sb, &scenario(&sb, "timer", 100.0), |_| {});
    assert!(r.rec.summary.lock.is_none());
    let age = r.rec.summary.sample_age;
    assert!(
        age.p50_ns > PERIOD_NS / 4,
        "sample age p50 {} us: a free clock 100 ppm off should sweep the whole period in 12 s",
        age.p50_ns / 1000
    );
    // 12 s at 100 ppm: the plant publishes about 1.2 states more than the timer releases.
    let (_, _, unanswered) = counts(&r.rec, 0, r.rec.rows.len());
    assert!(
        unanswered >= 1,
        "no state skipped although the plant is faster"
    );
}

#[test]
fn when_the_plant_stops_the_locked_clock_keeps_its_period_and_locks_again() {
    let sb = Sandbox::new("lock_stop");
    let r = run(&sb, &scenario(&sb, "locked", 0.0), |plant| {
        std::thread::sleep(Duration::from_secs(3));
        plant.signal(libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(400));
        plant.signal(libc::SIGCONT);
    });
    let s = &r.rec.summary;
    let lock = s.lock.as_ref().unwrap();
    // States stopped: the lock let go, the watchdog went to safe mode and back.
    assert!(lock.losses >= 1, "{lock:?}");
    assert_eq!(lock.state, LockState::Locked, "it locked again: {lock:?}");
    assert!(
        s.safe_entries >= 1,
        "the watchdog saw the stale states:\n{}",
        r.log
    );
    assert!(
        s.completed_in_run,
        "back in run mode by the end:\n{}",
        r.log
    );
    // Meanwhile the clock kept releasing, with no state to answer: the longest run of
    // releases on one state is the stop, in periods of the controller's own clock.
    let longest = r
        .rec
        .rows
        .windows(2)
        .fold((0u64, 0u64), |(run, best), w| {
            let run = if w[1].state_seq == w[0].state_seq {
                run + 1
            } else {
                0
            };
            (run, best.max(run))
        })
        .1;
    assert!(
        longest >= 200,
        "the clock waited for the plant instead of keeping its period: longest run of releases on one state {longest}"
    );
}
