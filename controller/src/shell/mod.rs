//! The real-time shell around the core. It only moves data: wait for the release, read the
//! newest samples, let the tracker judge them and the core compute the command, publish,
//! count. Nothing in [`ControllerLoop::cycle`] allocates, locks, logs or formats: the record
//! leaves through a lock-free ring to a writer thread, histograms have fixed buckets, and
//! events leave through a lock-free ring to a logger thread; both threads start before the
//! real-time setup, so they run at normal priority, unpinned.
//!
//! - [`ports`]: the iceoryx2 ports, wire <-> core conversion, the wait for the plant.
//! - [`release`]: timer, phase-locked timer or state release, one `next()`.
//! - [`stats`]: wake-up, compute, slack, sample age, deadline misses.
//! - [`events`]: the event ring and its logger thread.

pub mod events;
pub mod ports;
pub mod release;
pub mod stats;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tdyn_protocol::{
    Bus, BusConfig, BusError, Claim, ClaimError, ControllerMode, ControllerStatus, ControllerTrace,
    JointTorque, PROTOCOL_VERSION, Role, command_flags,
};
use tdyn_rt::{RtReport, monotonic_ns};
use tracing::{info, warn};

use crate::config::{Tick, Validated};
use crate::core::safety::SafeReason;
use crate::core::tracker::{Arrivals, Clocking, InputTracker, TrackerConfig};
use crate::core::types::{Mode, StateSample, WrenchSample};
use crate::core::{ControllerCore, CycleInput, CycleOutput};
use crate::record::{LoopSummary, RecordHeader, RecordRow, RecordSink, RecordWriter};
use events::EventLogger;
use ports::{Found, NotFound, Ports, flags_to_wire, mode_to_wire};
use release::{ReleaseSource, Released};
use stats::{CycleTiming, LoopStats};

/// What the caller decides about a run (the scenario decides the rest).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Which robot's services.
    pub bus: BusConfig,
    /// Stream the run record to this file.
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
    /// Another controller holds this robot.
    #[error(transparent)]
    Claimed(#[from] ClaimError),
    /// No plant answered within `controller.wait_for_plant_s`.
    #[error(
        "no joint_state arrived on {service} ({files}) within {waited_s} s; {in_use}; start plant-sim (or your bridge) with --prefix {prefix}, or raise controller.wait_for_plant_s"
    )]
    NoPlant {
        /// Service waited on.
        service: String,
        /// Seconds waited.
        waited_s: f64,
        /// Prefix in use.
        prefix: String,
        /// The iceoryx2 file prefix and root this controller uses.
        files: String,
        /// The iceoryx2 file and service prefixes found on this machine (a bridge with a
        /// wrong file prefix or root shows here).
        in_use: String,
    },
    /// States came but no force reading of the same cycle.
    #[error(
        "joint_state arrives on {service} but never a force_sensor reading of the same seq: the plant or bridge must publish force_sensor (components 3 or 6, zeros without a sensor) just before every joint_state"
    )]
    NoForce {
        /// Service.
        service: String,
    },
    /// The plant speaks another protocol or has another number of joints.
    #[error("the plant on {service} does not match this controller: {detail}")]
    PeerMismatch {
        /// Service.
        service: String,
        /// What differs and what to do.
        detail: String,
    },
    /// The plant's start state is outside what the configuration accepts.
    #[error("{file}: {key}: {detail}")]
    StartRefused {
        /// Scenario file.
        file: String,
        /// The key to change.
        key: String,
        /// What is wrong.
        detail: String,
    },
    /// The plant went silent for good.
    #[error(
        "no joint_state for {lost_s} s (controller.watchdog.plant_lost_s): the plant on prefix {prefix} is gone; the controller stopped in safe mode"
    )]
    PlantLost {
        /// Seconds without a state.
        lost_s: f64,
        /// Prefix.
        prefix: String,
    },
    /// The plant obeys another controller.
    #[error(
        "the plant on prefix {prefix} applies the torques of another controller (instance {other:#x}), not this one's: another controller commands this robot; this one stopped"
    )]
    BoundElsewhere {
        /// Prefix.
        prefix: String,
        /// The other controller's instance id.
        other: u64,
    },
    /// iceoryx2.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// Writing the record.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// The loop's figures (also written to the record).
    pub summary: LoopSummary,
    /// Stopped by the caller (ctrl-c) before the task ended.
    pub stopped: bool,
}

/// Cycles after our first torque within which the plant must show it is bound to us.
const BIND_GRACE_CYCLES: u64 = 50;

/// Runs the controller until the task ends (or `opts.stop`).
pub fn run(cfg: &Validated, opts: &RunOptions) -> Result<RunOutcome, RunError> {
    let Some(mut lp) = ControllerLoop::start(cfg, opts)? else {
        info!("stopped while waiting for the plant");
        return Ok(RunOutcome {
            summary: LoopSummary::default(),
            stopped: true,
        });
    };
    let end = loop {
        if let Some(end) = lp.cycle() {
            break end;
        }
    };
    lp.finish(end)
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The task ran to its end.
    TaskDone,
    /// The caller asked to stop.
    Stopped,
    /// No state for the plant-lost window.
    PlantLost,
    /// The plant obeys another controller.
    BoundElsewhere(u64),
}

impl End {
    /// The name in the record's summary (`LoopSummary::end`).
    pub fn name(self) -> &'static str {
        match self {
            End::TaskDone => "task_done",
            End::Stopped => "stopped",
            End::PlantLost => "plant_lost",
            End::BoundElsewhere(_) => "bound_elsewhere",
        }
    }
}

/// The controller's loop with all its parts: built by [`ControllerLoop::start`], driven one
/// cycle at a time by [`ControllerLoop::cycle`], ended by [`ControllerLoop::finish`].
#[derive(Debug)]
pub struct ControllerLoop<'a> {
    cfg: &'a Validated,
    opts: &'a RunOptions,
    id: u64,
    tick: Tick,
    lockstep: bool,
    task_cycles: u64,
    ports: Ports,
    source: ReleaseSource,
    tracker: InputTracker,
    core: ControllerCore,
    stats: LoopStats,
    logger: EventLogger,
    record: Option<(RecordWriter, RecordSink)>,
    rt: RtReport,
    cycle: u64,
    status_seq: u64,
    last_state_ns: u64,
    first_cmd_cycle: Option<u64>,
    last_mode: Mode,
    bus_errors_logged: bool,
    loop_start_ns: u64,
    // Last: the node outlives its ports, the claim outlives them all.
    _bus: Bus,
    _claim: Claim,
}

impl<'a> ControllerLoop<'a> {
    /// Claims the controller role, opens the ports, waits for the plant, starts the logger and
    /// record threads, then applies the real-time setup. `None` when stopped while waiting.
    pub fn start(cfg: &'a Validated, opts: &'a RunOptions) -> Result<Option<Self>, RunError> {
        let claim = Claim::acquire(&opts.bus, Role::Controller)?;
        // A record path that cannot be written fails now, not after the task.
        let record_file = opts
            .record
            .as_deref()
            .map(RecordWriter::create)
            .transpose()?;
        let bus = open_bus(opts)?;
        let mut ports = Ports::open(&bus)?;
        let sh = &cfg.shell;
        let service = opts.bus.service_name::<tdyn_protocol::JointState>();
        info!(
            "waiting for joint_state and force_sensor on {service} (up to {} s)",
            sh.wait_for_plant_ns as f64 * 1e-9
        );
        let Some(found) = wait_for_plant(&mut ports, cfg, opts, &service)? else {
            return Ok(None);
        };
        let tick_now = opts.tick.unwrap_or(sh.tick);
        check_found(cfg, &found, &service, tick_now)?;
        let lockstep = found.lockstep;
        let tick = tick_for(tick_now, &found, &service);
        info!(
            "plant found (seq {}, {}); tick = {}, period {} us, task {} s",
            found.state.seq,
            if lockstep { "lockstep" } else { "real time" },
            tick.name(),
            sh.period_ns / 1000,
            cfg.meta.duration_s
        );
        // Helper threads first: started after the real-time setup they would inherit the
        // loop's SCHED_FIFO priority and CPU.
        let logger = EventLogger::start();
        let record = match record_file {
            Some(file) => Some(start_record(file, cfg, tick, lockstep)?),
            None => None,
        };
        let rt = tdyn_rt::setup::apply(
            &sh.rt
                .resolve(tdyn_rt::setup::DEFAULT_CONTROLLER_PRIORITY, !lockstep),
        );
        for w in &rt.warnings {
            warn!("{w}");
        }
        let now = monotonic_ns();
        let source = release_source(sh, tick, &found, now);
        let tracker = tracker_for(cfg, tick, &found);
        let core = cfg.build_core(&found.state.q_rad);
        Ok(Some(ControllerLoop {
            cfg,
            opts,
            id: tdyn_protocol::claim::new_instance_id(),
            tick,
            lockstep,
            task_cycles: cfg.task_cycles(),
            ports,
            source,
            tracker,
            core,
            stats: LoopStats::new(),
            logger,
            record,
            rt,
            cycle: 0,
            status_seq: 0,
            last_state_ns: now,
            first_cmd_cycle: None,
            last_mode: Mode::Run,
            bus_errors_logged: false,
            loop_start_ns: now,
            _bus: bus,
            _claim: claim,
        }))
    }

    /// This controller's instance id (in every torque it publishes).
    pub fn instance_id(&self) -> u64 {
        self.id
    }

    /// Torques published so far (each is one iceoryx2 sample; the allocation test counts).
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// One cycle: release, judge, compute, publish, count. `Some` when the loop must end.
    pub fn cycle(&mut self) -> Option<End> {
        let stop = &self.opts.stop;
        let Some(rel) = self.source.next(&mut self.ports, stop) else {
            return Some(End::Stopped);
        };
        let force = self.ports.take_force();
        let law = self.core.law();
        let tracked = self.tracker.update(
            &Arrivals {
                skipped: rel.skipped,
                state: rel.state.as_ref(),
                force: force.as_ref(),
                timed_out: rel.timed_out,
                now_ns: rel.actual_ns,
            },
            |w| law.task_force(w),
        );
        let ring = self.logger.ring();
        // The plant-lost window counts time without any state of the followed plant.
        if rel.state.is_some() && tracked.fault != Some(SafeReason::ForeignPlant) {
            self.last_state_ns = rel.actual_ns;
        }
        if tracked.new_plant {
            events::push(ring, events::NEW_PLANT, 0, self.cycle);
        }
        match tracked.fault {
            Some(SafeReason::SeqBackwards) => events::push(ring, events::SEQ_FAULT, 0, self.cycle),
            Some(SafeReason::SeqJump) => events::push(ring, events::SEQ_FAULT, 1, self.cycle),
            _ => {}
        }
        let newest = *self.tracker.newest_state();
        let out = self.core.cycle(&CycleInput {
            tracked: &tracked,
            state: self.tracker.good_state(),
            newest: &newest,
            force: self.tracker.good_force(),
            first: self.cycle == 0,
        });
        if let Some(r) = out.entered_safe {
            events::push(ring, events::SAFE, r as u8, self.cycle);
        }
        if out.resumed {
            events::push(ring, events::RESUMED, 0, self.cycle);
        }
        if out.first_singular {
            events::push(ring, events::SINGULAR, 0, self.cycle);
        }
        if let Some(e) = out.contact_event {
            events::push(ring, events::CONTACT, e.code(), self.cycle);
        }
        if let Some(e) = out.sensing_event {
            let code = u8::from(e == crate::core::sensing::SensingEvent::TareSkipped);
            events::push(ring, events::SENSING, code, self.cycle);
        }
        self.last_mode = out.mode;
        let wire_flags = flags_to_wire(out.flags);
        let cmd = self.command(&newest, mode_to_wire(out.mode), &out.tau_nm, wire_flags);
        self.ports.publish_torque(&cmd);
        let end_ns = monotonic_ns();
        self.first_cmd_cycle.get_or_insert(self.cycle);
        let state = self.tracker.good_state();
        self.stats.count(
            &CycleTiming {
                scheduled_ns: rel.scheduled_ns,
                actual_ns: rel.actual_ns,
                deadline_ns: rel.deadline_ns,
                skipped: rel.skipped,
                end_ns,
                // Every release's, also one that found no new state and used the one before.
                sample_age_ns: (!self.lockstep)
                    .then(|| rel.actual_ns.saturating_sub(state.stamp_ns)),
            },
            wire_flags,
        );
        // After the torque: the trace and the record, outside its timing budget.
        let trace = self.trace(&out, cmd.seq, wire_flags);
        self.ports.publish_trace(&trace);
        if let Some((_, sink)) = &mut self.record {
            sink.push(record_row(
                &out,
                state,
                self.tracker.good_force(),
                wire_flags,
            ));
        }
        if self.ports.bus_errors() > 0 && !self.bus_errors_logged {
            events::push(ring, events::BUS_ERROR, 0, self.cycle);
            self.bus_errors_logged = true;
        }
        self.cycle += 1;
        if self
            .cycle
            .is_multiple_of(self.cfg.shell.status_every_cycles)
        {
            let status = self.status(mode_to_wire(out.mode));
            self.ports.publish_status(&status);
            self.status_seq += 1;
        }
        self.end_reason(&newest, tracked.task_cycle, &rel)
    }

    fn end_reason(&mut self, newest: &StateSample, task_cycle: u64, rel: &Released) -> Option<End> {
        if rel.actual_ns.saturating_sub(self.last_state_ns) > self.cfg.shell.plant_lost_ns
            && !self.opts.run_forever
        {
            events::push(self.logger.ring(), events::PLANT_LOST, 0, self.cycle);
            return Some(End::PlantLost);
        }
        if let Some(first) = self.first_cmd_cycle
            && self.cycle > first + BIND_GRACE_CYCLES
            && newest.bound_controller != 0
            && newest.bound_controller != self.id
        {
            events::push(self.logger.ring(), events::BOUND_ELSEWHERE, 0, self.cycle);
            return Some(End::BoundElsewhere(newest.bound_controller));
        }
        if !self.opts.run_forever && task_cycle + 1 >= self.task_cycles {
            return Some(End::TaskDone);
        }
        if self.opts.stop.load(Ordering::Relaxed) {
            return Some(End::Stopped);
        }
        None
    }

    fn command(
        &self,
        answers: &StateSample,
        mode: ControllerMode,
        tau_nm: &[f64; 8],
        flags: u32,
    ) -> JointTorque {
        JointTorque {
            seq: self.cycle,
            stamp_ns: monotonic_ns(),
            answers_seq: answers.seq,
            answers_stamp_ns: answers.stamp_ns,
            dof: self.cfg.shell.dof as u32,
            tau_nm: *tau_nm,
            mode: mode as u32,
            flags,
            controller_id: self.id,
            ..JointTorque::default()
        }
    }

    fn trace(&self, out: &CycleOutput, seq: u64, flags: u32) -> ControllerTrace {
        let s = self.tracker.good_state();
        ControllerTrace {
            seq,
            stamp_ns: monotonic_ns(),
            state_seq: s.seq,
            state_stamp_ns: s.stamp_ns,
            task_time_ns: (out.t_s * 1e9).round() as u64,
            mode: mode_to_wire(out.mode) as u32,
            axes: self.core.law().axes() as u32,
            flags,
            x: out.x,
            x_d: out.setpoint.x_m,
            f: out.f,
            f_d: out.setpoint.f_n,
            h_out: out.h_out,
            tool_position_m: out.tool_position_m,
            rot_err_rad: out.rot_err_rad,
            ..ControllerTrace::default()
        }
    }

    fn status(&self, mode: ControllerMode) -> ControllerStatus {
        let sup = self.core.supervisor();
        let c = self.core.conditioning();
        let [wake_latency, compute, slack, sample_age] = self.stats.figures();
        let counts = self.tracker.counts();
        ControllerStatus {
            seq: self.status_seq,
            stamp_ns: monotonic_ns(),
            mode: mode as u32,
            controller_id: self.id,
            pid: std::process::id(),
            tick: match self.tick {
                Tick::Timer => 0,
                Tick::State => 1,
                Tick::Locked => 2,
            },
            phase_offset_ns: self.source.phase_offset_ns(),
            task_time_ns: self.tracker.task_cycle() * self.cfg.shell.period_ns,
            task_duration_ns: if self.opts.run_forever {
                u64::MAX
            } else {
                self.task_cycles * self.cfg.shell.period_ns
            },
            cycles: self.cycle,
            deadline_misses: self.stats.misses(),
            max_consecutive_misses: self.stats.max_consecutive(),
            stale_cycles: sup.stale_cycles_total(),
            skipped_states: counts.skipped_states,
            safe_cycles: sup.safe_cycles(),
            safe_entries: sup.safe_entries(),
            safe_reason: sup.last_reason().map_or(0, |r| r as u32),
            flags: self.stats.seen_flags(),
            torque_interventions: c.saturated + c.rate_limited + c.non_finite,
            bus_errors: self.ports.bus_errors(),
            contact_losses: self.core.contact_losses(),
            wake_latency,
            compute,
            slack,
            sample_age,
            ..ControllerStatus::default()
        }
    }

    /// Publishes the final stopped command and status, closes the record, logs the summary.
    pub fn finish(mut self, end: End) -> Result<RunOutcome, RunError> {
        let wall_s = (monotonic_ns() - self.loop_start_ns) as f64 * 1e-9;
        let newest = *self.tracker.newest_state();
        let g = self
            .core
            .law()
            .gravity_torques(&self.tracker.good_state().q_rad);
        let stop_cmd = self.command(&newest, ControllerMode::Stopped, &g, command_flags::FINAL);
        self.ports.publish_torque(&stop_cmd);
        let status = self.status(ControllerMode::Stopped);
        self.ports.publish_status(&status);
        let sup = self.core.supervisor();
        let c = self.core.conditioning();
        let counts = self.tracker.counts();
        let [wake_latency, compute, slack, sample_age] = self.stats.figures();
        let summary = LoopSummary {
            cycles: self.cycle,
            deadline_misses: self.stats.misses(),
            max_consecutive_misses: self.stats.max_consecutive(),
            stale_cycles: sup.stale_cycles_total(),
            skipped_states: counts.skipped_states,
            skipped_releases: counts.skipped_releases,
            safe_entries: sup.safe_entries(),
            safe_cycles: sup.safe_cycles(),
            saturated: c.saturated,
            rate_limited: c.rate_limited,
            non_finite_torques: c.non_finite,
            near_singular: self.core.near_singular_cycles(),
            reseeds: self.core.reseeds(),
            foreign_samples: counts.foreign_samples,
            plant_restarts: counts.plant_restarts,
            bus_errors: self.ports.bus_errors(),
            repeated_cycles: counts.repeated_cycles,
            lead_cycles: counts.lead_cycles,
            pull_clamps: self.core.pull_clamps(),
            contact_losses: self.core.contact_losses(),
            end: end.name().to_string(),
            completed_in_run: end == End::TaskDone
                && self.last_mode == Mode::Run
                && sup.safe_cycles() as f64 <= self.cfg.shell.max_safe_share * self.cycle as f64,
            wake_latency,
            compute,
            slack,
            sample_age,
            wall_s,
            rt_warnings: self.rt.warnings.clone(),
            rt_priority: self.rt.priority,
            lock: self.source.lock_report(),
        };
        if let Some(l) = &summary.lock {
            info!(
                "phase lock: {:?} at the end, locked in {} of {} releases (first after {}), {} lost; plant clock {:+.1} ppm; late states waited for {} (missed {}), |phase error| p99 {} us, wake-up lead {} us",
                l.state,
                l.locked_releases,
                l.releases,
                l.first_lock_after_releases
                    .map_or("never".to_string(), |n| n.to_string()),
                l.losses,
                l.plant_offset_ppm,
                l.late_waited,
                l.late_missed,
                l.abs_error_ns[3] / 1000,
                l.lead_ns / 1000
            );
        }
        self.logger.finish();
        info!(
            "stopped after {} cycles in {wall_s:.2} s: {} deadline misses (longest run {}), {} safe-mode entries, wake-up p99 {} us",
            summary.cycles,
            summary.deadline_misses,
            summary.max_consecutive_misses,
            summary.safe_entries,
            summary.wake_latency.p99_ns / 1000
        );
        if let Some((writer, sink)) = self.record.take() {
            writer.finish(&summary, sink.dropped())?;
            if let Some(path) = &self.opts.record {
                info!("record written to {}", path.display());
            }
        }
        match end {
            End::PlantLost => Err(RunError::PlantLost {
                lost_s: self.cfg.shell.plant_lost_ns as f64 * 1e-9,
                prefix: self.opts.bus.prefix.clone(),
            }),
            End::BoundElsewhere(other) => Err(RunError::BoundElsewhere {
                prefix: self.opts.bus.prefix.clone(),
                other,
            }),
            End::TaskDone | End::Stopped => Ok(RunOutcome {
                summary,
                stopped: end == End::Stopped,
            }),
        }
    }
}

/// The controller's iceoryx2 node, after removing what dead processes of the prefix left.
fn open_bus(opts: &RunOptions) -> Result<Bus, RunError> {
    let bus = Bus::open(
        &format!("tdyn-controller-{}", std::process::id()),
        &opts.bus,
    )?;
    let removed = bus.cleanup_dead_nodes();
    if removed > 0 {
        info!(
            "removed the iceoryx2 resources of {removed} dead process(es) of prefix {}",
            opts.bus.prefix
        );
    }
    Ok(bus)
}

/// Starts the record's writer thread on the file created at start.
fn start_record(
    file: crate::record::RecordFile,
    cfg: &Validated,
    tick: Tick,
    lockstep: bool,
) -> Result<(RecordWriter, RecordSink), RunError> {
    Ok(RecordWriter::start(
        file,
        &RecordHeader {
            scenario: cfg.meta.name.clone(),
            period_s: cfg.core.period_s,
            tick: tick.name().to_string(),
            plant_lockstep: lockstep,
            dof: cfg.shell.dof,
            axes: cfg.axis_names.iter().map(|a| a.to_string()).collect(),
        },
    )?)
}

/// Waits for the plant's first state and force of one seq; `None` when stopped while
/// waiting, and an error that lists the prefixes in use when none came.
fn wait_for_plant(
    ports: &mut Ports,
    cfg: &Validated,
    opts: &RunOptions,
    service: &str,
) -> Result<Option<Found>, RunError> {
    let sh = &cfg.shell;
    match ports.wait_for_plant(sh.wait_for_plant_ns, &opts.stop, service) {
        Ok(f) => Ok(Some(f)),
        Err(NotFound::Stopped) => Ok(None),
        Err(NotFound::NoState) => Err(RunError::NoPlant {
            in_use: tdyn_protocol::bus::describe_prefixes_in_use(&opts.bus, service),
            service: service.to_string(),
            waited_s: sh.wait_for_plant_ns as f64 * 1e-9,
            prefix: opts.bus.prefix.clone(),
            files: format!(
                "iceoryx2 file prefix {}, root {}",
                opts.bus.file_prefix(),
                opts.bus.root
            ),
        }),
        Err(NotFound::NoForce) => Err(RunError::NoForce {
            service: service.to_string(),
        }),
    }
}

/// The tick that runs against the plant found: a lockstep plant waits for each torque, so
/// it releases the cycles; a state tick needs the state's event (warned when missing).
fn tick_for(asked: Tick, found: &Found, service: &str) -> Tick {
    let lockstep = found.lockstep;
    let mut tick = asked;
    if lockstep && tick != Tick::State {
        // The locked tick follows the states anyway: only the free timer is worth a warning.
        let msg = format!(
            "the plant runs in lockstep and waits for each torque; using tick = \"state\" instead of \"{}\"",
            tick.name()
        );
        if tick == Tick::Locked {
            info!("{msg}");
        } else {
            warn!("{msg}");
        }
        tick = Tick::State;
    }
    if !found.state_events && tick == Tick::State {
        warn!(
            "joint_state samples arrive on {service} without its event (the event service of the same name): with tick = \"state\"{} every cycle waits for an event that never comes (up to 100 ms); the plant or bridge must notify the joint_state event after each publish (protocol/PROTOCOL.md, section 4)",
            if lockstep {
                " against a lockstep plant"
            } else {
                ""
            }
        );
    }
    tick
}

/// What releases the cycles of `tick`, starting at `now_ns`.
fn release_source(
    sh: &crate::config::ShellSettings,
    tick: Tick,
    found: &Found,
    now_ns: u64,
) -> ReleaseSource {
    match tick {
        Tick::Timer => ReleaseSource::timer(sh.period_ns, sh.wait),
        Tick::Locked => {
            if !release::stamp_on_our_clock(&found.state, now_ns) {
                warn!(
                    "the plant's state stamps are not on this host's CLOCK_MONOTONIC: tick = \"locked\" cannot measure the phase and runs as a free timer; stamp states with CLOCK_MONOTONIC, or use tick = \"state\""
                );
            }
            ReleaseSource::locked(sh.lock, sh.wait, &found.state, now_ns)
        }
        Tick::State => ReleaseSource::state(
            found.lockstep,
            if found.lockstep {
                sh.lockstep_timeout_ns
            } else {
                sh.period_ns
            },
            sh.period_ns,
            sh.wait,
            found.state,
        ),
    }
}

/// The input tracker, from the plant's first state and force.
fn tracker_for(cfg: &Validated, tick: Tick, found: &Found) -> InputTracker {
    InputTracker::new(
        TrackerConfig {
            // Locked: one release per state, so task time follows the plant's seq, which
            // also keeps it right when a state comes too late for its release.
            clocking: match tick {
                Tick::Timer => Clocking::Timer,
                Tick::State | Tick::Locked => Clocking::State,
            },
            lockstep: found.lockstep,
            period_ns: cfg.shell.period_ns,
            stale_cycles: cfg.core.stale_cycles,
            limits: cfg.limits,
        },
        &found.state,
        &found.force,
        // When the first state came, not now: the seq a real-time plant reached by the
        // first cycle is judged against the time that really passed (a slow start-up under
        // load read as an implausible jump and refused the plant).
        found.received_ns,
    )
}

/// The plant must speak our protocol, have our joints, start where the watchdog accepts, and
/// at its start pose the contact loop must be stable.
fn check_found(cfg: &Validated, found: &Found, service: &str, tick: Tick) -> Result<(), RunError> {
    if found.version != PROTOCOL_VERSION {
        return Err(RunError::PeerMismatch {
            service: service.to_string(),
            detail: format!(
                "it speaks protocol v{}, this controller v{PROTOCOL_VERSION}; build both from the same tdyn release",
                found.version
            ),
        });
    }
    let components = found.force.components;
    let needed = if cfg.limits.needs_moment { 6 } else { 3 };
    if !(components == 3 || components == 6) || components < needed {
        return Err(RunError::PeerMismatch {
            service: service.to_string(),
            detail: format!(
                "its force_sensor reports components = {components}; this controller needs {needed} ({}); a bridge sets 3 for a force sensor, 6 for force and moment, and 3 with zeros without a sensor",
                if needed == 6 {
                    "its task has a rotational force axis, so force and moment"
                } else {
                    "the force, in world axes"
                }
            ),
        });
    }
    if found.dof as usize != cfg.shell.dof {
        return Err(RunError::PeerMismatch {
            service: service.to_string(),
            detail: format!(
                "it has {} joints, this controller's model has {}; load the matching model",
                found.dof, cfg.shell.dof
            ),
        });
    }
    let lim = &cfg.limits;
    let s = &found.state;
    for i in 0..lim.dof {
        if s.q_rad[i].abs() > lim.q_rad[i] || !s.q_rad[i].is_finite() {
            return Err(RunError::StartRefused {
                file: cfg.file.clone(),
                key: format!("controller.watchdog.q_limit_rad[{i}]"),
                detail: format!(
                    "the plant starts with joint {} at {} rad, beyond the limit {} rad: the controller would refuse every state; widen the limit or move the plant's start",
                    i + 1,
                    s.q_rad[i],
                    lim.q_rad[i]
                ),
            });
        }
    }
    // A URDF arm's contact loop is checked at the pose the plant starts in.
    cfg.check_stability_at(&found.state.q_rad, found.lockstep, tick)
        .map_err(|e| RunError::StartRefused {
            file: e.file.clone(),
            key: e.key.clone(),
            detail: e.message.clone(),
        })
}

/// The record row of one cycle: what the core computed, the state and force it used, and the
/// `command_flags` of the torque published (the loop's record and a sweep's worker).
pub fn record_row(
    out: &CycleOutput,
    state: &StateSample,
    force: &WrenchSample,
    flags: u32,
) -> RecordRow {
    let [fx, fy, fz] = force.force_n;
    let [mx, my, mz] = force.moment_nm;
    RecordRow {
        wrench_world: [fx, fy, fz, mx, my, mz],
        t_s: out.t_s,
        state_seq: state.seq,
        mode: mode_to_wire(out.mode) as u8,
        flags,
        q_rad: state.q_rad,
        qd_rad_s: state.qd_rad_s,
        x_m: out.x,
        x_d_m: out.setpoint.x_m,
        f_n: out.f,
        f_d_n: out.setpoint.f_n,
        tau_nm: out.tau_nm,
        h_out: out.h_out,
        tool_position_m: out.tool_position_m,
        rot_err_rad: out.rot_err_rad,
    }
}
