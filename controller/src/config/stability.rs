//! The start-up stability check: every force axis's contact loop against the environment the
//! compensator was designed for, with the same analysis `tdyn analyze` runs: the paper's
//! Eq. 10 in continuous time, and the sampled-data loop that runs (the contact oscillator on
//! the arm's effective mass at the task's contact pose, the held force term, the real
//! discretization of `H`, and the delay the configured timing produces). An unstable
//! configuration is refused with the roots unless `controller.allow_unstable` is set.

use tdyn_analysis::{AxisSpec, ContactLoop, Discretization, Environment, ForceFilter, SampledLoop};
use tdyn_model::{Elbow, Manipulator, TwoLinkParams, TwoLinkPlanar};

use super::schema::{AxisConfig, ExpectedEnvironment};

/// What the check assumes about the loop around one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopTiming {
    /// Control period [s].
    pub period_s: f64,
    /// Discretization of `H`.
    pub method: Discretization,
    /// Whole cycles between a state and the torque that answers it reaching the arm: 0 in
    /// lockstep and with `tick = "state"`, 1 with `tick = "timer"` against a free-running
    /// plant (the two clocks' phase), plus the plant's `torque_delay_cycles` study option.
    pub torque_delay_cycles: usize,
    /// A further fraction of a cycle, `[0, 1)` (the plant's `torque_delay_s` study option as
    /// the plant resolves it to the substep).
    pub torque_delay_fraction: f64,
    /// The plant's `sensor_delay_cycles` study option.
    pub sensor_delay_cycles: usize,
    /// The controller's low-pass on the sensed force (`[controller.force_sensor]`): part of
    /// the loop, its lag lowers the stiffest stable environment.
    pub force_filter: ForceFilter,
}

impl LoopTiming {
    /// Why the torque delay is what it is, for messages.
    pub fn describe(&self) -> String {
        format!(
            "sampled at {} s ({:?}) with {} cycle(s) of torque delay and {} of sensor delay{}",
            self.period_s,
            self.method,
            self.torque_delay_cycles as f64 + self.torque_delay_fraction,
            self.sensor_delay_cycles,
            if self.force_filter == ForceFilter::None {
                ""
            } else {
                ", the force low-pass included"
            }
        )
    }
}

/// The cycles of torque delay a timing produces: a lockstep plant, or a controller released
/// by each state, answers state k before the plant's next period (0); a controller on its
/// own timer against a free-running plant may answer the state before, by the clocks' phase
/// (1). A late cycle adds more; this is the nominal delay.
pub fn timing_delay_cycles(plant_lockstep: bool, state_tick: bool) -> usize {
    timing_delay_for(plant_lockstep, state_tick, None)
}

/// The cycles of torque delay a timing produces, with the plant's `torque_timing` (`None`:
/// its default, `arrival`). Lockstep: 0 (the answer to state k acts over period k). Real
/// time: `period` 0 (the idealisation: whatever came within the period acts over all of
/// it); `next_tick` 1 (applied at the plant's next tick); `arrival` the part of the period
/// the answer takes to come, bounded by 1 for a timer tick (its phase to the plant's clock
/// is arbitrary) and nominally 0 for `tick = "state"` (the reaction time, a fraction of the
/// period, is only known from a run: `tdyn run` prints the bound at the measured latency).
pub fn timing_delay_for(
    plant_lockstep: bool,
    state_tick: bool,
    torque_timing: Option<&str>,
) -> usize {
    if plant_lockstep {
        return 0;
    }
    match torque_timing.unwrap_or("arrival") {
        "period" => 0,
        "next_tick" => 1,
        _ => usize::from(!state_tick),
    }
}

/// The pose of the task's scripted path (sampled every 10 ms) where the effective mass along
/// task axis `axis` (0 y, 1 z) is smallest, with that time: `(tip_m, t_s)`.
pub fn lightest_pose_m(
    model: &TwoLinkParams,
    task: &crate::core::task::Task,
    duration_s: f64,
    axis: usize,
) -> Result<([f64; 2], f64), String> {
    let mut best = (f64::INFINITY, [0.0; 2], 0.0);
    let samples = (duration_s / 0.01).ceil().clamp(0.0, 1e6) as usize;
    for i in 0..=samples {
        let t = (i as f64 * 0.01).min(duration_s.max(0.0));
        let x = task.at(t).x_m;
        let m = contact_mass_kg(model, [x[0], x[1]])?[axis.min(1)];
        if m < best.0 {
            best = (m, [x[0], x[1]], t);
        }
    }
    Ok((best.1, best.2))
}

/// The effective mass along each task axis (y, z) of the planar arm over the poses the task
/// visits: the smallest `1 / (J M^-1 J^T)_ii` along the scripted path, sampled every 10 ms
/// from 0 to `duration_s` [kg]. The contact loop is stiffest where the arm is lightest, so
/// that pose bounds the environment, not the start pose.
pub fn path_contact_mass_kg(
    model: &TwoLinkParams,
    task: &crate::core::task::Task,
    duration_s: f64,
) -> Result<[f64; 2], String> {
    let mut worst = [f64::INFINITY; 2];
    let samples = (duration_s / 0.01).ceil().clamp(0.0, 1e6) as usize;
    for i in 0..=samples {
        let t = (i as f64 * 0.01).min(duration_s.max(0.0));
        let x = task.at(t).x_m;
        let m = contact_mass_kg(model, [x[0], x[1]]).map_err(|e| {
            format!(
                "at the task's pose ({:.4}, {:.4}) m, t = {t:.2} s: {e}",
                x[0], x[1]
            )
        })?;
        for (w, v) in worst.iter_mut().zip(m) {
            *w = w.min(v);
        }
    }
    Ok(worst)
}

/// The effective mass the tip presents along each task axis (y, z) of the planar arm at the
/// tip position `tip_m` (elbow up): `1 / (J M^-1 J^T)_ii` [kg].
pub fn contact_mass_kg(model: &TwoLinkParams, tip_m: [f64; 2]) -> Result<[f64; 2], String> {
    let arm = TwoLinkPlanar::new(*model).map_err(|e| format!("{}: {}", e.key, e.problem))?;
    let q = arm
        .inverse_kinematics(tip_m, Elbow::Up)
        .map_err(|e| e.to_string())?;
    let j = arm.jacobian(&q);
    let m_inv = arm
        .mass_matrix(&q)
        .try_inverse()
        .ok_or("the mass matrix is singular there")?;
    let mobility = j * m_inv * j.transpose();
    let mut m = [0.0; 2];
    for (i, slot) in m.iter_mut().enumerate() {
        let v = mobility[(i, i)];
        if !(v.is_finite() && v > 0.0) {
            return Err(format!(
                "the arm cannot move along task axis {i} there (J M^-1 J^T has {v} on its diagonal): the pose is singular"
            ));
        }
        *slot = 1.0 / v;
    }
    Ok(m)
}

/// Checks one axis (an axis with `H = 0` has no contact loop to check). `m_eff_kg` is the
/// effective mass along the axis at the contact pose.
pub fn check_contact_stability(
    name: &str,
    a: &AxisConfig,
    timing: &LoopTiming,
    m_eff_kg: f64,
    env: &ExpectedEnvironment,
) -> Result<(), String> {
    if a.h_num.iter().all(|v| *v == 0.0) {
        return Ok(());
    }
    let spec = AxisSpec::new(a.kp_per_s2, a.kv_per_s, &a.h_num, &a.h_den);
    let environment = Environment {
        me_kg: env.mass_kg,
        ce_ns_per_m: env.damping_ns_per_m,
        ke_n_per_m: env.stiffness_n_per_m,
    };
    let lp = ContactLoop::new(&spec, &environment).map_err(|err| err.to_string())?;
    let roots = lp.continuous_roots().map_err(|err| err.to_string())?;
    let stable_c = lp.is_stable_continuous().map_err(|err| err.to_string())?;
    let sampled = SampledLoop::new(timing.period_s, timing.method, m_eff_kg)
        .with_delays(timing.torque_delay_cycles, timing.sensor_delay_cycles)
        .with_torque_delay(timing.torque_delay_cycles as f64 + timing.torque_delay_fraction);
    let sampled = SampledLoop {
        force_filter: timing.force_filter,
        ..sampled
    };
    let verdict = lp
        .sampled_verdict(&sampled)
        .map_err(|err| err.to_string())?;
    // Stable here, yet beyond the first bound (a window above an unstable band): refused.
    if stable_c && verdict.stable {
        let first = lp
            .first_stable_ke_sampled(&sampled, None)
            .map_err(|err| err.to_string())?;
        let k = match first.bound {
            tdyn_analysis::StiffnessBound::Max(k) if env.stiffness_n_per_m > k => k,
            tdyn_analysis::StiffnessBound::NeverStable => 0.0,
            _ => return Ok(()),
        };
        return Err(format!(
            "the contact loop of axis {name} is stable at the expected environment (K_E = {} N/m) only in a window above an unstable band: the loop that runs ({}, effective mass {m_eff_kg:.3} kg) is stable from soft contact up to K_E = {k:.4e} N/m, and an impact sweeps the loop through the band. Redesign H (tdyn design, then check with tdyn analyze), or set controller.allow_unstable = true for a study (never on real drives)",
            env.stiffness_n_per_m,
            timing.describe(),
        ));
    }
    let fmt_roots = |roots: &[tdyn_analysis::C64]| {
        roots
            .iter()
            .map(|r| format!("{:.4}{:+.4}j", r.re, r.im))
            .collect::<Vec<_>>()
            .join(", ")
    };
    // The sampled loop's poles outside the unit circle, for the message.
    let outside = if verdict.stable {
        String::new()
    } else {
        let poles = lp.sampled_poles(&sampled).unwrap_or_default();
        let out: Vec<_> = poles.into_iter().filter(|p| p.norm() >= 1.0).collect();
        format!(", poles outside: [{}]", fmt_roots(&out))
    };
    Err(format!(
        "the contact loop of axis {name} is unstable against the expected environment (K_E = {} N/m, C_E = {} N s/m, M_E = {} kg): continuous roots of G D + E N: [{}]{}; the loop that runs ({}, effective mass {m_eff_kg:.3} kg): largest |z| = {:.4}{}{outside}. Redesign H or the force low-pass (tdyn design, then check with tdyn analyze), or set controller.allow_unstable = true for a study (never on real drives)",
        env.stiffness_n_per_m,
        env.damping_ns_per_m,
        env.mass_kg,
        fmt_roots(&roots),
        if stable_c {
            " (stable)"
        } else {
            " (a root with Re >= 0)"
        },
        timing.describe(),
        verdict.spectral_radius,
        if verdict.stable {
            " (stable)"
        } else {
            " (outside the unit circle)"
        },
    ))
}
