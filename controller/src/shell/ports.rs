//! The controller's connection to its robot: the iceoryx2 ports, the conversion between the
//! wire payloads and the core's own types, and the wait for the plant's first state and
//! force of one cycle. Receive, publish and wait failures are counted, never ignored: a
//! failure that persists shows as stale input and so becomes a fault.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tdyn_protocol::{
    Bus, BusError, ControllerMode, ControllerStatus, ControllerTrace, ForceSensor, JointState,
    JointTorque, Listener, PROTOCOL_VERSION, Pub, Sub, command_flags, plant_flags, sensor_flags,
};
use tdyn_rt::monotonic_ns;
use tracing::info;

use crate::core::types::{Mode, PlantReport, StateSample, WrenchSample, flags};

/// The ports of one controller.
#[derive(Debug)]
pub struct Ports {
    state_sub: Sub<JointState>,
    force_sub: Sub<ForceSensor>,
    state_ev: Listener,
    torque_pub: Pub<JointTorque>,
    status_pub: Pub<ControllerStatus>,
    trace_pub: Pub<ControllerTrace>,
    bus_errors: u64,
}

/// The plant as the controller first found it: a state and a force of the same cycle.
#[derive(Debug, Clone, Copy)]
pub struct Found {
    /// Its first state.
    pub state: StateSample,
    /// The force reading of the same seq.
    pub force: WrenchSample,
    /// The plant runs in lockstep.
    pub lockstep: bool,
    /// The protocol version it speaks.
    pub version: u32,
    /// Its joints.
    pub dof: u32,
    /// Whether its joint_state came with the joint_state event (needed by `tick = "state"`
    /// and a lockstep plant).
    pub state_events: bool,
    /// CLOCK_MONOTONIC when `state` was taken [ns]: the start-up after the wait (threads,
    /// real-time setup, mlockall) may take a while, during which a real-time plant runs on.
    pub received_ns: u64,
}

/// Why the wait for the plant ended without one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NotFound {
    /// Stopped (ctrl-c) while waiting.
    Stopped,
    /// No state at all within the wait.
    NoState,
    /// States, but never a force reading of the same seq.
    NoForce,
}

impl Ports {
    /// Opens every port of a controller on `bus`.
    pub fn open(bus: &Bus) -> Result<Ports, BusError> {
        Ok(Ports {
            state_sub: bus.subscriber::<JointState>()?,
            force_sub: bus.subscriber::<ForceSensor>()?,
            state_ev: bus.listener::<JointState>()?,
            torque_pub: bus.publisher::<JointTorque>()?,
            status_pub: bus.publisher::<ControllerStatus>()?,
            trace_pub: bus.publisher::<ControllerTrace>()?,
            bus_errors: 0,
        })
    }

    /// Publishes, receives and waits that failed so far.
    pub fn bus_errors(&self) -> u64 {
        self.bus_errors
    }

    /// Waits up to `wait_ns` for a state and a force reading of the same seq from the same
    /// plant (so the first cycle never runs without a force: a late force subscriber must not
    /// change a lockstep run). Logs a line every few seconds while it waits.
    pub fn wait_for_plant(
        &mut self,
        wait_ns: u64,
        stop: &AtomicBool,
        service: &str,
    ) -> Result<Found, NotFound> {
        let t0 = monotonic_ns();
        let mut notice_ns = t0;
        let mut state: Option<JointState> = None;
        let mut received_ns = t0;
        let mut force: Option<ForceSensor> = None;
        let mut events = false;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Err(NotFound::Stopped);
            }
            if let Some(s) = self.take_raw_state() {
                state = Some(s);
                received_ns = monotonic_ns();
            }
            if let Some(f) = self.take_raw_force() {
                force = Some(f);
            }
            if let (Some(s), Some(f)) = (state, force)
                && s.seq == f.seq
                && s.plant_id == f.plant_id
            {
                // The event is raised just after the sample it announces: a plant that raises
                // it has done so within a moment (or did already while we waited).
                events = events || self.wait_state(Duration::from_millis(250));
                return Ok(Found {
                    state: state_from_wire(&s),
                    force: force_from_wire(&f),
                    lockstep: s.status & plant_flags::LOCKSTEP != 0,
                    version: s.version,
                    dof: s.dof,
                    state_events: events,
                    received_ns,
                });
            }
            let now = monotonic_ns();
            if now - t0 > wait_ns {
                return Err(if state.is_some() {
                    NotFound::NoForce
                } else {
                    NotFound::NoState
                });
            }
            if now - notice_ns > 2_000_000_000 {
                info!("still waiting for joint_state and force_sensor on {service} ...");
                notice_ns = now;
            }
            events |= self.wait_state(Duration::from_millis(20));
        }
    }

    fn take_raw_state(&mut self) -> Option<JointState> {
        match self.state_sub.take_latest() {
            Ok(s) => s,
            Err(_) => {
                self.bus_errors += 1;
                None
            }
        }
    }

    fn take_raw_force(&mut self) -> Option<ForceSensor> {
        match self.force_sub.take_latest() {
            Ok(f) => f,
            Err(_) => {
                self.bus_errors += 1;
                None
            }
        }
    }

    /// The newest joint state since the last call, if any.
    pub fn take_state(&mut self) -> Option<StateSample> {
        self.take_raw_state().map(|s| state_from_wire(&s))
    }

    /// The newest force reading since the last call, if any.
    pub fn take_force(&mut self) -> Option<WrenchSample> {
        self.take_raw_force().map(|f| force_from_wire(&f))
    }

    /// Blocks up to `timeout` for the next joint_state event. Returns whether one came.
    pub fn wait_state(&mut self, timeout: Duration) -> bool {
        match self.state_ev.wait(timeout) {
            Ok(got) => got,
            Err(_) => {
                self.bus_errors += 1;
                false
            }
        }
    }

    /// Publishes a torque command. Returns false (and counts) when it failed.
    pub fn publish_torque(&mut self, cmd: &JointTorque) -> bool {
        self.count(self.torque_pub.publish(cmd).is_ok())
    }

    /// Publishes the cycle's trace.
    pub fn publish_trace(&mut self, trace: &ControllerTrace) -> bool {
        self.count(self.trace_pub.publish(trace).is_ok())
    }

    /// Publishes a status sample.
    pub fn publish_status(&mut self, status: &ControllerStatus) -> bool {
        self.count(self.status_pub.publish(status).is_ok())
    }

    fn count(&mut self, ok: bool) -> bool {
        if !ok {
            self.bus_errors += 1;
        }
        ok
    }
}

/// The core's view of a joint state.
pub fn state_from_wire(s: &JointState) -> StateSample {
    StateSample {
        seq: s.seq,
        stamp_ns: s.stamp_ns,
        version_ok: s.version == PROTOCOL_VERSION,
        dof: s.dof as usize,
        q_rad: s.q_rad,
        qd_rad_s: s.qd_rad_s,
        tau_applied_nm: s.tau_applied_nm,
        plant: PlantReport {
            lockstep: s.status & plant_flags::LOCKSTEP != 0,
            holding: s.status & plant_flags::HOLDING_TORQUE != 0,
            safe_torque: s.status & plant_flags::SAFE_TORQUE != 0,
            braked: s.status & plant_flags::BRAKED != 0,
        },
        plant_id: s.plant_id,
        bound_controller: s.controller_id,
    }
}

/// The core's view of a force reading.
pub fn force_from_wire(f: &ForceSensor) -> WrenchSample {
    WrenchSample {
        seq: f.seq,
        stamp_ns: f.stamp_ns,
        version_ok: f.version == PROTOCOL_VERSION,
        components: f.components as usize,
        force_n: f.force_n,
        moment_nm: f.moment_nm,
        valid: f.status & sensor_flags::VALID != 0,
        plant_id: f.plant_id,
    }
}

/// The wire's mode.
pub fn mode_to_wire(m: Mode) -> ControllerMode {
    match m {
        Mode::Run => ControllerMode::Run,
        Mode::Safe => ControllerMode::Safe,
        Mode::Stopped => ControllerMode::Stopped,
    }
}

/// The wire's command flags for the core's.
pub fn flags_to_wire(f: u32) -> u32 {
    [
        (flags::NEAR_SINGULAR, command_flags::NEAR_SINGULAR),
        (flags::SATURATED, command_flags::SATURATED),
        (flags::RATE_LIMITED, command_flags::RATE_LIMITED),
        (flags::FORCE_STALE, command_flags::FORCE_STALE),
        (flags::RESEEDED, command_flags::RESEEDED),
        (flags::REPEATED_STATE, command_flags::REPEATED_STATE),
    ]
    .into_iter()
    .filter(|(core, _)| f & core != 0)
    .fold(0, |acc, (_, wire)| acc | wire)
}
