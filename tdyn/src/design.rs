//! `tdyn design`: the compensator `H = N / D` by pole placement (paper Sec. 4, Eq. 16) for
//! given gains, environment, tracking mode, orders and contact roots; the check (recomputed
//! roots), a quick look at the sampled loop, and the `[controller.axes.<name>]` TOML snippet
//! the controller config takes as is.
//!
//! The mathematics is `tdyn_analysis::design`; a refusal is the user's to fix (exit code 2).

use std::fmt::Write as _;
use std::sync::atomic::AtomicBool;

use anyhow::Result;
use clap::{Args, ValueEnum};
use serde_json::json;
use tdyn_analysis::{
    AnalysisError, AxisSpec, C64, Design, DesignMode, DesignRequest, Discretization, Environment,
    MAX_DELAY_CYCLES, MAX_FILTER_ORDER, SampledLoop, analyze_axis_sampled, design, parse_roots,
};
use tdyn_controller::config::PLANAR2_AXES;

use crate::BadInput;
use crate::analyze::{num, num_sig, paper_contact_mass_kg, poly_text, roots_text};

/// Tracking mode on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// H gets a pole at s = 0: zero steady-state force error (Fact 3.1b).
    Force,
    /// H gets a zero at s = 0: zero steady-state position error (Fact 3.1a).
    Position,
}

/// Discretization on the command line (for the sampled-loop check).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// Bilinear transform.
    Tustin,
    /// Zero-order hold.
    Zoh,
}

/// Arguments of `tdyn design`.
#[derive(Debug, Args, Clone)]
pub struct DesignArgs {
    /// Position gain Kp of G = s^2 + Kv s + Kp [1/s^2].
    #[arg(long, value_name = "1/s^2", allow_negative_numbers = true)]
    pub kp: f64,
    /// Velocity gain Kv [1/s].
    #[arg(long, value_name = "1/s", allow_negative_numbers = true)]
    pub kv: f64,
    /// Environment stiffness K_E [N/m].
    #[arg(long, value_name = "N/m", allow_negative_numbers = true)]
    pub ke: f64,
    /// Environment damping C_E [N s/m].
    #[arg(
        long,
        value_name = "Ns/m",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub ce: f64,
    /// Environment mass M_E [kg].
    #[arg(
        long,
        value_name = "kg",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub me: f64,
    /// Tracking mode: force (pole of H at 0) or position (zero of H at 0).
    #[arg(long, value_enum)]
    pub mode: ModeArg,
    /// Order k of D (poles of H).
    #[arg(long)]
    pub k: usize,
    /// Order m of N (zeros of H), m <= k; the equations are square for m = 2.
    #[arg(long)]
    pub m: usize,
    /// The k + 2 desired contact roots [rad/s], e.g. "-20,-20,-80+240j,-80-240j".
    #[arg(long, allow_hyphen_values = true)]
    pub roots: String,
    /// Axis name of the TOML snippet.
    #[arg(long, default_value = "z")]
    pub axis: String,
    /// Control period for the sampled-loop check [s].
    #[arg(long, value_name = "s", default_value_t = 0.001)]
    pub period_s: f64,
    /// Discretization for the sampled-loop check.
    #[arg(long, value_enum, default_value_t = MethodArg::Tustin)]
    pub discretization: MethodArg,
    /// Effective mass of the arm at the contact along the axis for the sampled-loop check
    /// [kg], 1e-3 to 1e9 (default: the paper arm's, from the built-in scenario's controller
    /// model at its task start: 6.9 kg along z, 4.42 kg along y).
    #[arg(long, value_name = "kg", allow_negative_numbers = true)]
    pub m_eff: Option<f64>,
    /// Cycles of torque delay for the sampled-loop check (default 1: a timer tick against a
    /// free-running plant, the scenario files' timing; 0 for lockstep or tick = state).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub torque_delay: usize,
    /// Cycles of sensor delay for the sampled-loop check.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub sensor_delay: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `Err` naming `flag` unless `v` is finite and in `[lo, hi]` (`zero_ok`: or exactly 0).
fn check_range(flag: &str, v: f64, lo: f64, hi: f64, zero_ok: bool, what: &str) -> Result<()> {
    if v.is_finite() && ((lo..=hi).contains(&v) || (zero_ok && v == 0.0)) {
        return Ok(());
    }
    Err(BadInput(format!(
        "{flag} {v:?}: out of range: give {what} from {}{lo:e} to {hi:e}",
        if zero_ok { "0 or " } else { "" }
    ))
    .into())
}

/// Refuses extreme or non-finite numbers before any mathematics runs (they used to make
/// the eigenvalue iteration spin): each message names the option.
fn check_numbers(args: &DesignArgs) -> Result<()> {
    check_range(
        "--kp",
        args.kp,
        1e-6,
        1e12,
        false,
        "Kp [1/s^2] (free motion needs Kp > 0)",
    )?;
    check_range(
        "--kv",
        args.kv,
        1e-6,
        1e12,
        false,
        "Kv [1/s] (free motion needs Kv > 0)",
    )?;
    // K_E = 0 passes on to the design, which explains why it cannot work.
    check_range("--ke", args.ke, 1e-6, 1e12, true, "K_E [N/m]")?;
    check_range("--ce", args.ce, 1e-6, 1e9, true, "C_E [N s/m]")?;
    check_range("--me", args.me, 1e-6, 1e6, true, "M_E [kg]")?;
    check_range(
        "--period-s",
        args.period_s,
        1e-6,
        1.0,
        false,
        "a period [s]",
    )?;
    if let Some(m) = args.m_eff {
        check_range("--m-eff", m, 1e-3, 1e9, false, "an effective mass [kg]")?;
    }
    for (flag, d) in [
        ("--torque-delay", args.torque_delay),
        ("--sensor-delay", args.sensor_delay),
    ] {
        if d > MAX_DELAY_CYCLES {
            return Err(BadInput(format!(
                "{flag} {d}: out of range: give 0 to {MAX_DELAY_CYCLES} cycles"
            ))
            .into());
        }
    }
    for (flag, v) in [("--k", args.k), ("--m", args.m)] {
        if v > MAX_FILTER_ORDER {
            return Err(BadInput(format!(
                "{flag} {v}: out of range: the controller realizes H up to order \
                 {MAX_FILTER_ORDER}"
            ))
            .into());
        }
    }
    Ok(())
}

/// Runs `tdyn design`; returns what to print on stdout. `stop` is the ctrl-c flag (the
/// sampled check's stiffness searches check it).
pub fn run(args: &DesignArgs, stop: &AtomicBool) -> Result<String> {
    if !PLANAR2_AXES.contains(&args.axis.as_str()) {
        return Err(BadInput(format!(
            "--axis {}: the planar arm has axes {}",
            args.axis,
            PLANAR2_AXES.join(" and ")
        ))
        .into());
    }
    check_numbers(args)?;
    let roots = parse_roots(&args.roots).map_err(|e| BadInput(format!("--roots: {e}")))?;
    if let Some(r) = roots
        .iter()
        .find(|r| !(r.re.abs() <= 1e9 && r.im.abs() <= 1e9))
    {
        return Err(BadInput(format!(
            "--roots: root {r} is out of range: give roots within 1e9 rad/s of the origin"
        ))
        .into());
    }
    let mode = match args.mode {
        ModeArg::Force => DesignMode::Force,
        ModeArg::Position => DesignMode::Position,
    };
    let env = Environment {
        me_kg: args.me,
        ce_ns_per_m: args.ce,
        ke_n_per_m: args.ke,
    };
    let req = DesignRequest {
        kp: args.kp,
        kv: args.kv,
        env,
        mode,
        k: args.k,
        m: args.m,
        roots,
    };
    let d = design(&req).map_err(|e| BadInput(format!("design refused: {e}")))?;
    let snippet = toml_snippet(args, &req, &d);
    let sampled = sampled_check(args, &req, &d, stop)?;
    if args.json {
        let mut v = serde_json::to_value(&d)?;
        if let Some(o) = v.as_object_mut() {
            o.insert("requested_roots".into(), json!(pairs(&req.roots)));
            o.insert("mode".into(), json!(mode));
            o.insert("k".into(), json!(args.k));
            o.insert("m".into(), json!(args.m));
            o.insert("kp".into(), json!(args.kp));
            o.insert("kv".into(), json!(args.kv));
            o.insert("environment".into(), json!(env));
            o.insert("axis".into(), json!(args.axis));
            o.insert("sampled".into(), sampled.json);
            o.insert("toml".into(), json!(snippet));
        }
        return Ok(serde_json::to_string_pretty(&v)? + "\n");
    }
    Ok(human(args, &req, &d, &sampled.text, &snippet))
}

fn pairs(r: &[C64]) -> Vec<[f64; 2]> {
    r.iter().map(|z| [z.re, z.im]).collect()
}

fn mode_name(m: DesignMode) -> &'static str {
    match m {
        DesignMode::Force => "force",
        DesignMode::Position => "position",
    }
}

/// A float TOML reads back bit for bit: Rust's shortest round-trip form, with `.0` on
/// integers (`{:?}` gives `400.0`, `1e-7`, `0.064`; all valid TOML floats).
fn toml_float(x: f64) -> String {
    format!("{x:?}")
}

fn toml_list(v: &[f64]) -> String {
    format!(
        "[{}]",
        v.iter()
            .map(|x| toml_float(*x))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// Roots as the user typed them (`-80+240j`), each part round-trip exact.
fn roots_arg(r: &[C64]) -> String {
    r.iter()
        .map(|z| {
            if z.im == 0.0 {
                format!("{}", z.re)
            } else {
                format!("{}{:+}j", z.re, z.im)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn toml_snippet(args: &DesignArgs, req: &DesignRequest, d: &Design) -> String {
    let e = req.env;
    format!(
        "# tdyn design: {} tracking, k = {}, m = {}, contact roots {}\n\
         # designed for K_E = {} N/m, C_E = {} N s/m, M_E = {} kg (set [controller.expected_environment] to match)\n\
         [controller.axes.{}]\n\
         kp_per_s2 = {}\n\
         kv_per_s = {}\n\
         h_num = {}\n\
         h_den = {}\n",
        mode_name(req.mode),
        req.k,
        req.m,
        roots_arg(&req.roots),
        e.ke_n_per_m,
        e.ce_ns_per_m,
        e.me_kg,
        args.axis,
        toml_float(req.kp),
        toml_float(req.kv),
        toml_list(&d.num),
        toml_list(&d.den),
    )
}

struct Sampled {
    text: String,
    json: serde_json::Value,
}

/// The designed loop at the real rate, as it runs (the arm's contact mode on `m_eff`, the
/// held `J^T f_s`, the torque delay): the design places continuous roots; sampling with a
/// delay can still destabilize it, so say so here rather than at run time.
fn sampled_check(
    args: &DesignArgs,
    req: &DesignRequest,
    d: &Design,
    stop: &AtomicBool,
) -> Result<Sampled> {
    let method = match args.discretization {
        MethodArg::Tustin => Discretization::Tustin,
        MethodArg::Zoh => Discretization::Zoh,
    };
    let m_eff = match args.m_eff {
        Some(m) => m,
        None => {
            let axis = PLANAR2_AXES
                .iter()
                .position(|a| *a == args.axis)
                .unwrap_or(1);
            paper_contact_mass_kg()?[axis]
        }
    };
    let axis = AxisSpec::new(req.kp, req.kv, &d.num, &d.den);
    let lp = SampledLoop::new(args.period_s, method, m_eff)
        .with_delays(args.torque_delay, args.sensor_delay);
    let r = match analyze_axis_sampled(&axis, &req.env, &lp, &[0, 1, 2], Some(stop)) {
        Ok(r) => r,
        Err(AnalysisError::Cancelled) => {
            return Err(anyhow::anyhow!("tdyn design: {}", AnalysisError::Cancelled));
        }
        Err(e) => {
            return Ok(Sampled {
                text: format!(
                    "sampled at {} Hz ({}): not analysed: {e}",
                    num(1.0 / args.period_s),
                    method_name(method)
                ),
                json: json!({ "error": e.to_string() }),
            });
        }
    };
    let bound = |b: Option<f64>| b.map_or("unbounded".to_string(), |k| format!("{} N/m", num(k)));
    let more = r
        .max_stable_ke_by_extra_delay
        .iter()
        .skip(1)
        .map(|b| {
            format!(
                "+{}: {}",
                b.extra_torque_delay_cycles,
                bound(b.max_stable_ke)
            )
        })
        .collect::<Vec<_>>()
        .join(", ");
    Ok(Sampled {
        text: format!(
            "sampled at {} Hz ({}, m_eff = {} kg, torque delay {}, sensor delay {}): {} \
             (largest |z| = {}); max stable K_E sampled: {} (cycles of torque delay more: {more})",
            num(1.0 / args.period_s),
            method_name(method),
            num(m_eff),
            args.torque_delay,
            args.sensor_delay,
            if r.stable_discrete {
                "stable"
            } else {
                "UNSTABLE: do not run this design at this rate"
            },
            num(r.discrete_spectral_radius),
            bound(r.max_stable_ke_discrete),
        ),
        json: json!({
            "period_s": args.period_s,
            "discretization": method,
            "stable_discrete": r.stable_discrete,
            "discrete_spectral_radius": r.discrete_spectral_radius,
            "max_stable_ke_discrete": r.max_stable_ke_discrete,
            "m_eff_kg": m_eff,
            "torque_delay_cycles": args.torque_delay,
            "sensor_delay_cycles": args.sensor_delay,
            "ke_search_max_n_per_m": r.ke_search_max_n_per_m,
            "max_stable_ke_by_extra_delay": r.max_stable_ke_by_extra_delay,
        }),
    })
}

fn method_name(m: Discretization) -> &'static str {
    match m {
        Discretization::Tustin => "tustin",
        Discretization::Zoh => "zoh",
    }
}

fn human(
    args: &DesignArgs,
    req: &DesignRequest,
    d: &Design,
    sampled: &str,
    snippet: &str,
) -> String {
    let mut o = String::new();
    let e = req.env;
    let _ = writeln!(
        o,
        "tdyn design: pole placement (Eq. 16), {} tracking, k = {}, m = {}",
        mode_name(req.mode),
        req.k,
        req.m
    );
    let _ = writeln!(
        o,
        "  G(s) = s^2 + {} s + {}, E(s) with K_E = {} N/m, C_E = {} N s/m, M_E = {} kg",
        num(req.kv),
        num(req.kp),
        num(e.ke_n_per_m),
        num(e.ce_ns_per_m),
        num(e.me_kg)
    );
    let _ = writeln!(
        o,
        "  H(s) = ({}) / ({})   (exact coefficients in the snippet below)",
        poly_text(&d.num),
        poly_text(&d.den)
    );
    let _ = writeln!(
        o,
        "  check: roots of G D + E N recomputed from H (leading coefficient {})",
        num(d.lead)
    );
    let _ = writeln!(
        o,
        "    {:<24} {:<40} {:>10}",
        "requested", "recomputed", "rel. error"
    );
    for (w, g) in req.roots.iter().zip(&d.roots) {
        let one = |z: &C64| roots_text(&[[z.re, z.im]], |_| String::new());
        let _ = writeln!(
            o,
            "    {:<24} {:<40} {:>10}",
            one(w),
            if g.im == 0.0 {
                num_sig(g.re, 12)
            } else {
                format!(
                    "{}{}{}j",
                    num_sig(g.re, 12),
                    if g.im < 0.0 { "-" } else { "+" },
                    num_sig(g.im.abs(), 12)
                )
            },
            format!("{:.1e}", (g - w).norm() / w.norm())
        );
    }
    let _ = writeln!(
        o,
        "    max relative root error {:.1e} (allowed 1e-6), coefficient residual {:.1e}",
        d.max_root_error, d.coefficient_residual
    );
    let _ = writeln!(o, "  {sampled}");
    let _ = writeln!(o);
    let _ = writeln!(
        o,
        "# paste into the scenario file, replacing its [controller.axes.{}] table:",
        args.axis
    );
    o.push_str(snippet);
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_floats_round_trip() {
        for x in [
            400.0,
            0.064,
            1e-7,
            2.56e-17,
            1e16,
            -0.0,
            25.599999999999998,
            2.5599999999999996,
        ] {
            let text = format!("v = {}", toml_float(x));
            let t: toml::Table = text.parse().unwrap();
            assert_eq!(t["v"].as_float().unwrap().to_bits(), x.to_bits(), "{text}");
        }
    }

    #[test]
    fn roots_arg_reads_back() {
        let r = vec![
            C64::new(-20.0, 0.0),
            C64::new(-80.5, 240.25),
            C64::new(-80.5, -240.25),
        ];
        assert_eq!(parse_roots(&roots_arg(&r)).unwrap(), r);
    }
}
