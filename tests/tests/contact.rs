//! Contact transitions and a real force sensor (issue 12), through the real `tdyn run` in
//! lockstep: the guarded approach keeps the impact small, the release brings the tip to its
//! target, the new keys off change nothing, tare and tool compensation bring the settled
//! error of a biased, noisy sensor with a tool down to its noise floor, and a force low-pass
//! that destabilizes the contact loop is refused with its poles.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;

use tdyn_tests::{Csv, Sandbox, edit, paper_scenario, run_with_timeout};

fn scenario(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../deploy/scenarios/{name}.toml")),
    )
    .expect("scenario file")
}

fn run(sb: &Sandbox, name: &str, text: &str) -> (PathBuf, Output) {
    let path = sb.write(&format!("{name}.toml"), text);
    let out = sb.dir.join(format!("out-{name}"));
    let mut cmd = sb.command("tdyn");
    cmd.arg("run")
        .arg("--scenario")
        .arg(&path)
        .args(["--plant-clock", "lockstep", "--out"])
        .arg(&out)
        .args(["--prefix", &sb.prefix]);
    let o = run_with_timeout(cmd, Duration::from_secs(180));
    (out, o)
}

fn run_ok(sb: &Sandbox, name: &str, text: &str) -> (PathBuf, String) {
    let (out, o) = run(sb, name, text);
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        o.status.success(),
        "tdyn run {name} failed: {}\n{log}",
        o.status
    );
    (out, log)
}

/// The run's force the environment really feels: `K_E` times the penetration, from the
/// recorded tip and surface heights (the paper's environment has no mass or damping, so
/// this is exact), unlike `f_z_n`, which is what the sensor published.
struct Track {
    t: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    f_true: Vec<f64>,
}

fn track(dir: &Path) -> Track {
    let csv = Csv::read(&dir.join("run.csv"));
    let z = csv.column("z_m");
    let zs = csv.column("z_s_m");
    let f_true = z
        .iter()
        .zip(&zs)
        .map(|(z, zs)| {
            if zs.is_nan() {
                0.0
            } else {
                -1.0e6 * (zs - z).max(0.0)
            }
        })
        .collect();
    Track {
        t: csv.column("t_s"),
        y: csv.column("y_m"),
        z,
        f_true,
    }
}

impl Track {
    fn first_contact_s(&self) -> f64 {
        let i = self.f_true.iter().position(|f| *f < 0.0).expect("contact");
        self.t[i]
    }
    /// Largest |f| within the first second (the impact).
    fn impact_peak_n(&self) -> f64 {
        (0..self.t.len())
            .filter(|&i| self.t[i] < 1.0)
            .map(|i| -self.f_true[i])
            .fold(0.0, f64::max)
    }
    /// RMS of f - f_d on the flat before the slope, from 0.5 s after contact.
    fn settled_rms_before_n(&self, fd: f64) -> f64 {
        let tc = self.first_contact_s();
        let e: Vec<f64> = (0..self.t.len())
            .filter(|&i| self.t[i] >= tc + 0.5 && self.y[i] < 2.25)
            .map(|i| self.f_true[i] - fd)
            .collect();
        assert!(e.len() > 500, "a settled window");
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    }
}

/// With the approach on, the impact stays within 1.2 |f_d| (the paper's law alone: 2.2x),
/// the force is within 1 % of f_d by 0.4 s after first contact and stays there until the
/// slide begins, and after the release the tip ends within 1 mm of z_d (alone: 18 mm short).
/// The lift-off during the force ramp-down is a lost contact: logged and counted.
#[test]
fn gentle_approach_and_release_keep_the_impact_small_and_reach_z_d() {
    let sb = Sandbox::new("contact_gentle");
    let (out, log) = run_ok(&sb, "gentle", &scenario("paper_gentle"));
    let tr = track(&out);
    let peak = tr.impact_peak_n();
    assert!(peak <= 120.0, "impact peak {peak:.1} N > 1.2 |f_d|");
    let tc = tr.first_contact_s();
    let late = (0..tr.t.len())
        .filter(|&i| tr.t[i] >= tc + 0.4 && tr.t[i] < 1.0)
        .map(|i| (tr.f_true[i] + 100.0).abs())
        .fold(0.0, f64::max);
    assert!(
        late < 1.0,
        "force error {late:.2} N from 0.4 s after contact"
    );
    let z_end = *tr.z.last().unwrap();
    assert!(
        (z_end - 0.05).abs() < 1e-3,
        "tip ends at z = {z_end} m, z_d = 0.05 m"
    );
    assert!(log.contains("contact detected"), "{log}");
    assert!(
        log.contains("contact lost while a force was commanded"),
        "{log}"
    );

    // The same task without the supervisor: the paper's impact and its short lift-off.
    let (plain, _) = run_ok(&sb, "plain", &paper_scenario());
    let p = track(&plain);
    assert!(
        p.impact_peak_n() > 200.0,
        "paper impact {}",
        p.impact_peak_n()
    );
    assert!((p.z.last().unwrap() - 0.05).abs() > 0.01);
}

/// Every new key written out with its off value gives exactly today's paper run.
#[test]
fn new_keys_off_leave_the_paper_run_byte_identical() {
    let sb = Sandbox::new("contact_off");
    let base = paper_scenario();
    let mut off = edit(
        &base,
        "seed = 1\n",
        "seed = 1\nsensor_bias_n = [0.0, 0.0]\nbias_drift_n_per_s = [0.0, 0.0]\n\
         noise_density_n_per_sqrt_hz = [0.0, 0.0]\nbandwidth_hz = 0.0\ntool_mass_kg = 0.0\n",
    );
    off = edit(
        &off,
        "[controller.watchdog]",
        "[controller.force_sensor]\ntare_s = 0.0\ntool_mass_kg = 0.0\nlowpass_hz = 0.0\n\n\
         [controller.watchdog]",
    );
    let (a, _) = run_ok(&sb, "base", &base);
    let (b, _) = run_ok(&sb, "off", &off);
    let ca = std::fs::read(a.join("run.csv")).unwrap();
    let cb = std::fs::read(b.join("run.csv")).unwrap();
    assert!(ca.len() > 100_000);
    assert!(ca == cb, "run.csv differs with the new keys off");
}

/// A real sensor (bias in its frame, drift, 0.22 N rms noise, 500 Hz bandwidth) with a 1 kg
/// tool: tare and tool compensation bring the settled force error down to what the noise
/// alone leaves (the ideal sensor plus the same noise); without them the bias and the
/// tool's weight stay in the force. The seeded noise keeps lockstep deterministic.
#[test]
fn tare_and_tool_compensation_reach_the_noise_floor() {
    let sb = Sandbox::new("contact_sensor");
    let real = scenario("paper_sensor");
    let table_start = real.find("[controller.force_sensor]").unwrap();
    let table_end = real.find("[controller.watchdog]").unwrap();
    let tared = format!(
        "{}[controller.force_sensor]\ntare_s = 0.2\ntool_mass_kg = 1.0\n\n{}",
        &real[..table_start],
        &real[table_end..]
    );
    let raw = format!("{}{}", &real[..table_start], &real[table_end..]);
    let noise_only = edit(
        &scenario("paper_gentle"),
        "seed = 1\n",
        "seed = 1\nnoise_density_n_per_sqrt_hz = [0.01, 0.01]\n",
    );
    let (t, log) = run_ok(&sb, "tared", &tared);
    assert!(log.contains("force sensor tared"), "{log}");
    let (r, _) = run_ok(&sb, "raw", &raw);
    let (n, _) = run_ok(&sb, "noise", &noise_only);
    let floor = track(&n).settled_rms_before_n(-100.0);
    let with = track(&t).settled_rms_before_n(-100.0);
    let without = track(&r).settled_rms_before_n(-100.0);
    assert!(floor > 0.05, "the noise leaves an error ({floor})");
    assert!(
        with < 1.3 * floor,
        "tared and compensated {with:.3} N rms, noise floor {floor:.3} N rms"
    );
    assert!(
        without > 5.0 * floor,
        "uncorrected {without:.3} N rms, noise floor {floor:.3} N rms"
    );
    // The full scenario (with the low-pass too) stays near the floor and ends at z_d.
    let (all, _) = run_ok(&sb, "all", &real);
    let tr = track(&all);
    assert!(tr.settled_rms_before_n(-100.0) < 2.0 * floor);
    assert!((tr.z.last().unwrap() - 0.05).abs() < 1e-3);
    assert!(tr.impact_peak_n() <= 120.0, "{}", tr.impact_peak_n());
    // The noise is seeded: the same lockstep run twice is the same, byte for byte.
    let (again, _) = run_ok(&sb, "all_again", &real);
    assert!(
        std::fs::read(all.join("run.csv")).unwrap()
            == std::fs::read(again.join("run.csv")).unwrap(),
        "two lockstep runs of the real sensor differ"
    );
}

/// A force low-pass is part of the loop: on a stiffer surface (4e6 N/m) with a 1-cycle
/// delay (the default real-time timing), a 50 Hz low-pass makes the sampled contact loop
/// unstable, and the start is refused with the poles outside the unit circle; without it
/// the same loop starts. `tdyn analyze` names the low-pass it included.
#[test]
fn a_destabilizing_force_lowpass_is_refused_with_its_poles() {
    let sb = Sandbox::new("contact_filter");
    let mut stiff = scenario("paper_sensor");
    stiff = edit(
        &stiff,
        "stiffness_n_per_m = 1.0e6   # K_E",
        "stiffness_n_per_m = 4.0e6   # K_E",
    );
    stiff = edit(
        &stiff,
        "[controller.expected_environment]  # what H was designed for; checked at start-up\nstiffness_n_per_m = 1.0e6",
        "[controller.expected_environment]\nstiffness_n_per_m = 4.0e6",
    );
    let path = sb.write("stiff.toml", &stiff);
    let mut cmd = sb.command("tdyn");
    cmd.arg("run")
        .arg("--scenario")
        .arg(&path)
        .arg("--out")
        .arg(sb.dir.join("out-stiff"))
        .args(["--prefix", &sb.prefix]);
    let o = run_with_timeout(cmd, Duration::from_secs(60));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "an unstable loop started");
    assert!(err.contains("controller.axes.z"), "{err}");
    assert!(err.contains("force low-pass included"), "{err}");
    assert!(err.contains("poles outside"), "{err}");

    let unfiltered = edit(&stiff, "lowpass_hz = 50.0", "lowpass_hz = 0.0");
    let path = sb.write("stiff_unfiltered.toml", &unfiltered);
    let mut cmd = sb.command("tdyn");
    cmd.arg("analyze").arg("--scenario").arg(&path);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));

    let path = sb.write("sensor.toml", &scenario("paper_sensor"));
    let mut cmd = sb.command("tdyn");
    cmd.arg("analyze").arg("--scenario").arg(&path);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("force low-pass in the loop: order 2 at 50 Hz"),
        "{text}"
    );
}
