//! The real-time shell around the law. It only moves data: wait for the tick, read the
//! newest samples, let the supervisor pick the law, run it, condition and publish the torque,
//! count. Nothing in the loop allocates, locks, logs or formats: the record is preallocated,
//! histograms have fixed buckets, and events leave through a lock-free ring that a
//! low-priority thread logs.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tdyn_model::{JointVec, Manipulator, TaskVec};
use tdyn_protocol::{
    Bus, BusConfig, BusError, ControllerMode, ControllerStatus, ForceSensor, JointState,
    JointTorque, PROTOCOL_VERSION, command_flags, plant_flags,
};
use tdyn_rt::{Event, EventRing, LatencyHistogram, Periodic, monotonic_ns};
use tracing::{info, warn};

use crate::conditioning::TorqueConditioner;
use crate::config::{Tick, Validated};
use crate::law::{Measurement, TargetDynamicsLaw};
use crate::record::{LoopSummary, RecordRow, RunRecord};
use crate::safety::{InputLimits, SafeReason, Supervisor, check_force, check_state};
use crate::task::Blend;

/// With a lockstep plant, how long to poll for the next state before blocking on its event [ns].
pub const LOCKSTEP_SPIN_NS: u64 = 50_000;

/// How long the setpoint takes to rejoin the task after safe mode [s].
pub const RESUME_BLEND_S: f64 = 1.0;

/// What the caller decides about a run (the scenario decides the rest).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Which robot's services.
    pub bus: BusConfig,
    /// Write the run record here at exit.
    pub record: Option<PathBuf>,
    /// Override of `controller.tick`.
    pub tick: Option<Tick>,
    /// Set to stop the loop (ctrl-c); the controller then publishes a final stopped command.
    pub stop: Arc<AtomicBool>,
    /// Run until stopped instead of ending with the task (deployment).
    pub run_forever: bool,
}

/// Why a run could not start or had to end.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// No plant answered within `controller.wait_for_plant_s`.
    #[error(
        "no joint_state arrived on {service} within {waited_s} s: start plant-sim (or your bridge) with --prefix {prefix}, or raise controller.wait_for_plant_s"
    )]
    NoPlant {
        /// Service waited on.
        service: String,
        /// Seconds waited.
        waited_s: f64,
        /// Prefix in use.
        prefix: String,
    },
    /// The plant speaks another protocol or has another number of joints.
    #[error("the plant on {service} does not match this controller: {detail}")]
    PeerMismatch {
        /// Service.
        service: String,
        /// What differs and what to do.
        detail: String,
    },
    /// iceoryx2.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// Writing the record.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
}

const EV_SAFE: u8 = 1;
const EV_RESUMED: u8 = 2;
const EV_PEER_RESTART: u8 = 3;
const EV_SINGULAR: u8 = 4;

/// Runs the controller until the task ends (or `opts.stop`). Returns the record, which it
/// has also written to `opts.record` if given.
pub fn run(cfg: &Validated, opts: &RunOptions) -> Result<RunRecord, RunError> {
    let bus = Bus::open("tdyn-controller", &opts.bus)?;
    let removed = bus.cleanup_dead_nodes();
    if removed > 0 {
        info!(
            "removed the iceoryx2 resources of {removed} dead process(es) of prefix {}",
            opts.bus.prefix
        );
    }
    let state_sub = bus.subscriber::<JointState>()?;
    let force_sub = bus.subscriber::<ForceSensor>()?;
    let state_ev = bus.listener::<JointState>()?;
    let torque_pub = bus.publisher::<JointTorque>()?;
    let status_pub = bus.publisher::<ControllerStatus>()?;
    let state_service = opts.bus.service_name::<JointState>();

    // ---- wait for the plant ------------------------------------------------------------
    info!(
        "waiting for joint_state on {state_service} (up to {} s)",
        cfg.raw.wait_for_plant_s
    );
    let t_wait = monotonic_ns();
    let wait_ns = (cfg.raw.wait_for_plant_s * 1e9) as u64;
    let mut notice_ns = t_wait;
    let first = loop {
        if opts.stop.load(Ordering::Relaxed) {
            info!("stopped while waiting for the plant");
            return Ok(RunRecord::default());
        }
        if let Some(s) = state_sub.take_latest()? {
            break s;
        }
        let now = monotonic_ns();
        if now - t_wait > wait_ns {
            return Err(RunError::NoPlant {
                service: state_service,
                waited_s: cfg.raw.wait_for_plant_s,
                prefix: opts.bus.prefix.clone(),
            });
        }
        if now - notice_ns > 2_000_000_000 {
            info!("still waiting for joint_state on {state_service} ...");
            notice_ns = now;
        }
        state_ev.wait(Duration::from_millis(20))?;
    };
    if first.version != PROTOCOL_VERSION {
        return Err(RunError::PeerMismatch {
            service: state_service,
            detail: format!(
                "it speaks protocol v{}, this controller v{PROTOCOL_VERSION}; build both from the same tdyn release",
                first.version
            ),
        });
    }
    if first.dof != 2 {
        return Err(RunError::PeerMismatch {
            service: state_service,
            detail: format!(
                "it has {} joints, this controller's model has 2; load the matching model",
                first.dof
            ),
        });
    }
    let lockstep = first.status & plant_flags::LOCKSTEP != 0;
    let mut tick = opts.tick.unwrap_or(cfg.raw.tick);
    if lockstep && tick == Tick::Timer {
        warn!(
            "the plant runs in lockstep and waits for each torque; using tick = \"state\" instead of \"timer\""
        );
        tick = Tick::State;
    }
    info!(
        "plant found (seq {}, {}); tick = {}, period {} us, task {} s",
        first.seq,
        if lockstep { "lockstep" } else { "real time" },
        tick.name(),
        cfg.period_ns / 1000,
        cfg.meta.duration_s
    );

    // ---- start-up: real-time setup, preallocation --------------------------------------
    let rt = tdyn_rt::setup::apply(&cfg.raw.rt);
    for w in &rt.warnings {
        warn!("{w}");
    }
    let task_cycles = cfg.task_cycles();
    let mut rows: Vec<RecordRow> = Vec::with_capacity(task_cycles as usize + 64);
    let mut rows_dropped = 0u64;
    let mut h_wake = LatencyHistogram::new();
    let mut h_compute = LatencyHistogram::new();
    let mut h_slack = LatencyHistogram::new();
    let mut h_age = LatencyHistogram::new();
    let events = Arc::new(EventRing::<256>::new());
    let logger_stop = Arc::new(AtomicBool::new(false));
    let logger = spawn_event_logger(events.clone(), logger_stop.clone());

    let limits = InputLimits {
        q_rad: cfg.q_limit_rad,
        qd_rad_s: cfg.qd_limit_rad_s,
        f_n: cfg.f_limit_n,
    };
    let mut law = TargetDynamicsLaw::new(cfg.model, cfg.law.clone());
    let mut sup = Supervisor::new(
        cfg.raw.watchdog.stale_cycles,
        cfg.raw.watchdog.recover_cycles,
    );
    let mut cond = TorqueConditioner::<2>::new(cfg.tau_max_nm, cfg.tau_step_max_nm);
    // Start the rate limit from what the plant applies now: taking over a running arm (after
    // a controller restart) must not make the torque jump.
    cond.seed([first.tau_applied_nm[0], first.tau_applied_nm[1]]);
    let mut blend: Option<Blend<2>> = None;
    let period_s = cfg.raw.period_s;
    let period_ns = cfg.period_ns;
    let lockstep_timeout_ns = (cfg.raw.watchdog.lockstep_timeout_s * 1e9) as u64;
    let status_every = cfg.raw.status_every_cycles;

    let mut good_state = first;
    let mut newest_state = first;
    let mut good_force = ForceSensor {
        axes: 2,
        ..ForceSensor::default()
    };
    let mut have_force = false;
    let mut last_state_seq = first.seq;
    let mut last_force_seq: Option<u64> = None;
    let mut pending = Some(first);
    let mut task_cycle = 0u64;
    let mut cycle = 0u64;
    let mut misses = 0u64;
    let mut consecutive = 0u64;
    let mut max_consecutive = 0u64;
    let mut skipped_states = 0u64;
    let mut skipped_releases = 0u64;
    let mut near_singular = 0u64;
    let mut seen_flags = 0u32;
    let mut status_seq = 0u64;
    let mut clock = Periodic::new(period_ns);
    let loop_start = monotonic_ns();

    // ---- the loop ----------------------------------------------------------------------
    while !opts.stop.load(Ordering::Relaxed) {
        // 1. Release.
        let (scheduled_ns, actual_ns, deadline_ns, skipped, new_state, stale_now) = match tick {
            Tick::Timer => {
                let Some(r) = clock.wait() else { continue };
                let s = state_sub
                    .take_latest()?
                    .filter(|s| !is_repeat(s, &newest_state, cycle));
                (
                    r.scheduled_ns,
                    r.actual_ns,
                    r.deadline_ns,
                    r.skipped,
                    s,
                    false,
                )
            }
            Tick::State => {
                let timeout_ns = if lockstep {
                    lockstep_timeout_ns
                } else {
                    period_ns
                };
                let t0 = monotonic_ns();
                let mut got = pending.take();
                while got.is_none() {
                    got = state_sub
                        .take_latest()?
                        .filter(|s| !is_repeat(s, &newest_state, cycle));
                    if got.is_some() {
                        break;
                    }
                    let waited = monotonic_ns() - t0;
                    if waited >= timeout_ns || opts.stop.load(Ordering::Relaxed) {
                        break;
                    }
                    // Lockstep: the next state usually follows within microseconds (one RK4
                    // period of the plant); polling briefly saves two event wake-ups a cycle.
                    if lockstep && waited < LOCKSTEP_SPIN_NS {
                        core::hint::spin_loop();
                        continue;
                    }
                    state_ev.wait(Duration::from_nanos((timeout_ns - waited).min(100_000_000)))?;
                }
                let now = monotonic_ns();
                // Released by the state: its deadline is one period after the release.
                let stale_now = lockstep && got.is_none();
                (now, now, now + period_ns, 0, got, stale_now)
            }
        };
        if opts.stop.load(Ordering::Relaxed) && new_state.is_none() {
            break;
        }
        let new_force = force_sub.take_latest()?;

        // 2. Classify the inputs.
        let mut fault: Option<SafeReason> = None;
        let mut state_ok = false;
        if let Some(s) = new_state {
            newest_state = s;
            if s.seq <= last_state_seq && cycle > 0 {
                fault = Some(SafeReason::SeqBackwards);
                let _ = events.push(Event {
                    kind: EV_PEER_RESTART,
                    code: 0,
                    cycle,
                });
                if tick == Tick::State {
                    task_cycle += 1;
                }
            } else if cycle > 0 {
                let gap = s.seq - last_state_seq;
                skipped_states += gap - 1;
                if tick == Tick::State {
                    task_cycle += gap;
                }
            }
            last_state_seq = s.seq;
            match check_state(&s, &limits) {
                None => {
                    good_state = s;
                    state_ok = fault.is_none();
                }
                Some(r) => fault = fault.or(Some(r)),
            }
        } else if cycle > 0 && tick == Tick::State {
            task_cycle += 1;
        }
        // Task time: with its own clock the controller counts releases (skipped ones too);
        // released by states, it follows the plant's sequence numbers.
        if tick == Tick::Timer && cycle > 0 {
            task_cycle += 1 + skipped;
        }
        skipped_releases += skipped;
        let mut force_ok = false;
        if let Some(f) = new_force {
            if let Some(prev) = last_force_seq
                && f.seq <= prev
                && fault.is_none()
                && new_state.is_none_or(|s| s.seq > f.seq)
            {
                fault = Some(SafeReason::SeqBackwards);
            }
            last_force_seq = Some(f.seq);
            match check_force(&f, &limits) {
                None => {
                    good_force = f;
                    have_force = true;
                    force_ok = true;
                }
                Some(r) => fault = fault.or(Some(r)),
            }
        }
        // Startup: until the first force sample, a missing force is not yet a fault.
        let force_fresh = force_ok || (!have_force && cycle < cfg.raw.watchdog.stale_cycles);
        let decision = sup.update(
            state_ok || (new_state.is_some() && fault.is_none()),
            force_fresh,
            fault,
            stale_now,
        );
        if let Some(r) = decision.entered_safe {
            let _ = events.push(Event {
                kind: EV_SAFE,
                code: r as u8,
                cycle,
            });
        }

        // 3. Law.
        let q = JointVec::<2>::new(good_state.q_rad[0], good_state.q_rad[1]);
        let qd = JointVec::<2>::new(good_state.qd_rad_s[0], good_state.qd_rad_s[1]);
        let f = TaskVec::<2>::new(good_force.f_n[0], good_force.f_n[1]);
        let t_task = task_cycle as f64 * period_s;
        let task_sp = cfg.task.at(t_task);
        let safe_tau = {
            let g = cfg.model.gravity_torques(&q);
            [
                g[0] - cfg.safe_damping[0] * qd[0],
                g[1] - cfg.safe_damping[1] * qd[1],
            ]
        };
        let meas = Measurement {
            q_rad: q,
            qd_rad_s: qd,
            f_n: f,
        };
        let mut flags = 0u32;
        let mut row_sp = task_sp;
        let mut h_out = [0.0; 2];
        let x_m: [f64; 2];
        let raw_tau = match decision.mode {
            ControllerMode::Run => {
                if decision.resumed {
                    law.reset();
                    let x = cfg.model.forward_kinematics(&q);
                    blend = Some(Blend::start(
                        t_task,
                        RESUME_BLEND_S,
                        &task_sp,
                        [x[0], x[1]],
                        [f[0], f[1]],
                    ));
                    let _ = events.push(Event {
                        kind: EV_RESUMED,
                        code: 0,
                        cycle,
                    });
                }
                let sp = match blend.as_ref().and_then(|b| b.apply(t_task, &task_sp)) {
                    Some(sp) => sp,
                    None => {
                        blend = None;
                        task_sp
                    }
                };
                row_sp = sp;
                let out = law.step(&meas, &sp);
                if out.near_singular {
                    flags |= command_flags::NEAR_SINGULAR;
                    near_singular += 1;
                    if near_singular == 1 {
                        let _ = events.push(Event {
                            kind: EV_SINGULAR,
                            code: 0,
                            cycle,
                        });
                    }
                }
                h_out = [out.h_out[0], out.h_out[1]];
                x_m = [out.x_m[0], out.x_m[1]];
                [out.tau_nm[0], out.tau_nm[1]]
            }
            _ => {
                let x = cfg.model.forward_kinematics(&q);
                x_m = [x[0], x[1]];
                safe_tau
            }
        };
        let (tau, cflags) = cond.condition(raw_tau, safe_tau);
        flags |= cflags;
        if have_force && good_force.seq < good_state.seq {
            flags |= command_flags::FORCE_STALE;
        }
        seen_flags |= flags;

        // 4. Publish.
        // The torque answers the newest state received, valid or not (when it was not, the
        // answer is the safe torque): a lockstep plant waits for exactly that.
        let mut cmd = JointTorque {
            seq: cycle,
            stamp_ns: monotonic_ns(),
            answers_seq: newest_state.seq,
            answers_stamp_ns: newest_state.stamp_ns,
            dof: 2,
            mode: decision.mode as u32,
            flags,
            ..JointTorque::default()
        };
        cmd.tau_nm[..2].copy_from_slice(&tau);
        let _ = torque_pub.publish(&cmd);
        let end_ns = monotonic_ns();

        // 5. Count.
        let missed = end_ns > deadline_ns || skipped > 0;
        if missed {
            misses += 1 + skipped;
            consecutive += 1 + skipped;
            max_consecutive = max_consecutive.max(consecutive);
        } else {
            consecutive = 0;
        }
        h_wake.record(actual_ns - scheduled_ns);
        h_compute.record(end_ns - actual_ns);
        h_slack.record(deadline_ns.saturating_sub(end_ns));
        if !lockstep && new_state.is_some() {
            h_age.record(actual_ns.saturating_sub(good_state.stamp_ns));
        }
        if rows.len() < rows.capacity() {
            rows.push(RecordRow {
                t_s: t_task,
                state_seq: good_state.seq,
                mode: decision.mode as u8,
                flags,
                q_rad: [q[0], q[1]],
                qd_rad_s: [qd[0], qd[1]],
                x_m,
                x_d_m: row_sp.x_m,
                f_n: [f[0], f[1]],
                f_d_n: row_sp.f_n,
                tau_nm: tau,
                h_out,
            });
        } else {
            rows_dropped += 1;
        }
        cycle += 1;
        if cycle.is_multiple_of(status_every) {
            let figures = [
                h_wake.figures(),
                h_compute.figures(),
                h_slack.figures(),
                h_age.figures(),
            ];
            let counts = LoopCounts {
                cycle,
                misses,
                max_consecutive,
                seen_flags,
            };
            let status = make_status(status_seq, decision.mode, &counts, &sup, &cond, figures);
            let _ = status_pub.publish(&status);
            status_seq += 1;
        }
        if !opts.run_forever && task_cycle + 1 >= task_cycles {
            break;
        }
    }

    // ---- shutdown: a final stopped command, then report --------------------------------
    let wall_s = (monotonic_ns() - loop_start) as f64 * 1e-9;
    let q = JointVec::<2>::new(good_state.q_rad[0], good_state.q_rad[1]);
    let g = cfg.model.gravity_torques(&q);
    let mut stop_cmd = JointTorque {
        seq: cycle,
        stamp_ns: monotonic_ns(),
        answers_seq: newest_state.seq,
        answers_stamp_ns: newest_state.stamp_ns,
        dof: 2,
        mode: ControllerMode::Stopped as u32,
        ..JointTorque::default()
    };
    stop_cmd.tau_nm[..2].copy_from_slice(&[g[0], g[1]]);
    let _ = torque_pub.publish(&stop_cmd);
    logger_stop.store(true, Ordering::Relaxed);
    let _ = logger.map(|h| h.join());
    let c = cond.counters();
    let summary = LoopSummary {
        cycles: cycle,
        deadline_misses: misses,
        max_consecutive_misses: max_consecutive,
        stale_cycles: sup.stale_cycles_total(),
        skipped_states,
        skipped_releases,
        safe_entries: sup.safe_entries(),
        safe_cycles: sup.safe_cycles(),
        saturated: c.saturated,
        rate_limited: c.rate_limited,
        non_finite_torques: c.non_finite,
        near_singular,
        wake_latency: h_wake.figures(),
        compute: h_compute.figures(),
        slack: h_slack.figures(),
        sample_age: h_age.figures(),
        wall_s,
        rt_warnings: rt.warnings.clone(),
        rt_priority: rt.priority,
    };
    let figures = [
        summary.wake_latency,
        summary.compute,
        summary.slack,
        summary.sample_age,
    ];
    let counts = LoopCounts {
        cycle,
        misses,
        max_consecutive,
        seen_flags,
    };
    let status = make_status(
        status_seq,
        ControllerMode::Stopped,
        &counts,
        &sup,
        &cond,
        figures,
    );
    let _ = status_pub.publish(&status);
    info!(
        "stopped after {cycle} cycles in {wall_s:.2} s: {misses} deadline misses (longest run {max_consecutive}), {} safe-mode entries, wake-up p99 {} us",
        sup.safe_entries(),
        summary.wake_latency.p99_ns / 1000
    );
    let record = RunRecord {
        scenario: cfg.meta.name.clone(),
        period_s,
        tick: tick.name().to_string(),
        plant_lockstep: lockstep,
        rows,
        rows_dropped,
        summary,
    };
    if let Some(path) = &opts.record {
        record.write(path)?;
        info!("record written to {}", path.display());
    }
    Ok(record)
}

/// A lockstep plant re-publishes the state it waits on (for a controller that starts late):
/// the same seq with the same stamp is that repeat, not a new sample and not a backwards seq.
fn is_repeat(s: &JointState, newest: &JointState, cycle: u64) -> bool {
    cycle > 0 && s.seq == newest.seq && s.stamp_ns == newest.stamp_ns
}

/// Counters of the loop that go into controller_status.
struct LoopCounts {
    cycle: u64,
    misses: u64,
    max_consecutive: u64,
    seen_flags: u32,
}

/// One controller_status sample. `figures` are wake-up, compute, slack and sample age.
/// Allocation-free: it runs in the loop at the status rate.
fn make_status(
    seq: u64,
    mode: ControllerMode,
    n: &LoopCounts,
    sup: &Supervisor,
    cond: &TorqueConditioner<2>,
    figures: [tdyn_protocol::Figures; 4],
) -> ControllerStatus {
    let c = cond.counters();
    let [wake_latency, compute, slack, sample_age] = figures;
    ControllerStatus {
        seq,
        stamp_ns: monotonic_ns(),
        mode: mode as u32,
        cycles: n.cycle,
        deadline_misses: n.misses,
        max_consecutive_misses: n.max_consecutive,
        stale_cycles: sup.stale_cycles_total(),
        safe_cycles: sup.safe_cycles(),
        safe_entries: sup.safe_entries(),
        safe_reason: sup.last_reason().map_or(0, |r| r as u32),
        flags: n.seen_flags,
        torque_interventions: c.saturated + c.rate_limited + c.non_finite,
        wake_latency,
        compute,
        slack,
        sample_age,
        ..ControllerStatus::default()
    }
}

/// The low-priority thread that turns loop events into log lines.
fn spawn_event_logger(
    events: Arc<EventRing<256>>,
    stop: Arc<AtomicBool>,
) -> Option<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("tdyn-ctrl-log".into())
        .spawn(move || {
            loop {
                let done = stop.load(Ordering::Relaxed);
                while let Some(e) = events.pop() {
                    match e.kind {
                        EV_SAFE => warn!(
                            "cycle {}: entered safe mode (gravity compensation + damping): {}",
                            e.cycle,
                            SafeReason::from_code(u32::from(e.code)).map_or("unknown", SafeReason::describe)
                        ),
                        EV_RESUMED => info!("cycle {}: inputs good again, back in run mode (setpoint blends in over {RESUME_BLEND_S} s)", e.cycle),
                        EV_PEER_RESTART => warn!("cycle {}: joint_state seq ran backwards: the plant restarted or a sample was replayed", e.cycle),
                        EV_SINGULAR => warn!("cycle {}: Jacobian near singular: damped least-squares inverse in use", e.cycle),
                        _ => {}
                    }
                }
                if events.dropped() > 0 && done {
                    warn!("{} loop events were dropped (event ring full)", events.dropped());
                }
                if done {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
        .ok()
}
