//! The bridge runner: serves any [`Backend`] (the simulator here, real drives in a hardware
//! bridge) on a robot's iceoryx2 topics. It owns the clock, publishes force_sensor then
//! joint_state each cycle, applies torques, and keeps the arm safe when the controller goes
//! quiet: it holds the last torque for `hold_cycles` missed cycles, then applies the safe
//! torque (zero plus joint damping, as a braked drive would), and resumes when fresh torques
//! arrive. Nothing in the loop allocates, locks, logs or formats.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tdyn_protocol::{
    Bus, BusConfig, BusError, ControllerMode, Figures, ForceSensor, JointState, JointTorque,
    MAX_DOF, PROTOCOL_VERSION, PlantStatus, plant_flags, sensor_flags,
};
use tdyn_rt::{Event, EventRing, LatencyHistogram, Periodic, RtSettings, monotonic_ns};
use tracing::{info, warn};

use crate::config::Clock;

/// One reading of the robot.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reading {
    /// Joint positions [rad].
    pub q_rad: [f64; MAX_DOF],
    /// Joint velocities [rad/s].
    pub qd_rad_s: [f64; MAX_DOF],
    /// Force the tool exerts on the environment, task axes [N].
    pub f_n: [f64; MAX_DOF],
    /// Extra [`plant_flags`] the backend reports (contact, diverged, ...).
    pub flags: u32,
}

/// What a robot (simulated or real) must provide to be served by the runner.
///
/// A hardware bridge implements this over its drive bus: `read` samples encoders and the
/// force sensor, `apply` writes torque set-points, `advance` returns at once (the real world
/// advances by itself). Each call must be bounded in time and must not allocate: the runner
/// calls them from its real-time loop.
pub trait Backend {
    /// Number of joints (and task axes of the force sensor).
    fn dof(&self) -> usize;
    /// Whether this is a simulator (reported in the status flags).
    fn simulated(&self) -> bool;
    /// Samples the robot.
    fn read(&mut self) -> Reading;
    /// Applies `tau_nm` (first `dof` entries) and lets one period pass: a simulator
    /// integrates it, a real robot just writes the set-point.
    fn apply(&mut self, tau_nm: &[f64; MAX_DOF]);
}

/// How the runner behaves.
#[derive(Debug, Clone)]
pub struct RunnerOptions {
    /// Which robot's services.
    pub bus: BusConfig,
    /// Who owns the clock.
    pub clock: Clock,
    /// Period [ns].
    pub period_ns: u64,
    /// Missed cycles with the last torque held before the safe torque.
    pub hold_cycles: u64,
    /// Safe torque `-damping * qd` per joint [N m s/rad].
    pub safe_damping: [f64; MAX_DOF],
    /// plant_status every this many cycles.
    pub status_every_cycles: u64,
    /// Stop after this many cycles (`None`: until stopped).
    pub max_cycles: Option<u64>,
    /// Real-time treatment of the loop thread.
    pub rt: RtSettings,
    /// Set to stop (ctrl-c).
    pub stop: Arc<AtomicBool>,
    /// Lockstep only: re-publish the waiting state this often, so a controller that starts
    /// late (after the state went out) still sees it.
    pub republish_ns: u64,
}

/// What the runner measured (written by `plant-sim --summary`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PlantSummary {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles without a fresh torque while a controller was connected (the wait for the first
    /// command and the time after a stopped command do not count).
    pub missed_torques: u64,
    /// Longest run of consecutive missed torques.
    pub max_consecutive_missed: u64,
    /// Cycles with the safe torque applied.
    pub safe_cycles: u64,
    /// Times the safe torque was engaged.
    pub safe_entries: u64,
    /// Torques rejected as invalid.
    pub rejected_torques: u64,
    /// End to end: plant stamp of state k to the plant holding the torque answering k.
    pub end_to_end: Figures,
    /// Plant wake-up latency (real-time clock only).
    pub wake_latency: Figures,
    /// Cycles on which the plant's clock woke up later than its deadline.
    pub deadline_misses: u64,
    /// Wall time [s].
    pub wall_s: f64,
}

/// Errors of the runner.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    /// iceoryx2.
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Lockstep: how long to poll for the answering torque before blocking on its event [ns].
pub const LOCKSTEP_SPIN_NS: u64 = 50_000;

const EV_HOLD: u8 = 1;
const EV_SAFE: u8 = 2;
const EV_RESUMED: u8 = 3;
const EV_REJECTED: u8 = 4;
const EV_STOPPED: u8 = 5;

/// Torque bookkeeping shared by both clocks: hold, safe torque, resume.
struct TorqueKeeper {
    dof: usize,
    hold_cycles: u64,
    safe_damping: [f64; MAX_DOF],
    last_tau: [f64; MAX_DOF],
    last_seq: Option<u64>,
    missed_run: u64,
    missed: u64,
    max_missed_run: u64,
    safe: bool,
    safe_cycles: u64,
    safe_entries: u64,
    rejected: u64,
    controller_stopped: bool,
}

impl TorqueKeeper {
    fn valid(&self, t: &JointTorque) -> bool {
        t.version == PROTOCOL_VERSION
            && t.dof as usize == self.dof
            && t.tau_nm[..self.dof].iter().all(|v| v.is_finite())
    }

    /// Decides this cycle's torque from the newest command (if any). Returns the torque and
    /// whether the command was fresh.
    fn decide(
        &mut self,
        newest: Option<JointTorque>,
        qd: &[f64; MAX_DOF],
        events: &EventRing<64>,
        cycle: u64,
    ) -> [f64; MAX_DOF] {
        let mut fresh = None;
        if let Some(t) = newest
            && self.last_seq != Some(t.seq)
        {
            if self.valid(&t) {
                fresh = Some(t);
            } else {
                self.rejected += 1;
                let _ = events.push(Event {
                    kind: EV_REJECTED,
                    code: 0,
                    cycle,
                });
            }
        }
        match fresh {
            Some(t) => {
                self.last_seq = Some(t.seq);
                let stopped = ControllerMode::from_wire(t.mode) == ControllerMode::Stopped;
                if stopped && !self.controller_stopped {
                    let _ = events.push(Event {
                        kind: EV_STOPPED,
                        code: 0,
                        cycle,
                    });
                }
                self.controller_stopped = stopped;
                if self.safe && !stopped {
                    self.safe = false;
                    let _ = events.push(Event {
                        kind: EV_RESUMED,
                        code: 0,
                        cycle,
                    });
                }
                self.missed_run = 0;
                self.last_tau = t.tau_nm;
            }
            // No controller yet, or it said it stopped: nothing is missing (the safe torque
            // holds the arm either way).
            None if self.last_seq.is_none() || self.controller_stopped => {}
            None => {
                self.missed += 1;
                self.missed_run += 1;
                self.max_missed_run = self.max_missed_run.max(self.missed_run);
                if self.missed_run == 1 {
                    let _ = events.push(Event {
                        kind: EV_HOLD,
                        code: 0,
                        cycle,
                    });
                }
                if self.missed_run > self.hold_cycles && !self.safe {
                    self.safe = true;
                    self.safe_entries += 1;
                    let _ = events.push(Event {
                        kind: EV_SAFE,
                        code: 0,
                        cycle,
                    });
                }
            }
        }
        if self.controller_stopped && !self.safe {
            self.safe = true;
            self.safe_entries += 1;
        }
        if self.safe {
            self.safe_cycles += 1;
            let mut tau = [0.0; MAX_DOF];
            for i in 0..self.dof {
                tau[i] = -self.safe_damping[i] * qd[i];
            }
            tau
        } else {
            self.last_tau
        }
    }

    fn flags(&self) -> u32 {
        let mut f = 0;
        if self.missed_run > 0 && !self.safe {
            f |= plant_flags::HOLDING_TORQUE;
        }
        if self.safe {
            f |= plant_flags::SAFE_TORQUE;
        }
        f
    }
}

/// Serves `backend` until stopped (or `max_cycles`).
pub fn run<B: Backend>(backend: &mut B, opts: &RunnerOptions) -> Result<PlantSummary, RunnerError> {
    let bus = Bus::open("tdyn-plant", &opts.bus)?;
    let removed = bus.cleanup_dead_nodes();
    if removed > 0 {
        info!(
            "removed the iceoryx2 resources of {removed} dead process(es) of prefix {}",
            opts.bus.prefix
        );
    }
    let state_pub = bus.publisher::<JointState>()?;
    let force_pub = bus.publisher::<ForceSensor>()?;
    let status_pub = bus.publisher::<PlantStatus>()?;
    let torque_sub = bus.subscriber::<JointTorque>()?;
    let torque_ev = bus.listener::<JointTorque>()?;
    let dof = backend.dof();
    info!(
        "serving {} joints on prefix {} ({} clock, period {} us); waiting for a controller",
        dof,
        opts.bus.prefix,
        opts.clock.name(),
        opts.period_ns / 1000
    );

    let rt = tdyn_rt::setup::apply(&opts.rt);
    for w in &rt.warnings {
        warn!("{w}");
    }
    let events = Arc::new(EventRing::<64>::new());
    let logger_stop = Arc::new(AtomicBool::new(false));
    let logger = spawn_event_logger(events.clone(), logger_stop.clone(), opts.hold_cycles);
    let mut keeper = TorqueKeeper {
        dof,
        hold_cycles: opts.hold_cycles,
        safe_damping: opts.safe_damping,
        last_tau: [0.0; MAX_DOF],
        last_seq: None,
        missed_run: 0,
        missed: 0,
        max_missed_run: 0,
        // No controller yet: the safe torque until the first command.
        safe: true,
        safe_cycles: 0,
        safe_entries: 0,
        rejected: 0,
        controller_stopped: false,
    };
    let mut h_e2e = LatencyHistogram::new();
    let mut h_wake = LatencyHistogram::new();
    let base_flags = if backend.simulated() {
        plant_flags::SIMULATED
    } else {
        0
    } | if opts.clock == Clock::Lockstep {
        plant_flags::LOCKSTEP
    } else {
        0
    };
    let mut clock = Periodic::new(opts.period_ns);
    let mut cycle = 0u64;
    let mut deadline_misses = 0u64;
    let mut status_seq = 0u64;
    let start_ns = monotonic_ns();
    let mut stopping = false;
    let mut tau_applied = [0.0; MAX_DOF];

    while !stopping
        && !opts.stop.load(Ordering::Relaxed)
        && opts.max_cycles.is_none_or(|m| cycle < m)
    {
        // 1. Sample and publish state `cycle` (force first: the controller wakes on the state).
        let reading = backend.read();
        let publish_ns = monotonic_ns();
        let stamp_ns = match opts.clock {
            Clock::Realtime => publish_ns,
            Clock::Lockstep => cycle * opts.period_ns,
        };
        let flags = base_flags | reading.flags | keeper.flags();
        let force = ForceSensor {
            seq: cycle,
            stamp_ns,
            axes: dof as u32,
            f_n: reading.f_n,
            status: sensor_flags::VALID,
            ..ForceSensor::default()
        };
        let state = JointState {
            seq: cycle,
            stamp_ns,
            dof: dof as u32,
            q_rad: reading.q_rad,
            qd_rad_s: reading.qd_rad_s,
            tau_applied_nm: tau_applied,
            status: flags,
            ..JointState::default()
        };
        let _ = force_pub.publish(&force);
        let _ = state_pub.publish(&state);

        // 2. Get the torque for the coming period.
        let newest = match opts.clock {
            Clock::Realtime => {
                // Until the tick, watch for the answer to this state: its arrival time is the
                // end-to-end latency. The newest torque is applied at the tick (zero-order
                // hold), whichever state it answers: a late answer or the controller's final
                // stopped command must not be drained here and lost.
                let deadline_ns = clock.next_ns();
                let mut answer: Option<JointTorque> = None;
                let mut newest: Option<JointTorque> = None;
                loop {
                    torque_sub.take_each(|t| {
                        if t.answers_seq == cycle && answer.is_none() {
                            answer = Some(*t);
                        }
                        newest = Some(*t);
                    })?;
                    let now = monotonic_ns();
                    if answer.is_some() {
                        h_e2e.record(now - publish_ns);
                        break;
                    }
                    // Leave the last 50 us to the absolute-deadline sleep.
                    if now + 50_000 >= deadline_ns || opts.stop.load(Ordering::Relaxed) {
                        break;
                    }
                    // Listener::wait has a high-resolution timeout (ppoll), so this returns at
                    // the answer or just before the tick, never jiffies late.
                    torque_ev.wait(Duration::from_nanos(deadline_ns - now - 50_000))?;
                }
                let Some(release) = wait_release(&mut clock, &opts.stop) else {
                    break;
                };
                h_wake.record(release.latency_ns());
                deadline_misses += release.skipped;
                torque_sub.take_latest()?.or(newest)
            }
            Clock::Lockstep => {
                // Wait for the torque that answers this state; nothing moves meanwhile.
                let mut last_pub = publish_ns;
                loop {
                    let mut answer = None;
                    torque_sub.take_each(|t| {
                        if t.answers_seq == cycle
                            || ControllerMode::from_wire(t.mode) == ControllerMode::Stopped
                        {
                            answer = Some(*t);
                        }
                    })?;
                    if answer.is_some() || opts.stop.load(Ordering::Relaxed) {
                        break answer;
                    }
                    let now = monotonic_ns();
                    if now - last_pub > opts.republish_ns {
                        let _ = force_pub.publish(&force);
                        let _ = state_pub.publish(&state);
                        last_pub = now;
                    }
                    // The answer usually comes within microseconds: poll briefly before
                    // blocking on the event (saves a wake-up a cycle; lockstep only).
                    if now - publish_ns < LOCKSTEP_SPIN_NS {
                        core::hint::spin_loop();
                        continue;
                    }
                    torque_ev.wait(Duration::from_millis(20))?;
                }
            }
        };
        if opts.clock == Clock::Lockstep
            && let Some(t) = newest
            && t.answers_seq == cycle
        {
            h_e2e.record(monotonic_ns() - publish_ns);
        }
        if opts.clock == Clock::Lockstep && newest.is_none() {
            // Stopped while waiting: do not advance on a torque nobody sent.
            stopping = true;
            continue;
        }
        let tau = keeper.decide(newest, &reading.qd_rad_s, &events, cycle);
        // 3. Let one period pass with it.
        backend.apply(&tau);
        tau_applied = tau;
        cycle += 1;
        if cycle.is_multiple_of(opts.status_every_cycles) {
            let status = status(
                &keeper,
                base_flags | keeper.flags(),
                cycle,
                status_seq,
                &h_e2e,
                &h_wake,
            );
            let _ = status_pub.publish(&status);
            status_seq += 1;
        }
    }
    let _ = status_pub.publish(&status(
        &keeper,
        base_flags | keeper.flags(),
        cycle,
        status_seq,
        &h_e2e,
        &h_wake,
    ));
    logger_stop.store(true, Ordering::Relaxed);
    let _ = logger.map(|h| h.join());
    let summary = PlantSummary {
        cycles: cycle,
        missed_torques: keeper.missed,
        max_consecutive_missed: keeper.max_missed_run,
        safe_cycles: keeper.safe_cycles,
        safe_entries: keeper.safe_entries,
        rejected_torques: keeper.rejected,
        end_to_end: h_e2e.figures(),
        wake_latency: h_wake.figures(),
        deadline_misses,
        wall_s: (monotonic_ns() - start_ns) as f64 * 1e-9,
    };
    info!(
        "stopped after {} cycles in {:.2} s: {} missed torques (longest run {}), end-to-end p50 {} us, p99 {} us",
        summary.cycles,
        summary.wall_s,
        summary.missed_torques,
        summary.max_consecutive_missed,
        summary.end_to_end.p50_ns / 1000,
        summary.end_to_end.p99_ns / 1000
    );
    Ok(summary)
}

fn wait_release(clock: &mut Periodic, stop: &AtomicBool) -> Option<tdyn_rt::Release> {
    loop {
        if let Some(r) = clock.wait() {
            return Some(r);
        }
        if stop.load(Ordering::Relaxed) {
            return None;
        }
    }
}

fn status(
    k: &TorqueKeeper,
    flags: u32,
    cycle: u64,
    seq: u64,
    e2e: &LatencyHistogram,
    wake: &LatencyHistogram,
) -> PlantStatus {
    PlantStatus {
        seq,
        stamp_ns: monotonic_ns(),
        flags,
        cycles: cycle,
        missed_torques: k.missed,
        max_consecutive_missed: k.max_missed_run,
        safe_cycles: k.safe_cycles,
        rejected_torques: k.rejected,
        end_to_end: e2e.figures(),
        wake_latency: wake.figures(),
        ..PlantStatus::default()
    }
}

fn spawn_event_logger(
    events: Arc<EventRing<64>>,
    stop: Arc<AtomicBool>,
    hold: u64,
) -> Option<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("tdyn-plant-log".into())
        .spawn(move || {
            let mut seen_first = false;
            loop {
                let done = stop.load(Ordering::Relaxed);
                while let Some(e) = events.pop() {
                    match e.kind {
                        // The first hold is the wait for the first controller: not news.
                        EV_HOLD if seen_first => info!("cycle {}: no fresh torque: holding the last one for up to {hold} cycles", e.cycle),
                        EV_SAFE if seen_first => warn!("cycle {}: no torque for {hold} cycles: safe torque (zero plus damping)", e.cycle),
                        EV_RESUMED => {
                            if seen_first {
                                info!("cycle {}: fresh torques again: applying them", e.cycle);
                            } else {
                                info!("cycle {}: controller connected", e.cycle);
                            }
                            seen_first = true;
                        }
                        EV_REJECTED => warn!("cycle {}: rejected an invalid torque (non-finite, wrong dof or protocol version)", e.cycle),
                        EV_STOPPED => info!("cycle {}: the controller stopped: safe torque", e.cycle),
                        _ => {}
                    }
                }
                if done {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
        .ok()
}
