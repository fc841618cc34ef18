//! The analysis's prediction for a point: the sampled-data contact loop of every force axis
//! (tdyn-analysis, the model `tdyn analyze` and the controller's start-up check use), built
//! for the loop the point runs: the plant's true environment (not the controller's expected
//! one), lockstep timing (no timing delay) plus the plant's `torque_delay_cycles` and
//! `sensor_delay_cycles`, and the controller's effective mass at the task's contact pose.

use tdyn_analysis::{AxisSpec, ContactLoop, Environment, SampledLoop};
use tdyn_controller::Validated;
use tdyn_controller::config::PLANAR2_AXES;
use tdyn_controller::config::stability::contact_mass_kg;
use tdyn_plant_sim::config::ValidatedPlant;

/// The prediction of one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Every force axis's sampled loop (and its continuous loop) is stable.
    pub stable: bool,
    /// `1 - ` the largest `|z|` of the sampled loops' poles: above 0 stable, the larger the
    /// safer.
    pub margin: f64,
    /// The stiffest stable environment of the sampled loop with everything else of the point
    /// as it is [N/m] (`None`: stable as far as the search looked; 0: never stable).
    pub ke_bound_n_per_m: Option<f64>,
}

/// The prediction for the planar arm against its surface; `None` for other arms (their
/// contact pose comes from the plant's start: not predicted here) or a configuration without
/// a force axis.
pub fn predict(ctrl: &Validated, plant: &ValidatedPlant) -> Result<Option<Prediction>, String> {
    let (Some(model), Some(sim)) = (ctrl.raw.model.planar(), plant.planar()) else {
        return Ok(None);
    };
    let start = ctrl.task.at(0.0);
    let m_eff = contact_mass_kg(model, [start.x_m[0], start.x_m[1]])?;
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
            .with_delays(
                plant.raw.torque_delay_cycles as usize,
                plant.raw.sensor_delay_cycles as usize,
            );
        let continuous = lp.is_stable_continuous().map_err(|e| e.to_string())?;
        let v = lp.sampled_verdict(&sampled).map_err(|e| e.to_string())?;
        let bound = lp
            .max_stable_ke_sampled(&sampled, None)
            .map_err(|e| e.to_string())?;
        let p = Prediction {
            stable: continuous && v.stable,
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
