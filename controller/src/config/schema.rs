//! The scenario file's controller tables as serde reads them: `[scenario]`, `[controller]`
//! and `[task]`. Nothing here is checked beyond types; [`super::validate`] turns these into
//! the form the loop uses.

use std::collections::BTreeMap;

use serde::Deserialize;
use tdyn_analysis::Discretization;
use tdyn_model::{TwoLinkParams, UrdfArmConfig};
use tdyn_rt::{LockSettings, RtSettings, WaitMode};

use crate::core::task::TaskConfig;

/// `[scenario]`: what the run is.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ScenarioMeta {
    /// Short name (used for the output folder).
    pub name: String,
    /// One line on what the scenario shows.
    #[serde(default)]
    pub description: String,
    /// Length of the task [s]; the controller stops after it.
    pub duration_s: f64,
}

/// How a control cycle is released.
#[derive(Debug, Clone, Copy, Default, Deserialize, serde::Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Tick {
    /// Own absolute-deadline clock on CLOCK_MONOTONIC, free-running; reads the newest samples.
    Timer,
    /// Each new joint_state releases one cycle (the plant owns the clock).
    State,
    /// Own clock, phase-locked to the plant's states (a bus's distributed clock): it wakes a
    /// learned lead before `lock.margin_us` after the state's expected arrival, and the state
    /// releases the cycle. The default of a timed loop (docs/latency.md).
    #[default]
    Locked,
}

impl Tick {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Tick::Timer => "timer",
            Tick::State => "state",
            Tick::Locked => "locked",
        }
    }
}

impl core::str::FromStr for Tick {
    type Err = String;
    fn from_str(s: &str) -> Result<Tick, String> {
        match s {
            "timer" => Ok(Tick::Timer),
            "state" => Ok(Tick::State),
            "locked" => Ok(Tick::Locked),
            other => Err(format!(
                "unknown tick {other:?}: use \"timer\" (own clock), \"state\" (each joint_state releases a cycle) or \"locked\" (own clock, phase-locked to the states)"
            )),
        }
    }
}

/// `[controller.axes.<name>]`: target dynamics of one task axis,
/// `(s^2 + Kv s + Kp) xc = H(s) fc`, `H = num/den`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    /// `Kp` [1/s^2].
    pub kp_per_s2: f64,
    /// `Kv` [1/s].
    pub kv_per_s: f64,
    /// Numerator of `H`, highest power of s first [m/(s^2 N) scaled]. All zero (`[0.0]`):
    /// `H = 0`, a pure position axis. Required: an omitted or empty numerator would silently
    /// turn force control off.
    pub h_num: Vec<f64>,
    /// Denominator of `H`, highest power first (normalized to monic).
    #[serde(default = "one")]
    pub h_den: Vec<f64>,
}

fn one() -> Vec<f64> {
    vec![1.0]
}

/// `[controller.inverse]`: handling of a near-singular Jacobian.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct InverseConfig {
    /// Smallest singular value of `J` [m/rad] below which the damped inverse is used (the
    /// paper's task stays above 1 m/rad; the stretched elbow is at 0).
    pub sigma_min_m_per_rad: f64,
    /// Largest damping of the damped least-squares inverse, reached at `det J = 0` [m/rad].
    pub dls_lambda_max: f64,
}

impl Default for InverseConfig {
    fn default() -> Self {
        InverseConfig {
            sigma_min_m_per_rad: 0.05,
            dls_lambda_max: 0.05,
        }
    }
}

/// `[controller.watchdog]`: when inputs count as stale or invalid.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogConfig {
    /// Cycles without a new joint_state (or force sample) before safe mode.
    pub stale_cycles: u64,
    /// Consecutive good cycles before leaving safe mode.
    pub recover_cycles: u64,
    /// With a lockstep plant nothing moves while the controller waits, so staleness is
    /// judged on wall time instead: no state for this long means the plant is gone [s].
    pub lockstep_timeout_s: f64,
    /// No joint state at all for this long ends a task run with exit code 4 (the plant is
    /// lost); with `--forever` the controller stays in safe mode and waits for a plant [s].
    pub plant_lost_s: f64,
    /// Largest share of the task's cycles in safe mode for the task to count as completed in
    /// run mode (exit 0); beyond it, or ending in safe mode, the controller exits 5.
    pub max_safe_share: f64,
    /// Largest |q| accepted [rad], per joint.
    pub q_limit_rad: Vec<f64>,
    /// Largest |qd| accepted [rad/s], per joint.
    pub qd_limit_rad_s: Vec<f64>,
    /// Largest |f| accepted [N], per task axis.
    pub f_limit_n: Vec<f64>,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        WatchdogConfig {
            stale_cycles: 5,
            recover_cycles: 50,
            lockstep_timeout_s: 2.0,
            plant_lost_s: 5.0,
            max_safe_share: 0.05,
            q_limit_rad: vec![2.0 * std::f64::consts::PI; 2],
            qd_limit_rad_s: vec![20.0; 2],
            f_limit_n: vec![5000.0; 2],
        }
    }
}

/// `[controller.limits]`: torque conditioning, the last step before publishing.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Saturation |tau| per joint [N m].
    pub tau_max_nm: Vec<f64>,
    /// Rate limit |dtau/dt| per joint [N m/s].
    pub tau_rate_max_nm_per_s: Vec<f64>,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        LimitsConfig {
            tau_max_nm: vec![3000.0; 2],
            tau_rate_max_nm_per_s: vec![2.0e6; 2],
        }
    }
}

/// `[controller.safe]`: the safe law (gravity compensation plus joint damping).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SafeConfig {
    /// Joint damping [N m s/rad], per joint.
    pub damping_nms_per_rad: Vec<f64>,
}

impl Default for SafeConfig {
    fn default() -> Self {
        SafeConfig {
            damping_nms_per_rad: vec![60.0; 2],
        }
    }
}

/// `[controller.expected_environment]`: the environment the compensator was designed for;
/// the start-up stability check uses it.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ExpectedEnvironment {
    /// Stiffness `K_E` [N/m].
    pub stiffness_n_per_m: f64,
    /// Damping `C_E` [N s/m].
    pub damping_ns_per_m: f64,
    /// Mass `M_E` [kg].
    pub mass_kg: f64,
}

impl Default for ExpectedEnvironment {
    fn default() -> Self {
        ExpectedEnvironment {
            stiffness_n_per_m: 1.0e6,
            damping_ns_per_m: 0.0,
            mass_kg: 0.0,
        }
    }
}

/// `[controller]` of the scenario file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Control period [s] (0.001 for 1 kHz).
    pub period_s: f64,
    /// How cycles are released.
    #[serde(default)]
    pub tick: Tick,
    /// How the loop waits for its release: `sleep`, `hybrid` (sleep, then spin the last
    /// `spin_us`) or `spin` (isolated cores only).
    #[serde(default)]
    pub wait: WaitMode,
    /// `wait = "hybrid"`: spin this long before each release [us].
    #[serde(default = "default_spin_us")]
    pub spin_us: f64,
    /// The phase lock of `tick = "locked"`.
    #[serde(default)]
    pub lock: LockSettings,
    /// Discretization of every `H_i` (`tustin` or `zoh`).
    #[serde(default)]
    pub discretization: Discretization,
    /// How long to wait for the first joint_state before giving up [s].
    #[serde(default = "default_wait")]
    pub wait_for_plant_s: f64,
    /// Publish controller_status every this many cycles (100 = 10 Hz at 1 kHz).
    #[serde(default = "default_status_every")]
    pub status_every_cycles: u64,
    /// Run even when the stability check fails (for studies; never on real drives).
    #[serde(default)]
    pub allow_unstable: bool,
    /// The controller's model of the arm (its estimate `M_hat`, `v_hat`).
    pub model: ModelConfig,
    /// Target dynamics per task axis (`y`, `z` for the planar arm; any of `x, y, z, rx, ry,
    /// rz` for an arm from a URDF).
    pub axes: BTreeMap<String, AxisConfig>,
    /// Task frame and orientation reference of a URDF arm's Cartesian task.
    #[serde(default)]
    pub cartesian: CartesianConfig,
    /// Posture task of the null space (URDF arms with more joints than task axes).
    #[serde(default)]
    pub null_space: Option<NullSpaceTable>,
    /// Near-singular Jacobian handling.
    #[serde(default)]
    pub inverse: InverseConfig,
    /// Input watchdog.
    #[serde(default)]
    pub watchdog: WatchdogConfig,
    /// Torque conditioning.
    #[serde(default)]
    pub limits: LimitsConfig,
    /// Safe law.
    #[serde(default)]
    pub safe: SafeConfig,
    /// Environment assumed by the stability check.
    #[serde(default)]
    pub expected_environment: ExpectedEnvironment,
    /// Real-time treatment of the loop thread.
    #[serde(default)]
    pub rt: RtSettings,
    /// `[controller.force_sensor]`: tare, tool gravity compensation and low-pass of the
    /// sensed force (default none: the published force goes to the law as it is).
    #[serde(default)]
    pub force_sensor: Option<crate::core::sensing::ForceSensorConfig>,
}

/// `[controller.model]`: the planar two-link arm's parameters (the paper's arm), or an arm
/// from a URDF file (`urdf = "..."`, `base_link`, `tool_link`, ...).
#[derive(Debug, Clone, PartialEq)]
pub enum ModelConfig {
    /// The planar two-link arm in the y-z plane.
    Planar(TwoLinkParams),
    /// A serial chain from a URDF file; a relative path is taken from the scenario's folder.
    Urdf(UrdfArmConfig),
}

impl<'de> Deserialize<'de> for ModelConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        // The table says which it is: a `urdf` key makes it a URDF arm. Each kind then reads
        // with its own unknown-key check, so a misspelt key is named, not "no variant".
        let v = toml::Value::deserialize(d)?;
        let urdf = v.get("urdf").is_some();
        if urdf {
            UrdfArmConfig::deserialize(v)
                .map(ModelConfig::Urdf)
                .map_err(|e| D::Error::custom(format!("(URDF arm) {}", e.message())))
        } else {
            TwoLinkParams::deserialize(v)
                .map(ModelConfig::Planar)
                .map_err(|e| {
                    D::Error::custom(format!(
                        "(planar arm; give urdf = \"...\" for an arm from a URDF file) {}",
                        e.message()
                    ))
                })
        }
    }
}

impl ModelConfig {
    /// The planar arm's parameters, if it is the planar arm.
    pub fn planar(&self) -> Option<&TwoLinkParams> {
        match self {
            ModelConfig::Planar(p) => Some(p),
            ModelConfig::Urdf(_) => None,
        }
    }
}

/// `[controller.cartesian]`: how a URDF arm's task axes are written.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CartesianConfig {
    /// `world` (default) or `tool`: the tool frame as it was at the task's start.
    pub frame: FrameName,
    /// Reference of the rotation axes' set-points: the tool's orientation at the task's start
    /// (default), or this fixed orientation in the world, roll-pitch-yaw as in URDF [rad].
    #[serde(default, deserialize_with = "tdyn_scenario::exact::option_array")]
    pub orientation_rpy_rad: Option<[f64; 3]>,
}

/// Name of a task frame.
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum FrameName {
    /// The world frame.
    #[default]
    World,
    /// The tool frame at the task's start.
    Tool,
}

/// `[controller.null_space]`: the posture task `u_0 = Kp (q_rest - q) - Kv qd`, one value per
/// joint.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NullSpaceTable {
    /// Stiffness per joint [1/s^2].
    pub kp_per_s2: Vec<f64>,
    /// Damping per joint [1/s].
    pub kv_per_s: Vec<f64>,
    /// Rest posture [rad].
    pub q_rest_rad: Vec<f64>,
}

fn default_wait() -> f64 {
    10.0
}
fn default_status_every() -> u64 {
    100
}
fn default_spin_us() -> f64 {
    100.0
}

/// What the controller reads from a scenario file. The plant's table is read only for the
/// checks that need both sides (same period, start pose within the watchdog limits).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerFile {
    /// `[scenario]`.
    pub scenario: ScenarioMeta,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[task]`.
    pub task: TaskConfig,
    /// `[plant]`: read by the plant; the controller looks only at what it must agree with.
    #[serde(default)]
    pub plant: Option<toml::Value>,
}
