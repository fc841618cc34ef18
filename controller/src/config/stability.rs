//! The start-up stability check: every force axis's contact loop against the environment
//! the compensator was designed for, with the same analysis `tdyn analyze` runs. An unstable
//! configuration is refused with the roots unless `controller.allow_unstable` is set.

use tdyn_analysis::{AxisSpec, ContactLoop, Discretization, Environment};

use super::schema::{AxisConfig, ExpectedEnvironment};

/// The start-up stability check (paper Eq. 10, and the sampled loop at the real rate with
/// the real discretization): the same analysis `tdyn analyze` runs. An axis with `H = 0`
/// has no contact loop to check.
pub fn check_contact_stability(
    name: &str,
    a: &AxisConfig,
    period_s: f64,
    method: Discretization,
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
    let fmt_roots = |roots: &[tdyn_analysis::C64]| {
        roots
            .iter()
            .map(|r| format!("{:.4}{:+.4}j", r.re, r.im))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let roots = lp.continuous_roots().map_err(|err| err.to_string())?;
    let stable_c = lp.is_stable_continuous().map_err(|err| err.to_string())?;
    let poles = lp
        .discrete_poles(period_s, method, 0)
        .map_err(|err| err.to_string())?;
    let stable_d = tdyn_analysis::contact::all_in_unit_disc(&poles);
    if stable_c && stable_d {
        return Ok(());
    }
    let radius = poles.iter().map(|p| p.norm()).fold(0.0, f64::max);
    Err(format!(
        "the contact loop of axis {name} is unstable against the expected environment (K_E = {} N/m, C_E = {} N s/m, M_E = {} kg): continuous roots of G D + E N: [{}]{}; sampled loop at {} s ({:?}): largest |z| = {radius:.4}{}. Redesign H (tdyn design, then check with tdyn analyze), or set controller.allow_unstable = true for a study (never on real drives)",
        env.stiffness_n_per_m,
        env.damping_ns_per_m,
        env.mass_kg,
        fmt_roots(&roots),
        if stable_c {
            " (stable)"
        } else {
            " (a root with Re >= 0)"
        },
        period_s,
        method,
        if stable_d {
            " (stable)"
        } else {
            " (outside the unit circle)"
        },
    ))
}
