//! `tdyn-analysis`: the pure mathematics behind tdyn's force compensators (paper Secs. 3-4).
//!
//! What is where:
//! - [`poly`]: real polynomials; roots by companion-matrix eigenvalues (balanced, rescaled),
//!   roots at the origin exact; `[[re, im]]` serde adapter for root lists.
//! - [`tf`]: rational transfer functions: frequency response, DC value, peak gain
//!   (H-infinity norm) with its frequency, cancellation of common roots, [`bode`].
//! - [`filter`]: discretization of `H(s)` (Tustin, exact ZOH) realized as a cascade of
//!   second-order sections, [`SosFilter`], which the controller runs at 1 kHz.
//! - [`contact`]: one axis in contact, [`ContactLoop`]: `G D + E N` (Eq. 10), the sensitivity
//!   functions (Eq. 9), tracking mode (Theorem 3.1, Fact 3.1), continuous and sampled
//!   stability, the stiffest stable environment, the contact step response.
//! - [`sampled`]: the sampled-data loop as it runs, [`SampledLoop`]: the arm's contact mode
//!   (effective mass `m_eff` against `K_E`) sampled exactly between samples, the held
//!   `J^T f_s`, the discrete `H`, torque and sensor delays, a force low-pass; its poles,
//!   verdict and stiffest stable environment. This is the stability verdict to trust; the
//!   rigid-arm model in [`contact`] is its limit `m_eff -> infinity`.
//! - [`design`](mod@design): pole placement (Eq. 16): solve `G D + E N = c Q` for `H`.
//! - [`report`]: [`analyze_axis_sampled`] (and the rigid-arm [`analyze_axis`]), the
//!   [`AxisReport`] behind `tdyn analyze --json`.
//!
//! Nothing here knows about clocks, threads, files or IPC. [`SosFilter::step`] is the only
//! function meant for the real-time path (fixed size, no allocation, no panics); everything
//! else runs at start-up or in the command-line tools and may allocate. No function panics
//! on bad input: errors are enums whose messages say what to change.
#![warn(missing_docs)]

pub mod contact;
pub mod design;
pub mod filter;
pub mod poly;
pub mod report;
pub mod sampled;
pub mod tf;

pub use contact::{
    AnalysisError, AxisSpec, ContactLoop, Environment, Sensitivities, StepInput, StepResponse,
    StiffnessBound, Tracking,
};
pub use design::{Design, DesignError, DesignMode, DesignRequest, design, parse_roots};
pub use filter::{Discretization, FilterError, MAX_FILTER_ORDER, SosFilter, SosSection};
pub use poly::{C64, Poly, PolyError};
pub use report::{
    AxisReport, DelayBound, Report, SampledModel, SensitivityReport, SensitivitySummary,
    analyze_axis, analyze_axis_sampled, analyze_axis_sampled_free, analyze_axis_with_delay,
};
pub use sampled::{
    ForceFilter, MAX_DELAY_CYCLES, SampledBound, SampledLoop, SampledStep, SampledVerdict,
};
pub use tf::{PeakGain, TfError, TransferFunction, bode};
