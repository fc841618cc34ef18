//! The analysis's prediction for a point: the sampled-data contact loop of every force axis
//! (tdyn-analysis, the model `tdyn analyze` and the controller's start-up check use), built
//! for the loop the point runs: the plant's true environment (not the controller's expected
//! one), lockstep timing (no timing delay) plus the plant's `torque_delay_cycles`,
//! `torque_delay_s` (resolved to the substep, as the plant applies it) and
//! `sensor_delay_cycles`, and the controller's effective mass at the lightest pose the task
//! visits. Stable means stable from soft contact up to the point's stiffness: a window of
//! stability above an unstable band is no operating point (an impact sweeps through it).

use tdyn_analysis::{AxisSpec, ContactLoop, Environment, SampledLoop, StiffnessBound};
use tdyn_controller::Validated;
use tdyn_controller::config::PLANAR2_AXES;
use tdyn_controller::config::stability::path_contact_mass_kg;
use tdyn_plant_sim::config::{Clock, TorqueTiming, ValidatedPlant};
use tdyn_plant_sim::physics::config::substeps_of;

/// The prediction of one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Every force axis's sampled loop (and its continuous loop) is stable.
    pub stable: bool,
    /// `1 - ` the largest `|z|` of the sampled loops' poles: above 0 stable, the larger the
    /// safer.
    pub margin: f64,
    /// The first bound: the stiffest environment up to which the sampled loop is stable from
    /// soft contact on, everything else of the point as it is [N/m] (`None`: stable as far as
    /// the search looked; 0: never stable).
    pub ke_bound_n_per_m: Option<f64>,
}

/// The prediction for the planar arm against its surface; `None` for other arms (their
/// contact pose comes from the plant's start: not predicted here) or a configuration without
/// a force axis.
pub fn predict(ctrl: &Validated, plant: &ValidatedPlant) -> Result<Option<Prediction>, String> {
    let Some(sim) = plant.planar() else {
        return Ok(None);
    };
    predict_at(ctrl, plant, sim.torque_delay_cycles_resolved())
}

/// The torque delay in cycles a run implies: the plant's study options as it resolves them,
/// plus, on a real-time clock, what `torque_timing` makes of the end-to-end latency measured
/// (`arrival`: the latency rounded up to the substep; `next_tick`: one cycle; `period`:
/// none). `None` for a plant other than the planar arm.
pub fn run_delay_cycles(plant: &ValidatedPlant, clock: Clock, end_to_end_ns: u64) -> Option<f64> {
    let sim = plant.planar()?;
    let study = sim.torque_delay_cycles_resolved();
    let timing = match (clock, plant.raw.torque_timing) {
        (Clock::Lockstep, _) | (Clock::Realtime, TorqueTiming::Period) => 0.0,
        (Clock::Realtime, TorqueTiming::NextTick) => 1.0,
        (Clock::Realtime, TorqueTiming::Arrival) => {
            let n = sim.substeps.max(1);
            let steps = substeps_of(end_to_end_ns as f64 * 1e-9, sim.step_s()).min(u64::from(n));
            steps as f64 / f64::from(n)
        }
    };
    Some(study + timing)
}

/// [`predict`] with the torque delay `torque_delay_cycles` (whole or not) instead of the
/// plant's study options.
pub fn predict_at(
    ctrl: &Validated,
    plant: &ValidatedPlant,
    torque_delay_cycles: f64,
) -> Result<Option<Prediction>, String> {
    let (Some(model), Some(sim)) = (ctrl.raw.model.planar(), plant.planar()) else {
        return Ok(None);
    };
    let m_eff = path_contact_mass_kg(model, &ctrl.task, ctrl.meta.duration_s)?;
    let env = Environment {
        me_kg: sim.environment.mass_kg,
        ce_ns_per_m: sim.environment.damping_ns_per_m,
        ke_n_per_m: sim.environment.stiffness_n_per_m,
    };
    let mut out: Option<Prediction> = None;
    for (i, name) in PLANAR2_AXES.iter().enumerate() {
        let a = &ctrl.raw.axes[*name];
        if a.h_num.iter().all(|v| *v == 0.0) {
            continue;
        }
        let spec = AxisSpec::new(a.kp_per_s2, a.kv_per_s, &a.h_num, &a.h_den);
        let lp = ContactLoop::new(&spec, &env).map_err(|e| e.to_string())?;
        let sampled = SampledLoop::new(ctrl.core.period_s, ctrl.raw.discretization, m_eff[i])
            .with_delays(0, sim.sensor_delay_cycles as usize)
            .with_torque_delay(torque_delay_cycles);
        let continuous = lp.is_stable_continuous().map_err(|e| e.to_string())?;
        let v = lp.sampled_verdict(&sampled).map_err(|e| e.to_string())?;
        let bound = lp
            .first_stable_ke_sampled(&sampled, None)
            .map_err(|e| e.to_string())?;
        let below_first = match bound.bound {
            StiffnessBound::Unbounded => true,
            StiffnessBound::Max(k) => env.ke_n_per_m <= k,
            StiffnessBound::NeverStable => false,
        };
        let p = Prediction {
            stable: continuous && v.stable && below_first,
            margin: 1.0 - v.spectral_radius,
            ke_bound_n_per_m: bound.as_option(),
        };
        out = Some(match out {
            None => p,
            Some(o) => Prediction {
                stable: o.stable && p.stable,
                margin: o.margin.min(p.margin),
                ke_bound_n_per_m: match (o.ke_bound_n_per_m, p.ke_bound_n_per_m) {
                    (Some(a), Some(b)) => Some(a.min(b)),
                    (a, b) => a.or(b),
                },
            },
        });
    }
    Ok(out)
}

/// The contact loop at the delay a run implies, for `tdyn run`'s result table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DelayMargin {
    /// The end-to-end latency the delay is taken from: the plant's p99 [us].
    pub end_to_end_p99_us: f64,
    /// When the plant applied each torque (`lockstep` for a lockstep plant).
    pub torque_timing: String,
    /// The torque delay that implies, study options included [cycles].
    pub torque_delay_cycles: f64,
    /// The plant's stiffness [N/m].
    pub ke_n_per_m: f64,
    /// The stiffest environment stable from soft contact up at that delay [N/m] (`None`:
    /// unbounded as far as the search looked).
    pub ke_bound_n_per_m: Option<f64>,
    /// `1 - ` the largest `|z|` at the plant's stiffness.
    pub margin: f64,
    /// Stable at the plant's stiffness, below the first bound.
    pub stable: bool,
}

/// [`DelayMargin`] of a run: `None` for a plant other than the planar arm or without a force
/// axis (or when the analysis cannot model the point, which `tdyn analyze` then names).
pub fn delay_margin(
    ctrl: &Validated,
    plant: &ValidatedPlant,
    clock: Clock,
    end_to_end_p99_ns: u64,
) -> Option<DelayMargin> {
    let delay = run_delay_cycles(plant, clock, end_to_end_p99_ns)?;
    let p = predict_at(ctrl, plant, delay).ok()??;
    Some(DelayMargin {
        end_to_end_p99_us: end_to_end_p99_ns as f64 / 1000.0,
        torque_timing: match clock {
            Clock::Lockstep => "lockstep".into(),
            Clock::Realtime => plant.raw.torque_timing.name().into(),
        },
        torque_delay_cycles: delay,
        ke_n_per_m: plant.planar()?.environment.stiffness_n_per_m,
        ke_bound_n_per_m: p.ke_bound_n_per_m,
        margin: p.margin,
        stable: p.stable,
    })
}

impl DelayMargin {
    /// The lines of the result table.
    pub fn lines(&self) -> String {
        format!(
            "  contact loop at that delay (end to end p99 {:.1} us, torque {}: {:.3} cycles of torque delay): stable up to K_E = {}; at the plant's K_E = {:.3e} N/m {} (margin 1 - |z| = {:.4})\n",
            self.end_to_end_p99_us,
            match self.torque_timing.as_str() {
                "lockstep" => "of a lockstep plant".to_string(),
                t => format!("applied at {t}"),
            },
            self.torque_delay_cycles,
            self.ke_bound_n_per_m
                .map_or("(unbounded)".to_string(), |k| format!("{k:.3e} N/m")),
            self.ke_n_per_m,
            if self.stable { "stable" } else { "UNSTABLE" },
            self.margin
        )
    }
}
