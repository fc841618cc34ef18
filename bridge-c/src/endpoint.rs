//! The bridge endpoint in Rust: what the C ABI wraps. A foreign bridge owns its loop and its
//! clock; each period it publishes one reading ([`Endpoint::publish`]) and then takes the
//! period's decision ([`Endpoint::wait_torque`]). Everything between the two is the Rust
//! bridge runner's own parts: the plant claim, [`PlantPorts`], and the [`TorqueKeeper`] (one
//! bound controller, the plant's own limits, brake until the first command, hold, safe
//! torque). Nothing after [`Endpoint::open`] allocates (iceoryx2's one chunk state per sample
//! aside, see `tests/tests/no_alloc.rs`), locks, logs or formats.

use core::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tdyn_plant_sim::bridge::events::{self, EventLogger};
use tdyn_plant_sim::bridge::keeper::{Apply, KeeperConfig, KeeperCounts, TorqueKeeper};
use tdyn_plant_sim::bridge::ports::PlantPorts;
use tdyn_protocol::{
    Bus, BusConfig, BusError, Claim, ClaimError, ControllerMode, Figures, ForceSensor, JointState,
    JointTorque, MAX_DOF, PlantStatus, Role, plant_flags, sensor_flags,
};
use tdyn_rt::{LatencyHistogram, monotonic_ns};

/// Lockstep: how long to poll for the answer before blocking on the torque event [ns] (the
/// answer usually comes within microseconds; the same value as the Rust runner's).
const LOCKSTEP_SPIN_NS: u64 = 50_000;

/// Plant flags a backend may report in its reading; the endpoint owns the others.
pub const BACKEND_FLAGS: u32 = plant_flags::IN_CONTACT | plant_flags::DIVERGED;

/// Who owns the plant's time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clocking {
    /// The bridge's own periodic clock (a robot's control interface, a real-time simulator):
    /// stamps are CLOCK_MONOTONIC at publish; the newest torque is applied (zero-order hold).
    Realtime,
    /// State k waits for the torque answering k; stamps are `seq * period`.
    Lockstep,
}

/// The endpoint's validated settings.
#[derive(Debug, Clone)]
pub struct EndpointConfig {
    /// Which robot.
    pub bus: BusConfig,
    /// Joints.
    pub dof: usize,
    /// Who owns the time.
    pub clock: Clocking,
    /// Period [ns].
    pub period_ns: u64,
    /// Force sensor components on the wire: 3 (force) or 6 (force and moment).
    pub force_components: u32,
    /// Missed periods with the last torque held before the safe torque.
    pub hold_cycles: u64,
    /// plant_status every this many periods.
    pub status_every_cycles: u64,
    /// Lockstep: re-publish the waiting state this often [ns].
    pub republish_ns: u64,
    /// Safe torque `-damping * qd` [N m s/rad].
    pub safe_damping: [f64; MAX_DOF],
    /// The plant's own torque limit [N m].
    pub tau_max_nm: [f64; MAX_DOF],
    /// The plant's own rate limit [N m/s].
    pub tau_rate_max_nm_per_s: [f64; MAX_DOF],
    /// A simulator (the SIMULATED flag), not real drives.
    pub simulated: bool,
    /// Log the keeper's events (a controller binds, holding, safe, ...) on a helper thread.
    pub log_events: bool,
}

/// A setting the endpoint cannot use: which one, and what it must be.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// The field, as named in the C header (`tau_max_nm[1]`).
    pub field: String,
    /// What is wrong and what to give.
    pub problem: String,
}

impl core::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "tdyn_bridge_config.{}: {}", self.field, self.problem)
    }
}

impl EndpointConfig {
    /// Checks every field; the first problem names the field.
    pub fn validate(&self) -> Result<(), ConfigProblem> {
        let bad = |field: &str, problem: String| {
            Err(ConfigProblem {
                field: field.to_string(),
                problem,
            })
        };
        if self.dof == 0 || self.dof > MAX_DOF {
            return bad(
                "dof",
                format!(
                    "{} joints: give 1 to {MAX_DOF} (TDYN_MAX_DOF, the payloads' capacity)",
                    self.dof
                ),
            );
        }
        if !(self.force_components == 3 || self.force_components == 6) {
            return bad(
                "force_components",
                format!(
                    "{}: give 3 (a force sensor, or none: zeros) or 6 (force and moment)",
                    self.force_components
                ),
            );
        }
        if self.period_ns < 10_000 || self.period_ns > 1_000_000_000 {
            return bad(
                "period_ns",
                format!(
                    "{} ns: give the bridge's period, 10 us to 1 s (1000000 for 1 kHz)",
                    self.period_ns
                ),
            );
        }
        if self.status_every_cycles == 0 {
            return bad(
                "status_every_cycles",
                "0: give how many periods between plant_status samples (100 at 1 kHz is 10 Hz)"
                    .to_string(),
            );
        }
        if self.clock == Clocking::Lockstep && self.republish_ns == 0 {
            return bad(
                "republish_ns",
                "0: a lockstep bridge re-publishes its waiting state so that a controller that starts late finds it; give e.g. 100000000 (100 ms)".to_string(),
            );
        }
        for i in 0..self.dof {
            let t = self.tau_max_nm[i];
            if !(t.is_finite() && t > 0.0) {
                return bad(
                    &format!("tau_max_nm[{i}]"),
                    format!(
                        "{t}: give joint {}'s own torque limit in N m (positive): the bridge applies no more, whatever it is sent",
                        i + 1
                    ),
                );
            }
            let r = self.tau_rate_max_nm_per_s[i];
            if !(r.is_finite() && r > 0.0) {
                return bad(
                    &format!("tau_rate_max_nm_per_s[{i}]"),
                    format!(
                        "{r}: give joint {}'s own torque rate limit in N m/s (positive)",
                        i + 1
                    ),
                );
            }
            let d = self.safe_damping[i];
            if !(d.is_finite() && d >= 0.0) {
                return bad(
                    &format!("safe_damping_nms_per_rad[{i}]"),
                    format!(
                        "{d}: give joint {}'s safe damping in N m s/rad (0 or more; the safe torque is -damping * qd)",
                        i + 1
                    ),
                );
            }
        }
        Ok(())
    }
}

/// One reading of the robot.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reading {
    /// Joint positions [rad].
    pub q_rad: [f64; MAX_DOF],
    /// Joint velocities [rad/s].
    pub qd_rad_s: [f64; MAX_DOF],
    /// Force of the tool on the environment, world axes [N].
    pub force_n: [f64; 3],
    /// Moment about the tool origin, world axes [N m].
    pub moment_nm: [f64; 3],
    /// [`BACKEND_FLAGS`] bits (others are ignored).
    pub plant_flags: u32,
    /// The force reading is not valid.
    pub sensor_invalid: bool,
    /// The force sensor saturated.
    pub sensor_saturated: bool,
}

/// The period's decision: what the robot gets until the next one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Brake (no controller has commanded yet: hold the pose, no torque) or this torque.
    pub apply: Apply,
    /// The plant flags the next state reports (BRAKED, HOLDING_TORQUE, SAFE_TORQUE).
    pub plant_flags: u32,
    /// A fresh command of the bound controller was taken this period.
    pub fresh: bool,
    /// The newest accepted torque answers the state just published.
    pub answered: bool,
    /// Mode of the newest accepted command (`None` before any).
    pub controller_mode: Option<ControllerMode>,
    /// The bound controller (0: none).
    pub controller_id: u64,
    /// `answers_seq` of the newest accepted torque.
    pub answers_seq: u64,
    /// Publish of the state to the arrival of its answer [ns], if it came.
    pub end_to_end_ns: Option<u64>,
}

/// The controller as the bridge sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerInfo {
    /// The bound controller's instance id (0: none yet).
    pub controller_id: u64,
    /// Bound, not released, and its last fresh torque at most `hold_cycles` periods ago.
    pub present: bool,
    /// Mode of its newest accepted command.
    pub mode: Option<ControllerMode>,
    /// Its final command (mode `Stopped`, flag `FINAL`) came: the arm is released.
    pub released: bool,
    /// `command_flags` of its newest accepted command.
    pub flags: u32,
    /// Periods since its last fresh torque.
    pub missed_cycles: u64,
    /// Fresh commands taken.
    pub commands: u64,
}

/// What an endpoint call refused or what failed.
#[derive(Debug)]
pub enum EndpointError {
    /// A setting is unusable.
    Config(ConfigProblem),
    /// Another plant or bridge serves the prefix.
    Claimed(ClaimError),
    /// iceoryx2.
    Bus(BusError),
    /// Calls out of order (what was expected instead).
    Order(&'static str),
}

impl core::fmt::Display for EndpointError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            EndpointError::Config(p) => write!(f, "{p}"),
            EndpointError::Claimed(e) => write!(f, "{e}"),
            EndpointError::Bus(e) => write!(f, "{e}"),
            EndpointError::Order(what) => f.write_str(what),
        }
    }
}

/// How a wait for the period's torque ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Waited {
    /// The decision was taken.
    Decided(Command),
    /// Lockstep: no answer within the timeout; nothing was decided, wait again.
    Timeout,
    /// [`Endpoint::interrupt`] was called; nothing was decided.
    Interrupted,
}

/// The state published and not yet decided on.
#[derive(Debug, Clone, Copy)]
struct Pending {
    seq: u64,
    publish_ns: u64,
    last_pub_ns: u64,
    state: JointState,
    force: ForceSensor,
    qd_rad_s: [f64; MAX_DOF],
    newest: Option<JointTorque>,
    answer_ns: Option<u64>,
}

/// A bridge endpoint: one plant of one robot.
#[derive(Debug)]
pub struct Endpoint {
    cfg: EndpointConfig,
    id: u64,
    base_flags: u32,
    ports: PlantPorts,
    keeper: TorqueKeeper,
    logger: Option<EventLogger>,
    e2e: LatencyHistogram,
    cycle: u64,
    status_seq: u64,
    pending: Option<Pending>,
    last_taken: Option<(u64, u64)>,
    last_mode: Option<ControllerMode>,
    last_flags: u32,
    released: bool,
    missed_run: u64,
    commands: u64,
    interrupt: Arc<AtomicBool>,
    thread: libc::pthread_t,
    // Last: the node outlives its ports, the claim outlives them all.
    _bus: Bus,
    _claim: Claim,
}

impl Endpoint {
    /// Claims the plant role of the robot, opens the ports, starts the event logger.
    pub fn open(cfg: EndpointConfig) -> Result<Endpoint, EndpointError> {
        cfg.validate().map_err(EndpointError::Config)?;
        let claim = Claim::acquire(&cfg.bus, Role::Plant).map_err(EndpointError::Claimed)?;
        let bus = Bus::open(&format!("tdyn-bridge-{}", std::process::id()), &cfg.bus)
            .map_err(EndpointError::Bus)?;
        let removed = bus.cleanup_dead_nodes();
        let ports = PlantPorts::open(&bus).map_err(EndpointError::Bus)?;
        let mut tau_step_max_nm = [0.0; MAX_DOF];
        for (step, rate) in tau_step_max_nm
            .iter_mut()
            .zip(&cfg.tau_rate_max_nm_per_s)
            .take(cfg.dof)
        {
            *step = rate * cfg.period_ns as f64 * 1e-9;
        }
        let keeper = TorqueKeeper::new(KeeperConfig {
            dof: cfg.dof,
            hold_cycles: cfg.hold_cycles,
            safe_damping: cfg.safe_damping,
            tau_max_nm: cfg.tau_max_nm,
            tau_step_max_nm,
        });
        let logger = cfg.log_events.then(|| {
            if removed > 0 {
                tracing::info!(
                    "removed the iceoryx2 resources of {removed} dead process(es) of prefix {}",
                    cfg.bus.prefix
                );
            }
            tracing::info!(
                "bridge endpoint: {} joints on prefix {} ({} clock, period {} us); on the brakes until a controller commands the arm",
                cfg.dof,
                cfg.bus.prefix,
                match cfg.clock {
                    Clocking::Realtime => "realtime",
                    Clocking::Lockstep => "lockstep",
                },
                cfg.period_ns / 1000
            );
            EventLogger::start(cfg.hold_cycles)
        });
        let base_flags = if cfg.simulated {
            plant_flags::SIMULATED
        } else {
            0
        } | if cfg.clock == Clocking::Lockstep {
            plant_flags::LOCKSTEP
        } else {
            0
        };
        Ok(Endpoint {
            id: tdyn_protocol::claim::new_instance_id(),
            base_flags,
            ports,
            keeper,
            logger,
            e2e: LatencyHistogram::new(),
            cycle: 0,
            status_seq: 0,
            pending: None,
            last_taken: None,
            last_mode: None,
            last_flags: 0,
            released: false,
            missed_run: 0,
            commands: 0,
            interrupt: Arc::new(AtomicBool::new(false)),
            // SAFETY: pthread_self has no preconditions.
            thread: unsafe { libc::pthread_self() },
            cfg,
            _bus: bus,
            _claim: claim,
        })
    }

    /// The settings.
    pub fn config(&self) -> &EndpointConfig {
        &self.cfg
    }

    /// This plant's instance id (in every state and force it publishes).
    pub fn plant_id(&self) -> u64 {
        self.id
    }

    /// Whether the caller runs on the thread that opened the endpoint (iceoryx2's ports may
    /// not cross threads).
    pub fn on_own_thread(&self) -> bool {
        // SAFETY: pthread_self and pthread_equal have no preconditions.
        unsafe { libc::pthread_equal(self.thread, libc::pthread_self()) != 0 }
    }

    /// Publishes the period's force then state (seq = periods decided so far) and returns
    /// the seq. A publish that fails is counted and returned as an error; the period goes on
    /// (take its decision as usual).
    pub fn publish(&mut self, r: &Reading) -> Result<u64, EndpointError> {
        if self.pending.is_some() {
            return Err(EndpointError::Order(
                "tdyn_bridge_publish was called twice without taking a decision in between: each period is one publish, then tdyn_bridge_wait_torque (or take_torque) until it returns TDYN_OK",
            ));
        }
        let k = self.cycle;
        let publish_ns = monotonic_ns();
        let stamp_ns = match self.cfg.clock {
            Clocking::Realtime => publish_ns,
            Clocking::Lockstep => k * self.cfg.period_ns,
        };
        let mut sensor = sensor_flags::VALID;
        if r.sensor_invalid {
            sensor &= !sensor_flags::VALID;
        }
        if r.sensor_saturated {
            sensor |= sensor_flags::SATURATED;
        }
        let force = ForceSensor {
            seq: k,
            stamp_ns,
            components: self.cfg.force_components,
            force_n: r.force_n,
            moment_nm: if self.cfg.force_components == 6 {
                r.moment_nm
            } else {
                [0.0; 3]
            },
            status: sensor,
            plant_id: self.id,
            ..ForceSensor::default()
        };
        let mut q_rad = [0.0; MAX_DOF];
        let mut qd_rad_s = [0.0; MAX_DOF];
        q_rad[..self.cfg.dof].copy_from_slice(&r.q_rad[..self.cfg.dof]);
        qd_rad_s[..self.cfg.dof].copy_from_slice(&r.qd_rad_s[..self.cfg.dof]);
        let state = JointState {
            seq: k,
            stamp_ns,
            dof: self.cfg.dof as u32,
            q_rad,
            qd_rad_s,
            tau_applied_nm: *self.keeper.applied(),
            status: self.base_flags | (r.plant_flags & BACKEND_FLAGS) | self.keeper.flags(),
            plant_id: self.id,
            controller_id: self.keeper.bound_controller(),
            ..JointState::default()
        };
        let errors = self.ports.bus_errors();
        self.ports.publish_pair(&force, &state);
        self.pending = Some(Pending {
            seq: k,
            publish_ns,
            last_pub_ns: publish_ns,
            state,
            force,
            qd_rad_s,
            newest: None,
            answer_ns: None,
        });
        if self.ports.bus_errors() != errors {
            return Err(EndpointError::Bus(BusError::Send("joint_state")));
        }
        Ok(k)
    }

    /// Waits up to `timeout` for the torque answering the state just published, then
    /// decides the period (real time: on the newest accepted torque whether it answers or
    /// not, zero-order hold). Lockstep: only the answer (or the controller's final command)
    /// ends the wait; without it within `timeout` nothing is decided ([`Waited::Timeout`]),
    /// and the waiting state is re-published every `republish_ns` meanwhile.
    pub fn wait_torque(&mut self, timeout: Duration) -> Result<Waited, EndpointError> {
        let Some(mut p) = self.pending else {
            return Err(EndpointError::Order(
                "tdyn_bridge_wait_torque (or take_torque) was called before tdyn_bridge_publish: each period is one publish, then one decision",
            ));
        };
        let t0 = monotonic_ns();
        let deadline_ns = t0.saturating_add(timeout.as_nanos().min(u64::MAX as u128) as u64);
        let lockstep = self.cfg.clock == Clocking::Lockstep;
        let outcome = loop {
            let keeper = &mut self.keeper;
            let k = p.seq;
            let mut answer = None;
            self.ports.take_each_torque(|t| {
                if keeper.screen(t) {
                    let stops = ControllerMode::from_wire(t.mode) == ControllerMode::Stopped;
                    if t.answers_seq == k || (lockstep && stops) {
                        answer = Some(*t);
                    }
                    if !lockstep {
                        p.newest = Some(*t);
                    }
                }
            });
            let now = monotonic_ns();
            if let Some(a) = answer {
                if p.answer_ns.is_none() {
                    p.answer_ns = Some(now);
                }
                if lockstep {
                    p.newest = Some(a);
                }
                break None;
            }
            if self.interrupt.swap(false, Ordering::Relaxed) {
                break Some(Waited::Interrupted);
            }
            if now >= deadline_ns {
                break if lockstep {
                    Some(Waited::Timeout)
                } else {
                    None
                };
            }
            if lockstep && now - p.last_pub_ns > self.cfg.republish_ns {
                self.ports.publish_pair(&p.force, &p.state);
                p.last_pub_ns = now;
            }
            if lockstep && now - p.publish_ns < LOCKSTEP_SPIN_NS {
                core::hint::spin_loop();
                continue;
            }
            // ppoll: returns at the torque's event or at the deadline, never jiffies late.
            let left = (deadline_ns - now).min(20_000_000);
            self.ports.wait_torque(Duration::from_nanos(left));
        };
        if let Some(w) = outcome {
            self.pending = Some(p);
            return Ok(w);
        }
        Ok(Waited::Decided(self.decide(p)))
    }

    fn decide(&mut self, p: Pending) -> Command {
        self.pending = None;
        let fresh = p.newest.filter(|t| {
            self.last_taken != Some((t.controller_id, t.seq))
                && self.keeper.accepts(t.controller_id)
        });
        let (apply, ev) = self.keeper.decide(p.newest.as_ref(), &p.qd_rad_s);
        if let Some(logger) = &self.logger {
            events::push_keeper(logger.ring(), &ev, p.seq);
        }
        if let Some(t) = fresh {
            self.last_taken = Some((t.controller_id, t.seq));
            self.last_mode = Some(ControllerMode::from_wire(t.mode));
            self.last_flags = t.flags;
            self.missed_run = 0;
            self.commands += 1;
        } else if self.keeper.bound_controller() != 0 {
            self.missed_run += 1;
        }
        if ev.bound.is_some() {
            self.released = false;
        }
        if ev.stopped {
            self.released = true;
        }
        let end_to_end_ns = p.answer_ns.map(|a| a - p.publish_ns);
        if let Some(e) = end_to_end_ns {
            self.e2e.record(e);
        }
        let before = self.cycle;
        self.cycle += 1;
        if self.cycle / self.cfg.status_every_cycles != before / self.cfg.status_every_cycles {
            let status = self.status();
            self.ports.publish_status(&status);
            self.status_seq += 1;
        }
        Command {
            apply,
            plant_flags: self.base_flags | self.keeper.flags(),
            fresh: fresh.is_some(),
            answered: p.answer_ns.is_some(),
            controller_mode: self.last_mode,
            controller_id: self.keeper.bound_controller(),
            answers_seq: p.newest.map_or(0, |t| t.answers_seq),
            end_to_end_ns,
        }
    }

    /// Makes a wait in progress (or the next one) return [`Waited::Interrupted`]. Only an
    /// atomic store: safe from a signal handler and from another thread.
    pub fn interrupt(&self) {
        self.interrupt.store(true, Ordering::Relaxed);
    }

    /// The flag [`Endpoint::interrupt`] sets, for a caller that must set it without touching
    /// the endpoint (a signal handler while the loop's thread is inside a call).
    pub fn interrupt_flag(&self) -> Arc<AtomicBool> {
        self.interrupt.clone()
    }

    /// The controller as the bridge sees it.
    pub fn controller(&self) -> ControllerInfo {
        let id = self.keeper.bound_controller();
        ControllerInfo {
            controller_id: id,
            present: id != 0 && !self.released && self.missed_run <= self.cfg.hold_cycles,
            mode: self.last_mode,
            released: self.released,
            flags: self.last_flags,
            missed_cycles: self.missed_run,
            commands: self.commands,
        }
    }

    /// The keeper's counts.
    pub fn counts(&self) -> KeeperCounts {
        self.keeper.counts()
    }

    /// Periods decided so far (the next state's seq).
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// Publishes, receives and waits that failed.
    pub fn bus_errors(&self) -> u64 {
        self.ports.bus_errors()
    }

    /// End-to-end figures (publish of state k to the arrival of the torque answering k).
    pub fn end_to_end(&self) -> Figures {
        Figures::from_array(self.e2e.percentiles().as_array())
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
            end_to_end: self.end_to_end(),
            ..PlantStatus::default()
        }
    }

    /// Publishes the last plant_status and stops the logger; dropping the endpoint then
    /// closes the ports and releases the claim.
    pub fn close(mut self) {
        let status = self.status();
        self.ports.publish_status(&status);
        if let Some(logger) = self.logger.take() {
            logger.finish();
        }
    }
}
