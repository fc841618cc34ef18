//! One point of a sweep, run in lockstep inside the worker thread: the same code the two
//! processes of `tdyn run --plant-clock lockstep` run, without the bus between them.
//!
//! The plant side is plant-sim's: the simulator [`Backend`] (`SimBackend` or `ArmBackend`)
//! behind the bridge's [`TorqueKeeper`], with the state and force samples the bridge publishes
//! (seq `k`, stamp `k T`, its flags). The controller side is the controller's: the samples
//! through the shell's wire conversions ([`state_from_wire`], [`force_from_wire`]) into the
//! [`InputTracker`], then the [`ControllerCore`]; its torque goes back as the [`JointTorque`]
//! the shell publishes, screened and applied by the keeper. What the two processes add around
//! this (iceoryx2 ports, the release's wait, timing statistics, the event log) carries no
//! state into the lockstep result, which is why the sweep's `run.csv` of a point is the same
//! file, byte for byte, as `tdyn run`'s (tests/tests/sweep.rs checks it on the paper).

use tdyn_controller::core::CycleInput;
use tdyn_controller::core::safety::SafeReason;
use tdyn_controller::core::tracker::{Arrivals, Clocking, InputTracker, TrackerConfig};
use tdyn_controller::shell::ports::{
    flags_to_wire, force_from_wire, mode_to_wire, state_from_wire,
};
use tdyn_controller::shell::record_row;
use tdyn_controller::{LoopSummary, RunRecord, Tick, Validated};
use tdyn_plant_sim::arm_backend::ArmBackend;
use tdyn_plant_sim::bridge::keeper::{Apply, KeeperConfig, TorqueKeeper};
use tdyn_plant_sim::bridge::{Backend, Reading};
use tdyn_plant_sim::config::{PlantKind, ValidatedPlant};
use tdyn_plant_sim::physics::{ArmSim, Sim};
use tdyn_plant_sim::sim_backend::SimBackend;
use tdyn_protocol::{
    ControllerMode, ForceSensor, JointState, JointTorque, PROTOCOL_VERSION, plant_flags,
    sensor_flags,
};

/// Instance ids of the two sides (fixed: nothing in the result depends on them, and a sweep
/// must repeat).
const PLANT_ID: u64 = 0x5157_0001;
const CONTROLLER_ID: u64 = 0x5157_0002;

/// How a point's run went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Ran the task to its end in run mode.
    Settled,
    /// Left the valid envelope: the plant's state went non-finite, or a state or force beyond
    /// the watchdog's limits sent the controller to safe mode.
    Diverged,
    /// Entered safe mode for another reason.
    SafeMode,
    /// Refused by the controller's start-up check (the loop never ran).
    Refused,
}

impl Verdict {
    /// The word in sweep.csv.
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Settled => "settled",
            Verdict::Diverged => "diverged",
            Verdict::SafeMode => "safe-mode",
            Verdict::Refused => "refused",
        }
    }
}

/// What one point's run produced.
#[derive(Debug, Clone)]
pub struct Ran {
    /// The controller's record (rows and loop counts), as `tdyn run` reads it from record.bin.
    pub record: RunRecord,
    /// The verdict.
    pub verdict: Verdict,
    /// Why it is not settled, in words.
    pub reason: Option<String>,
}

/// The plant's simulator, as plant-sim builds it.
fn backend(plant: &ValidatedPlant) -> Result<Box<dyn Backend>, String> {
    Ok(match &plant.kind {
        PlantKind::Planar(sim) => Box::new(SimBackend::new(
            Sim::new(sim).map_err(|e| e.in_file(&plant.file, "plant").to_string())?,
        )),
        PlantKind::Urdf { arm, sim } => Box::new(ArmBackend::new(
            ArmSim::new((**arm).clone(), sim)
                .map_err(|e| e.in_file(&plant.file, "plant").to_string())?,
        )),
    })
}

/// The samples the bridge publishes for reading `r` as state `k` (lockstep: stamp `k T`).
fn samples(
    k: u64,
    period_ns: u64,
    dof: usize,
    r: &Reading,
    keeper: &TorqueKeeper,
) -> (ForceSensor, JointState) {
    let stamp_ns = k * period_ns;
    let force = ForceSensor {
        seq: k,
        stamp_ns,
        components: r.components,
        force_n: r.force_n,
        moment_nm: r.moment_nm,
        status: sensor_flags::VALID,
        plant_id: PLANT_ID,
        ..ForceSensor::default()
    };
    let state = JointState {
        seq: k,
        stamp_ns,
        dof: dof as u32,
        q_rad: r.q_rad,
        qd_rad_s: r.qd_rad_s,
        tau_applied_nm: *keeper.applied(),
        status: plant_flags::SIMULATED | plant_flags::LOCKSTEP | r.flags | keeper.flags(),
        plant_id: PLANT_ID,
        controller_id: keeper.bound_controller(),
        ..JointState::default()
    };
    (force, state)
}

/// Runs the scenario `ctrl` against `plant` in lockstep to the end of the task. `Err` when the
/// plant cannot be built (a bad configuration); a start the controller refuses is a verdict.
pub fn run(ctrl: &Validated, plant: &ValidatedPlant) -> Result<Ran, String> {
    let mut backend = backend(plant)?;
    let dof = backend.dof();
    let period_ns = ctrl.shell.period_ns;
    let mut keeper = TorqueKeeper::new(KeeperConfig {
        dof,
        hold_cycles: plant.raw.bridge.hold_cycles,
        safe_damping: plant.safe_damping,
        tau_max_nm: plant.tau_max_nm,
        tau_step_max_nm: plant.tau_step_max_nm,
    });
    let mut record = RunRecord {
        scenario: ctrl.meta.name.clone(),
        period_s: ctrl.core.period_s,
        tick: Tick::State.name().to_string(),
        plant_lockstep: true,
        dof: ctrl.shell.dof,
        axes: ctrl.axis_names.iter().map(|a| a.to_string()).collect(),
        rows: Vec::new(),
        rows_dropped: 0,
        summary: LoopSummary::default(),
        complete: true,
    };
    let refused = |record: RunRecord, why: String| Ran {
        record,
        verdict: Verdict::Refused,
        reason: Some(why),
    };
    let mut k = 0u64;
    let mut reading = backend.read();
    let (mut force_w, mut state_w) = samples(k, period_ns, dof, &reading, &keeper);
    let first_state = state_from_wire(&state_w);
    let first_force = force_from_wire(&force_w);
    // The controller's start checks (the shell's check_found and check_stability_at).
    if dof != ctrl.shell.dof {
        return Ok(refused(
            record,
            format!(
                "the plant has {dof} joints, the controller's model {}",
                ctrl.shell.dof
            ),
        ));
    }
    let lim = &ctrl.limits;
    if let Some(i) = (0..lim.dof).find(|&i| {
        let q = first_state.q_rad[i];
        q.abs() > lim.q_rad[i] || !q.is_finite()
    }) {
        return Ok(refused(
            record,
            format!(
                "controller.watchdog.q_limit_rad[{i}]: the plant starts with joint {} at {} rad, beyond the limit",
                i + 1,
                first_state.q_rad[i]
            ),
        ));
    }
    if let Err(e) = ctrl.check_stability_at(&first_state.q_rad, true, Tick::State) {
        return Ok(refused(record, e.to_string()));
    }
    let mut tracker = InputTracker::new(
        TrackerConfig {
            clocking: Clocking::State,
            lockstep: true,
            period_ns,
            stale_cycles: ctrl.core.stale_cycles,
            limits: ctrl.limits,
        },
        &first_state,
        &first_force,
        0,
    );
    let mut core = ctrl.build_core(&first_state.q_rad);
    let task_cycles = ctrl.task_cycles();
    record.rows.reserve(task_cycles as usize);
    let mut diverged = false;
    let mut cycle = 0u64;
    loop {
        // Controller: the state and force of seq k.
        let state = state_from_wire(&state_w);
        let force = force_from_wire(&force_w);
        let law = core.law();
        let tracked = tracker.update(
            &Arrivals {
                skipped: 0,
                state: Some(&state),
                force: Some(&force),
                timed_out: false,
                now_ns: k * period_ns,
            },
            |w| law.task_force(w),
        );
        let newest = *tracker.newest_state();
        let out = core.cycle(&CycleInput {
            tracked: &tracked,
            state: tracker.good_state(),
            newest: &newest,
            force: tracker.good_force(),
            first: cycle == 0,
        });
        let wire_flags = flags_to_wire(out.flags);
        let cmd = JointTorque {
            seq: cycle,
            stamp_ns: k * period_ns,
            answers_seq: newest.seq,
            answers_stamp_ns: newest.stamp_ns,
            dof: ctrl.shell.dof as u32,
            tau_nm: out.tau_nm,
            mode: mode_to_wire(out.mode) as u32,
            flags: wire_flags,
            controller_id: CONTROLLER_ID,
            version: PROTOCOL_VERSION,
        };
        record.rows.push(record_row(
            &out,
            tracker.good_state(),
            tracker.good_force(),
            wire_flags,
        ));
        cycle += 1;
        // Plant: the torque answering k (or a final one), screened, decided, applied.
        let answer = (keeper.screen(&cmd)
            && (cmd.answers_seq == k
                || ControllerMode::from_wire(cmd.mode) == ControllerMode::Stopped))
            .then_some(cmd);
        let (apply, _) = keeper.decide(answer.as_ref(), &reading.qd_rad_s);
        match apply {
            Apply::Brake => backend.hold(),
            Apply::Torque(tau) => backend.apply(&tau),
        }
        k += 1;
        reading = backend.read();
        diverged |= reading.flags & plant_flags::DIVERGED != 0;
        if tracked.task_cycle + 1 >= task_cycles || answer.is_none() {
            break;
        }
        (force_w, state_w) = samples(k, period_ns, dof, &reading, &keeper);
    }
    let sup = core.supervisor();
    let c = core.conditioning();
    let counts = tracker.counts();
    let in_run = core.supervisor().safe_cycles() == 0 && cycle > 0;
    record.summary = LoopSummary {
        cycles: cycle,
        stale_cycles: sup.stale_cycles_total(),
        skipped_states: counts.skipped_states,
        safe_entries: sup.safe_entries(),
        safe_cycles: sup.safe_cycles(),
        saturated: c.saturated,
        rate_limited: c.rate_limited,
        non_finite_torques: c.non_finite,
        near_singular: core.near_singular_cycles(),
        reseeds: core.reseeds(),
        completed_in_run: in_run,
        ..LoopSummary::default()
    };
    let reason = sup.last_reason();
    let left_envelope = matches!(
        reason,
        Some(
            SafeReason::NonFiniteState
                | SafeReason::NonFiniteForce
                | SafeReason::StateOutOfRange
                | SafeReason::ForceOutOfRange
        )
    );
    let (verdict, why) = if diverged {
        (
            Verdict::Diverged,
            Some("the plant's state went non-finite".to_string()),
        )
    } else if sup.safe_entries() > 0 {
        let r = reason.map_or("unknown", SafeReason::describe).to_string();
        if left_envelope {
            (Verdict::Diverged, Some(r))
        } else {
            (Verdict::SafeMode, Some(r))
        }
    } else {
        (Verdict::Settled, None)
    };
    Ok(Ran {
        record,
        verdict,
        reason: why,
    })
}
