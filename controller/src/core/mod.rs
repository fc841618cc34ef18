//! The pure controller core: no clocks, IPC, threads or files; nothing here allocates in a
//! cycle or fails. The shell feeds [`ControllerCore::cycle`] what the [`tracker`] judged and
//! gets the command back.
//!
//! - [`types`]: the core's own sample, mode and flag types (the shell converts the wire).
//! - [`tracker`]: sequence numbers, task time, which plant is followed, input faults.
//! - [`safety`]: input validation and the run/safe supervisor.
//! - [`task`]: set-point trajectories from the scenario, and the resume blend.
//! - [`law`]: computed torque with high-order target dynamics (SPEC section 1), behind the
//!   [`law::Law`] trait.
//! - [`conditioning`]: NaN fallback, saturation and rate limit of the torque.

pub mod cartesian;
pub mod conditioning;
pub mod contact;
pub mod law;
pub mod safety;
pub mod sensing;
pub mod task;
pub mod tracker;
pub mod types;

use conditioning::{ConditioningCounters, TorqueConditioner};
use contact::{ContactEvent, ContactSupervisor};
use law::Law;
use safety::{SafeReason, Supervisor};
use sensing::{ForceSensing, SensingEvent};
use task::{Blend, Setpoint, Task};
use tracker::Tracked;
use types::{AxisArray, JointArray, MAX_JOINTS, Mode, StateSample, WrenchSample, flags};

/// How long the set-point takes to rejoin the task after safe mode [s].
pub const RESUME_BLEND_S: f64 = 1.0;

/// The core's fixed settings (validated by the config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreConfig {
    /// Control period [s].
    pub period_s: f64,
    /// Safe-law joint damping [N m s/rad].
    pub safe_damping: JointArray,
    /// Torque saturation [N m].
    pub tau_max_nm: JointArray,
    /// Largest torque change per cycle [N m].
    pub tau_step_max_nm: JointArray,
    /// Cycles without a new state (or force) before safe mode.
    pub stale_cycles: u64,
    /// Good cycles in a row before leaving safe mode.
    pub recover_cycles: u64,
}

/// What a cycle sees: the tracker's judgement and the samples the law may use.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    /// The tracker's judgement of this release.
    pub tracked: &'a Tracked,
    /// The last valid state.
    pub state: &'a StateSample,
    /// The newest state received (the one the torque answers); its plant report says whether
    /// the plant applies our torques.
    pub newest: &'a StateSample,
    /// The last valid force reading.
    pub force: &'a WrenchSample,
    /// The first cycle of this controller.
    pub first: bool,
}

/// What a cycle produced: the command, and what it tracked and saw (for the record, the
/// trace and the status).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutput {
    /// The law that ran.
    pub mode: Mode,
    /// The torque to publish [N m].
    pub tau_nm: JointArray,
    /// [`flags`] of the command.
    pub flags: u32,
    /// Task time [s].
    pub t_s: f64,
    /// Set on the cycle the controller entered safe mode.
    pub entered_safe: Option<SafeReason>,
    /// Set on the cycle it returned to run mode.
    pub resumed: bool,
    /// Set on the first cycle with a near-singular Jacobian.
    pub first_singular: bool,
    /// The set-point tracked (the blended one while rejoining the task).
    pub setpoint: Setpoint,
    /// Task-space position of the tool.
    pub x: AxisArray,
    /// Sensed force per task axis.
    pub f: AxisArray,
    /// Compensator output per task axis.
    pub h_out: AxisArray,
    /// Tool position, world coordinates [m].
    pub tool_position_m: [f64; 3],
    /// Orientation error [rad].
    pub rot_err_rad: [f64; 3],
    /// What the contact supervisor did this cycle (`[task.contact]`).
    pub contact_event: Option<ContactEvent>,
    /// What the force-sensing stage did this cycle (`[controller.force_sensor]`).
    pub sensing_event: Option<SensingEvent>,
}

/// The core: supervisor, task, law and conditioning, run once per cycle.
#[derive(Debug)]
pub struct ControllerCore {
    cfg: CoreConfig,
    dof: usize,
    axes: usize,
    law: Box<dyn Law>,
    task: Task,
    supervisor: Supervisor,
    conditioner: TorqueConditioner,
    blend: Option<Blend>,
    near_singular: u64,
    reseeds: u64,
    contact: Option<ContactSupervisor>,
    /// The task's re-approach after safe mode when it has no `[task.contact]`.
    recovery: Option<ContactSupervisor>,
    /// The recovery supervisor runs (from the first resumption on).
    recovering: bool,
    /// The push side of each task axis (`Task::push_signs`).
    push_sign: AxisArray,
    pull_clamps: u64,
    sensing: Option<ForceSensing>,
}

impl ControllerCore {
    /// A core running `law` on `task`. Built once at start-up (the only allocation is the
    /// law's box).
    pub fn new(cfg: CoreConfig, law: Box<dyn Law>, task: Task) -> ControllerCore {
        let dof = law.dof();
        ControllerCore {
            dof,
            axes: law.axes(),
            conditioner: TorqueConditioner::new(dof, cfg.tau_max_nm, cfg.tau_step_max_nm),
            supervisor: Supervisor::new(cfg.stale_cycles, cfg.recover_cycles),
            cfg,
            law,
            contact: task.contact(),
            recovery: task.recovery(),
            recovering: false,
            push_sign: task.push_signs(),
            pull_clamps: 0,
            task,
            blend: None,
            near_singular: 0,
            reseeds: 0,
            sensing: None,
        }
    }

    /// The core with the force-sensing stage `sensing` (tare, tool compensation, low-pass)
    /// ahead of the law; `None` (the default) passes the published wrench through.
    pub fn with_sensing(mut self, sensing: Option<ForceSensing>) -> ControllerCore {
        self.sensing = sensing;
        self
    }

    /// Times contact was lost while a force was commanded (0 without `[task.contact]`).
    pub fn contact_losses(&self) -> u64 {
        self.contact.or(self.recovery).map_or(0, |c| c.losses())
    }

    /// Cycles whose force set-point would have pulled on a one-sided contact (the blend or
    /// the supervisor asked for a force on the other side of the task's push side) and was
    /// clamped to zero.
    pub fn pull_clamps(&self) -> u64 {
        self.pull_clamps
    }

    /// The law (for the shell's final command: gravity compensation).
    pub fn law(&self) -> &dyn Law {
        self.law.as_ref()
    }

    /// The supervisor (counts for status and summary).
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// Torque interventions so far.
    pub fn conditioning(&self) -> ConditioningCounters {
        self.conditioner.counters()
    }

    /// Cycles with a near-singular Jacobian so far.
    pub fn near_singular_cycles(&self) -> u64 {
        self.near_singular
    }

    /// Times the rate limit restarted from the plant's applied torque.
    pub fn reseeds(&self) -> u64 {
        self.reseeds
    }

    /// One cycle. Pure apart from the core's own state; never allocates.
    pub fn cycle(&mut self, inp: &CycleInput<'_>) -> CycleOutput {
        let tr = inp.tracked;
        let decision =
            self.supervisor
                .update(tr.state_fresh, tr.force_fresh, tr.fault, tr.stale_now);
        let q = &inp.state.q_rad;
        let qd = &inp.state.qd_rad_s;
        let t_s = tr.task_cycle as f64 * self.cfg.period_s;
        let task_sp = self.task.at(t_s);
        let mut g = self.law.gravity_torques(q);
        // A compensated tool's weight leaves the force reading: the torque carries it.
        let tool = self
            .sensing
            .and_then(|s| s.tool_weight_n())
            .and_then(|w| self.law.load_torques(q, &w));
        if let Some(t) = &tool {
            for (gi, load) in g.iter_mut().zip(t).take(self.dof) {
                *gi += load;
            }
        }
        let mut safe_tau = [0.0; MAX_JOINTS];
        for i in 0..self.dof {
            safe_tau[i] = g[i] - self.cfg.safe_damping[i] * qd[i];
        }
        let mut out_flags = 0;
        // Every resumption starts the rate limit from what the plant applies: our first
        // cycle, a return from safe mode, and a plant that is not applying our torques
        // (braked before us, or gone to its safe torque while we were stalled or away).
        let plant = &inp.newest.plant;
        if inp.first || decision.resumed || plant.safe_torque || plant.braked {
            self.conditioner.seed(&inp.newest.tau_applied_nm);
            self.reseeds += 1;
            out_flags |= flags::RESEEDED;
        }
        // The force-sensing stage, when configured, hands the law a corrected wrench.
        let mut sensing_event = None;
        let processed;
        let force = match &mut self.sensing {
            None => inp.force,
            Some(s) => {
                let r = self.law.sensor_rotation(q);
                let engaged = self.contact.is_some_and(|c| c.in_contact());
                let (w, ev) = s.process(inp.force, &r, tr.task_cycle, engaged);
                sensing_event = ev;
                processed = w;
                &processed
            }
        };
        let taring = self.sensing.is_some_and(|s| s.taring());
        let mut out = CycleOutput {
            mode: decision.mode,
            tau_nm: safe_tau,
            flags: 0,
            t_s,
            entered_safe: decision.entered_safe,
            resumed: decision.resumed,
            first_singular: false,
            setpoint: task_sp,
            x: [0.0; types::MAX_AXES],
            f: self.law.task_force(force),
            h_out: [0.0; types::MAX_AXES],
            tool_position_m: [0.0; 3],
            rot_err_rad: [0.0; 3],
            contact_event: None,
            sensing_event,
        };
        let raw_tau = match decision.mode {
            Mode::Run => {
                if decision.resumed {
                    self.law.reset();
                    let x = self.law.task_position(q);
                    self.blend = Some(Blend::start(
                        self.axes,
                        t_s,
                        RESUME_BLEND_S,
                        &task_sp,
                        &x,
                        &out.f,
                    ));
                    // A task with contact goes back into it through its contact supervisor:
                    // a guarded re-approach from where the tool is, then the force ramp from
                    // the force found.
                    if let Some(c) = &mut self.contact {
                        c.restart();
                    } else if let Some(c) = &mut self.recovery {
                        c.restart();
                        self.recovering = true;
                    }
                }
                let blending = self.blend.as_ref().and_then(|b| b.apply(t_s, &task_sp));
                let sp = match blending {
                    Some(sp) => sp,
                    None => {
                        self.blend = None;
                        task_sp
                    }
                };
                let supervisor = match (&mut self.contact, &mut self.recovery) {
                    (Some(c), _) => Some(c),
                    (None, Some(r)) if self.recovering => Some(r),
                    _ => None,
                };
                let mut sp = match supervisor {
                    None => sp,
                    Some(c) => {
                        let x = self.law.task_position(q);
                        // The supervised axis is never blended while a force is commanded on
                        // it: its approach starts from the measured position.
                        let mut sp = sp;
                        let n = c.axis();
                        if blending.is_some() && task_sp.f_n[n] != 0.0 {
                            sp.x_m[n] = task_sp.x_m[n];
                            sp.xd_m_s[n] = task_sp.xd_m_s[n];
                            sp.xdd_m_s2[n] = task_sp.xdd_m_s2[n];
                            sp.f_n[n] = task_sp.f_n[n];
                        }
                        let (sp, ev) = c.apply(t_s, &sp, &x, &out.f, taring);
                        out.contact_event = ev;
                        sp
                    }
                };
                // A one-sided contact can only be pushed on: whatever the blend, the
                // supervisor or the task asks, a force set-point never pulls.
                let mut clamped = false;
                for (f, push) in sp.f_n.iter_mut().zip(&self.push_sign).take(self.axes) {
                    if *f * push < 0.0 {
                        *f = 0.0;
                        clamped = true;
                    }
                }
                if clamped {
                    self.pull_clamps += 1;
                }
                out.setpoint = sp;
                let mut step = self.law.step(q, qd, force, &sp);
                if let Some(t) = &tool {
                    for (tau, load) in step.tau_nm.iter_mut().zip(t).take(self.dof) {
                        *tau += load;
                    }
                }
                if let Some(c) = &mut self.contact {
                    c.observe_h(step.h_out[c.axis()]);
                }
                if step.near_singular {
                    out_flags |= flags::NEAR_SINGULAR;
                    self.near_singular += 1;
                    out.first_singular = self.near_singular == 1;
                }
                out.x = step.x;
                out.h_out = step.h_out;
                out.tool_position_m = step.tool_position_m;
                out.rot_err_rad = step.rot_err_rad;
                step.tau_nm
            }
            Mode::Safe | Mode::Stopped => {
                out.x = self.law.task_position(q);
                out.tool_position_m = self.law.tool_position(q);
                safe_tau
            }
        };
        let (tau, cond_flags) = self.conditioner.condition(raw_tau, safe_tau);
        out_flags |= cond_flags;
        if tr.force_stale {
            out_flags |= flags::FORCE_STALE;
        }
        if tr.repeated {
            out_flags |= flags::REPEATED_STATE;
        }
        out.tau_nm = tau;
        out.flags = out_flags;
        out
    }
}
