//! The bridge runner: serves any [`Backend`] (the simulator here, real drives in a hardware
//! bridge) on a robot's iceoryx2 topics. Each cycle it samples the robot, publishes
//! force_sensor then joint_state, lets its [`clock`] wait for the torque of the coming period,
//! lets the [`keeper`] decide what the robot gets, and applies it. Nothing in
//! [`BridgeLoop::cycle`] allocates, locks, logs or formats.
//!
//! - [`backend`]: what a robot provides (`read`, `apply`, `hold`).
//! - [`clock`]: real time (own clock, zero-order hold) or lockstep (wait for the answer).
//! - [`keeper`]: one bound controller, the plant's own limits, brake / hold / safe torque.
//! - [`ports`]: the iceoryx2 ports. [`events`]: the log ring and its thread.

pub mod backend;
pub mod clock;
pub mod events;
pub mod keeper;
pub mod ports;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use serde::{Deserialize, Serialize};
use tdyn_protocol::{
    Bus, BusConfig, BusError, Claim, ClaimError, Figures, ForceSensor, JointState, MAX_DOF,
    PlantStatus, Role, plant_flags, sensor_flags,
};
use tdyn_rt::{LatencyHistogram, Periodic, RtReport, RtSettings, monotonic_ns};
use tracing::{info, warn};

pub use backend::{Backend, Reading};
use clock::{PlantClock, Waited};
use events::EventLogger;
use keeper::{Apply, KeeperConfig, TorqueKeeper};
use ports::PlantPorts;

use crate::config::{Clock, TorqueTiming};

/// How the runner behaves.
#[derive(Debug, Clone)]
pub struct RunnerOptions {
    /// Which robot's services.
    pub bus: BusConfig,
    /// Who owns the clock.
    pub clock: Clock,
    /// When a torque takes effect (real-time clock only; lockstep applies the answer over
    /// its period).
    pub torque_timing: TorqueTiming,
    /// Period [ns].
    pub period_ns: u64,
    /// Missed cycles with the last torque held before the safe torque.
    pub hold_cycles: u64,
    /// Safe torque `-damping * qd` per joint [N m s/rad].
    pub safe_damping: [f64; MAX_DOF],
    /// The plant's own saturation per joint [N m].
    pub tau_max_nm: [f64; MAX_DOF],
    /// The plant's own rate limit per joint, as the largest change per period [N m].
    pub tau_step_max_nm: [f64; MAX_DOF],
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
    /// Loop cycles run (one keeper decision each).
    pub cycles: u64,
    /// Periods served: the simulated time in periods (more than `cycles` when the clock woke
    /// whole periods late and the simulator caught up).
    pub periods: u64,
    /// Cycles without a fresh torque while a controller was bound (the wait for the first
    /// command and the time after a final command do not count).
    pub missed_torques: u64,
    /// Longest run of consecutive missed torques.
    pub max_consecutive_missed: u64,
    /// Cycles with the safe torque applied.
    pub safe_cycles: u64,
    /// Times the safe torque was engaged.
    pub safe_entries: u64,
    /// Cycles on the brakes, before any controller commanded the arm.
    pub braked_cycles: u64,
    /// Torques rejected as invalid.
    pub rejected_torques: u64,
    /// Torques rejected because another controller than the bound one sent them.
    pub foreign_torques: u64,
    /// Commands clamped to the plant's torque limit.
    pub saturated_torques: u64,
    /// Commands clamped to the plant's rate limit.
    pub rate_limited_torques: u64,
    /// Largest change of the applied torque between two periods while a controller's command
    /// was applied [N m].
    pub max_command_step_nm: f64,
    /// Largest |torque| applied to any joint [N m].
    pub max_abs_torque_nm: f64,
    /// Publishes, receives and waits that failed.
    pub bus_errors: u64,
    /// End to end: plant stamp of state k to the plant holding the torque answering k.
    pub end_to_end: Figures,
    /// Plant wake-up latency (real-time clock only).
    pub wake_latency: Figures,
    /// Cycles on which the plant's clock woke up later than its deadline.
    pub deadline_misses: u64,
    /// Wall time [s].
    pub wall_s: f64,
    /// SCHED_FIFO priority obtained.
    pub rt_priority: Option<i32>,
}

/// Errors of the runner.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    /// Another plant or bridge holds this robot.
    #[error(transparent)]
    Claimed(#[from] ClaimError),
    /// iceoryx2.
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Most periods the simulator catches up after its clock woke late (beyond, simulated time
/// falls behind real time; the skipped releases are counted as deadline misses either way).
pub const MAX_CATCH_UP_PERIODS: u64 = 50;

/// Serves `backend` until stopped (or `max_cycles`).
pub fn run<B: Backend>(backend: &mut B, opts: &RunnerOptions) -> Result<PlantSummary, RunnerError> {
    let mut lp = BridgeLoop::start(backend, opts)?;
    while lp.cycle(backend) {}
    Ok(lp.finish())
}

/// The runner's loop with all its parts: [`BridgeLoop::start`], then [`BridgeLoop::cycle`]
/// until it returns false, then [`BridgeLoop::finish`].
#[derive(Debug)]
pub struct BridgeLoop<'a> {
    opts: &'a RunnerOptions,
    id: u64,
    dof: usize,
    base_flags: u32,
    ports: PlantPorts,
    clock: PlantClock,
    keeper: TorqueKeeper,
    logger: EventLogger,
    rt: RtReport,
    e2e: LatencyHistogram,
    wake: LatencyHistogram,
    /// The next state's seq: periods served (more than cycles when the clock caught up).
    seq: u64,
    /// Loop cycles run (one decision of the keeper each).
    cycle: u64,
    status_seq: u64,
    deadline_misses: u64,
    bus_errors_logged: bool,
    /// `next_tick`: the decision of the last cycle, applied over this one's period.
    pending: Apply,
    /// `next_tick`: the torque applied over the last period (the keeper's is one ahead).
    applied_nm: [f64; MAX_DOF],
    start_ns: u64,
    _bus: Bus,
    _claim: Claim,
}

impl<'a> BridgeLoop<'a> {
    /// Claims the plant role, opens the ports, starts the logger, applies the real-time setup.
    pub fn start<B: Backend>(backend: &B, opts: &'a RunnerOptions) -> Result<Self, RunnerError> {
        let claim = Claim::acquire(&opts.bus, Role::Plant)?;
        let bus = Bus::open(&format!("tdyn-plant-{}", std::process::id()), &opts.bus)?;
        let removed = bus.cleanup_dead_nodes();
        if removed > 0 {
            info!(
                "removed the iceoryx2 resources of {removed} dead process(es) of prefix {}",
                opts.bus.prefix
            );
        }
        let ports = PlantPorts::open(&bus)?;
        let dof = backend.dof();
        info!(
            "serving {dof} joints on prefix {} ({} clock{}, period {} us); on the brakes until a controller commands the arm",
            opts.bus.prefix,
            opts.clock.name(),
            match opts.clock {
                Clock::Realtime => format!(", torque applied at {}", opts.torque_timing.name()),
                Clock::Lockstep => String::new(),
            },
            opts.period_ns / 1000
        );
        // The logger first: started after the real-time setup it would inherit SCHED_FIFO.
        let logger = EventLogger::start(opts.hold_cycles);
        let rt = tdyn_rt::setup::apply(&opts.rt);
        for w in &rt.warnings {
            warn!("{w}");
        }
        let base_flags = if backend.simulated() {
            plant_flags::SIMULATED
        } else {
            0
        } | if opts.clock == Clock::Lockstep {
            plant_flags::LOCKSTEP
        } else {
            0
        };
        let clock = match opts.clock {
            Clock::Realtime => PlantClock::Realtime {
                clock: Periodic::new(opts.period_ns),
            },
            Clock::Lockstep => PlantClock::Lockstep {
                republish_ns: opts.republish_ns,
            },
        };
        Ok(BridgeLoop {
            opts,
            id: tdyn_protocol::claim::new_instance_id(),
            dof,
            base_flags,
            ports,
            clock,
            keeper: TorqueKeeper::new(KeeperConfig {
                dof,
                hold_cycles: opts.hold_cycles,
                safe_damping: opts.safe_damping,
                tau_max_nm: opts.tau_max_nm,
                tau_step_max_nm: opts.tau_step_max_nm,
            }),
            logger,
            rt,
            e2e: LatencyHistogram::new(),
            wake: LatencyHistogram::new(),
            seq: 0,
            cycle: 0,
            status_seq: 0,
            deadline_misses: 0,
            bus_errors_logged: false,
            pending: Apply::Brake,
            applied_nm: [0.0; MAX_DOF],
            start_ns: monotonic_ns(),
            _bus: bus,
            _claim: claim,
        })
    }

    /// Loop cycles run so far.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// One cycle: sample and publish state `k`, wait for the torque, apply it. False when the
    /// loop must end (stopped, or `max_cycles`).
    pub fn cycle<B: Backend>(&mut self, backend: &mut B) -> bool {
        let stop = &self.opts.stop;
        if stop.load(core::sync::atomic::Ordering::Relaxed)
            || self.opts.max_cycles.is_some_and(|m| self.cycle >= m)
        {
            return false;
        }
        let k = self.seq;
        let reading = backend.read();
        let publish_ns = monotonic_ns();
        let stamp_ns = match self.opts.clock {
            Clock::Realtime => publish_ns,
            Clock::Lockstep => k * self.opts.period_ns,
        };
        let (force, state) = self.samples(k, stamp_ns, &reading);
        self.ports.publish_pair(&force, &state);
        let waited = self.clock.wait_torque(
            &mut self.ports,
            &mut self.keeper,
            k,
            publish_ns,
            &state,
            &force,
            stop,
        );
        if let Some(e2e) = waited.end_to_end_ns {
            self.e2e.record(e2e);
        }
        // A real arm's physics never pauses: when the plant's clock woke whole periods late,
        // the robot lived through them with the torque it held, and the simulator catches up
        // (bounded), so simulated time, stamps and seq keep real time under load.
        let mut periods = 1;
        if let Some(r) = waited.release {
            self.wake.record(r.latency_ns());
            self.deadline_misses += r.skipped;
            periods += r.skipped.min(MAX_CATCH_UP_PERIODS);
        }
        if waited.stopped {
            // Stopped while waiting: do not advance on a torque nobody sent.
            return false;
        }
        let (apply, ev) = self
            .keeper
            .decide(waited.newest.as_ref(), &reading.qd_rad_s);
        events::push_keeper(self.logger.ring(), &ev, k);
        self.apply(backend, apply, &waited, periods);
        if self.ports.bus_errors() > 0 && !self.bus_errors_logged {
            events::push_bus_error(self.logger.ring(), k);
            self.bus_errors_logged = true;
        }
        self.seq += periods;
        self.cycle += 1;
        if self.cycle.is_multiple_of(self.opts.status_every_cycles) {
            let status = self.status();
            self.ports.publish_status(&status);
            self.status_seq += 1;
        }
        true
    }

    /// Integrates the `periods` served with the keeper's decision, as the torque timing says.
    fn apply<B: Backend>(&mut self, backend: &mut B, apply: Apply, waited: &Waited, periods: u64) {
        let timing = match self.opts.clock {
            Clock::Lockstep => TorqueTiming::Period,
            Clock::Realtime => self.opts.torque_timing,
        };
        let apply = match timing {
            TorqueTiming::NextTick => {
                let now = core::mem::replace(&mut self.pending, apply);
                self.applied_nm = match now {
                    Apply::Brake => [0.0; MAX_DOF],
                    Apply::Torque(tau) => tau,
                };
                now
            }
            _ => apply,
        };
        for i in 0..periods {
            match apply {
                Apply::Brake => backend.hold(),
                Apply::Torque(tau) if i == 0 && timing == TorqueTiming::Arrival => {
                    let arrival = waited.newest_after_ns as f64 / self.opts.period_ns as f64;
                    backend.apply_arriving(&tau, arrival.min(1.0));
                }
                Apply::Torque(tau) => backend.apply(&tau),
            }
        }
    }

    fn samples(&self, k: u64, stamp_ns: u64, r: &Reading) -> (ForceSensor, JointState) {
        let force = ForceSensor {
            seq: k,
            stamp_ns,
            components: r.components,
            force_n: r.force_n,
            moment_nm: r.moment_nm,
            status: sensor_flags::VALID,
            plant_id: self.id,
            ..ForceSensor::default()
        };
        let state = JointState {
            seq: k,
            stamp_ns,
            dof: self.dof as u32,
            q_rad: r.q_rad,
            qd_rad_s: r.qd_rad_s,
            tau_applied_nm: if self.opts.clock == Clock::Realtime
                && self.opts.torque_timing == TorqueTiming::NextTick
            {
                self.applied_nm
            } else {
                *self.keeper.applied()
            },
            status: self.base_flags | r.flags | self.keeper.flags(),
            plant_id: self.id,
            controller_id: self.keeper.bound_controller(),
            ..JointState::default()
        };
        (force, state)
    }

    fn status(&self) -> PlantStatus {
        let c = self.keeper.counts();
        PlantStatus {
            seq: self.status_seq,
            stamp_ns: monotonic_ns(),
            flags: self.base_flags | self.keeper.flags(),
            plant_id: self.id,
            controller_id: self.keeper.bound_controller(),
            pid: std::process::id(),
            cycles: self.cycle,
            missed_torques: c.missed,
            max_consecutive_missed: c.max_missed_run,
            safe_cycles: c.safe_cycles,
            rejected_torques: c.rejected,
            foreign_torques: c.foreign,
            saturated_torques: c.saturated,
            rate_limited_torques: c.rate_limited,
            bus_errors: self.ports.bus_errors(),
            deadline_misses: self.deadline_misses,
            end_to_end: Figures::from_array(self.e2e.percentiles().as_array()),
            wake_latency: Figures::from_array(self.wake.percentiles().as_array()),
            ..PlantStatus::default()
        }
    }

    /// Publishes the last status, stops the logger, returns the summary.
    pub fn finish(mut self) -> PlantSummary {
        let status = self.status();
        self.ports.publish_status(&status);
        let c = self.keeper.counts();
        let summary = PlantSummary {
            cycles: self.cycle,
            periods: self.seq,
            missed_torques: c.missed,
            max_consecutive_missed: c.max_missed_run,
            safe_cycles: c.safe_cycles,
            safe_entries: c.safe_entries,
            braked_cycles: c.braked_cycles,
            rejected_torques: c.rejected,
            foreign_torques: c.foreign,
            saturated_torques: c.saturated,
            rate_limited_torques: c.rate_limited,
            max_command_step_nm: c.max_command_step_nm,
            max_abs_torque_nm: c.max_abs_torque_nm,
            bus_errors: self.ports.bus_errors(),
            end_to_end: status.end_to_end,
            wake_latency: status.wake_latency,
            deadline_misses: self.deadline_misses,
            wall_s: (monotonic_ns() - self.start_ns) as f64 * 1e-9,
            rt_priority: self.rt.priority,
        };
        self.logger.finish();
        info!(
            "stopped after {} cycles in {:.2} s: {} missed torques (longest run {}), {} foreign and {} invalid torques refused, end-to-end p50 {} us, p99 {} us",
            summary.cycles,
            summary.wall_s,
            summary.missed_torques,
            summary.max_consecutive_missed,
            summary.foreign_torques,
            summary.rejected_torques,
            summary.end_to_end.p50_ns / 1000,
            summary.end_to_end.p99_ns / 1000
        );
        summary
    }
}
