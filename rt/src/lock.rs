//! Phase lock of the controller's clock to the plant's states (`tick = "locked"`).
//!
//! A real bus synchronises the master's cycle to the drives (EtherCAT distributed clocks, a
//! drive's sync pulse): the controller keeps its own hard clock, but shifts its phase so that
//! each release comes just after the state arrives. This module is the pure part of that: it
//! sees, per release, the scheduled time of the release and the stamp of the state that came
//! new for it, and returns how much to move the next release. It reads no clock and never
//! allocates, so it is tested against simulated plants (drifting, jittering, stopping).
//!
//! The law is a second-order (proportional plus integral) phase-locked loop, per release:
//!
//! ```text
//! e    = wrap(tick - stamp - margin)            phase error, wrapped into (-P/2, P/2]
//! ec   = clamp(e, -W, W)                        outliers clipped (W = slew / phase_gain)
//! f   -= frequency_gain * ec   (when locked)    the period difference of the two clocks
//! next = tick + P + clamp(f - phase_gain * ec, -slew, +slew)
//! ```
//!
//! - The step bound: consecutive releases are `P - slew` to `P + slew` apart, so a correction
//!   never skips or doubles a release (the default 10 us is 1 % of 1 ms). With the error
//!   clipped at `W` the proportional step alone never exceeds the bound either.
//! - Error dynamics `e' = (1 - Kp) e + g`, `g' = g - Ki e`: stable for `0 < Ki < Kp < 1`,
//!   critically damped at `Ki = Kp^2 / 4` (the default: `Kp = 0.05`, time constant 40
//!   releases). The integral `f` follows a constant frequency offset with no phase error
//!   left; it is bounded by `max_offset_ppm` and runs only while locked, so noise during
//!   acquisition or wild jitter cannot wind it up.
//! - States: `free` (no measurement: the clock runs on at the period it had, `P + f`),
//!   `acquiring` (slewing towards the phase), `locked` (after [`LOCK_AFTER`] consecutive
//!   errors within `W`). A lock is lost when more than half of the recent errors lie outside
//!   `W` (wild jitter, or the plant's phase jumped: the frequency then falls back to its
//!   long-term average, since the integral may have followed the noise for the releases it
//!   took to see the loss), or after [`HOLD_RELEASES`] releases without a state (the plant
//!   stopped: the frequency is kept). The watchdog of the controller judges the inputs
//!   meanwhile exactly as with the other ticks.
//!
//! The stamp is the plant's CLOCK_MONOTONIC publish time of the state (the bridge runner
//! stamps every state so, and iceoryx2 only connects processes of one host). A stamp farther
//! than [`PLAUSIBLE_PERIODS`] periods from the tick is no measurement: another time base, or
//! a state from long ago.

use serde::{Deserialize, Serialize};

use crate::stats::LatencyHistogram;

/// Consecutive errors within the window before the lock counts as locked.
pub const LOCK_AFTER: u32 = 32;

/// Releases without a new state before the lock lets go (the controller's default
/// `stale_cycles`): the clock then runs on at its period.
pub const HOLD_RELEASES: u32 = 5;

/// Share of recent errors outside the window above which a lock counts as lost.
pub const UNLOCK_OUTLIER_SHARE: f64 = 0.5;

/// Memory of the outlier share [releases] (an exponential average).
const OUTLIER_MEMORY: f64 = 32.0;

/// Memory of the long-term frequency estimate [releases]: what a lock lost to wild jitter
/// falls back to, since the integral may have followed the noise for the few dozen releases
/// it took to see the loss.
const HOLDOVER_MEMORY: f64 = 1024.0;

/// Locked releases after which a lock has settled (ten time constants of the default gains):
/// from then on its steps measure the plant's rate.
const SETTLE_RELEASES: u64 = 400;

/// A stamp this many periods or more away from the tick is not a measurement.
pub const PLAUSIBLE_PERIODS: u64 = 4;

/// `[controller.lock]`: the phase lock of `tick = "locked"`, as the scenario gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockSettings {
    /// Release this long after the state's expected arrival [us]. Shorter answers sooner;
    /// the states later than it are waited for (`grace_us`).
    pub margin_us: f64,
    /// Once locked, a state not there at the release is waited for this long past the
    /// release [us] (0: never wait; the cycle then answers the state before).
    pub grace_us: f64,
    /// Largest phase step per release [us].
    pub slew_us: f64,
    /// Share of the phase error corrected per release (proportional gain).
    pub phase_gain: f64,
    /// Share of the phase error added to the frequency estimate per release (integral
    /// gain); below `phase_gain`, `phase_gain^2 / 4` for critical damping.
    pub frequency_gain: f64,
    /// Largest rate difference between the plant's clock and the controller's that the lock
    /// follows [ppm] (a drive's crystal is within 100).
    pub max_offset_ppm: f64,
}

impl Default for LockSettings {
    fn default() -> Self {
        LockSettings {
            margin_us: 30.0,
            grace_us: 200.0,
            slew_us: 10.0,
            phase_gain: 0.05,
            frequency_gain: 0.000625,
            max_offset_ppm: 1000.0,
        }
    }
}

impl LockSettings {
    /// Checks the values against the period and turns them into the form the lock uses.
    /// Messages name the key (`lock.<key>`).
    pub fn validate(&self, period_ns: u64) -> Result<LockConfig, String> {
        let period_us = period_ns as f64 / 1000.0;
        let within = |key: &str, v: f64, lo: f64, hi: f64, unit: &str| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(v)
            } else {
                Err(format!(
                    "lock.{key} must be between {lo} and {hi}{unit}, got {v}"
                ))
            }
        };
        let quarter = period_us / 4.0;
        let margin = within(
            "margin_us",
            self.margin_us,
            0.0,
            quarter,
            " us (a quarter period)",
        )?;
        let grace = within(
            "grace_us",
            self.grace_us,
            0.0,
            period_us / 2.0,
            " us (half a period: the cycle still needs time before its deadline)",
        )?;
        let slew = within(
            "slew_us",
            self.slew_us,
            0.1,
            period_us / 10.0,
            " us (a tenth of the period)",
        )?;
        let kp = within("phase_gain", self.phase_gain, 1e-4, 1.0, "")?;
        let ki = within("frequency_gain", self.frequency_gain, 0.0, 1.0, "")?;
        if ki >= kp {
            return Err(format!(
                "lock.frequency_gain must be below lock.phase_gain ({kp}) for a stable lock, got {ki}; phase_gain^2 / 4 = {} is critically damped",
                kp * kp / 4.0
            ));
        }
        let ppm = within("max_offset_ppm", self.max_offset_ppm, 0.0, 10_000.0, " ppm")?;
        let max_offset_ns = ppm * 1e-6 * period_ns as f64;
        if max_offset_ns >= slew * 1000.0 {
            return Err(format!(
                "lock.max_offset_ppm = {ppm} is {max_offset_ns:.0} ns per period, not below lock.slew_us = {slew} us: the step bound could not follow it; raise slew_us or lower max_offset_ppm"
            ));
        }
        let us = |v: f64| (v * 1000.0).round() as u64;
        Ok(LockConfig {
            period_ns,
            margin_ns: us(margin),
            grace_ns: us(grace),
            slew_ns: us(slew),
            phase_gain: kp,
            frequency_gain: ki,
            max_offset_ns,
        })
    }
}

/// The lock's validated settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockConfig {
    /// The controller's nominal period [ns].
    pub period_ns: u64,
    /// Release this long after the state's stamp [ns].
    pub margin_ns: u64,
    /// Wait this long past the release for a late state, once locked [ns].
    pub grace_ns: u64,
    /// Largest step of a release away from `previous + period` [ns].
    pub slew_ns: u64,
    /// Proportional gain per release.
    pub phase_gain: f64,
    /// Integral gain per release.
    pub frequency_gain: f64,
    /// Largest frequency correction [ns per period].
    pub max_offset_ns: f64,
}

impl LockConfig {
    /// The error window [ns]: errors beyond it are clipped and count as outliers. It is the
    /// error whose proportional step equals the step bound (at most a quarter period).
    pub fn window_ns(&self) -> f64 {
        (self.slew_ns as f64 / self.phase_gain).min(self.period_ns as f64 / 4.0)
    }
}

/// Where the lock stands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LockState {
    /// No measurement: the clock runs on at its period.
    #[default]
    Free,
    /// Moving towards the plant's phase.
    Acquiring,
    /// At the plant's phase.
    Locked,
}

/// What the lock did over a run (in the controller's run record).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LockReport {
    /// State at the end.
    pub state: LockState,
    /// Releases seen.
    pub releases: u64,
    /// Releases with a phase measurement (a new, plausibly stamped state).
    pub measured: u64,
    /// Releases made while locked.
    pub locked_releases: u64,
    /// Releases until the first lock, if it locked.
    pub first_lock_after_releases: Option<u64>,
    /// Locks lost (jitter, a phase jump, states stopping).
    pub losses: u64,
    /// States that were not there at a locked release and were waited for.
    pub late_waited: u64,
    /// Of those, states that did not come within the grace time either.
    pub late_missed: u64,
    /// Longest wait for a late state [ns].
    pub late_wait_max_ns: u64,
    /// Stamps too far from the tick to be a measurement.
    pub implausible_stamps: u64,
    /// The plant's clock rate relative to the controller's at the end [ppm] (+: the plant is
    /// faster).
    pub plant_offset_ppm: f64,
    /// |phase error| while locked [ns]: count, min, p50, p99, p99.9, max.
    pub abs_error_ns: [u64; 6],
    /// Largest step of a release away from `previous + period` [ns] (at most the bound).
    pub max_step_ns: u64,
    /// How long before the lock's release the wait ended at the end, as learned
    /// ([`WakeLead`]) [ns].
    pub lead_ns: u64,
    /// Locked releases whose wait ended before their state came, so that the state's arrival
    /// released the cycle (what the lead is for).
    pub released_by_state: u64,
}

/// The phase lock.
#[derive(Debug, Clone)]
pub struct PhaseLock {
    cfg: LockConfig,
    window_ns: f64,
    state: LockState,
    freq_ns: f64,
    holdover_ns: f64,
    in_window: u32,
    without: u32,
    outlier_share: f64,
    last_error_ns: i64,
    locked_step_sum_ns: i64,
    locked_steps: u64,
    locked_run: u64,
    report: LockReport,
    errors: LatencyHistogram,
}

impl PhaseLock {
    /// A lock with nothing measured yet (allocates its histogram: start-up only).
    pub fn new(cfg: LockConfig) -> PhaseLock {
        PhaseLock {
            window_ns: cfg.window_ns(),
            cfg,
            state: LockState::Free,
            freq_ns: 0.0,
            holdover_ns: 0.0,
            in_window: 0,
            without: 0,
            outlier_share: 0.0,
            last_error_ns: 0,
            locked_step_sum_ns: 0,
            locked_steps: 0,
            locked_run: 0,
            report: LockReport::default(),
            errors: LatencyHistogram::new(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &LockConfig {
        &self.cfg
    }

    /// Where the lock stands.
    pub fn state(&self) -> LockState {
        self.state
    }

    /// Whether late states are waited for now (locked, with a grace time).
    pub fn waits_for_late_states(&self) -> bool {
        self.state == LockState::Locked && self.cfg.grace_ns > 0
    }

    /// The last phase error measured [ns] (+: the release came later than `margin` after the
    /// state).
    pub fn last_error_ns(&self) -> i64 {
        self.last_error_ns
    }

    /// The first release at the plant's phase: the first `stamp + margin + n * period` at or
    /// after `earliest_ns`.
    pub fn first_release_ns(&self, stamp_ns: u64, earliest_ns: u64) -> u64 {
        let p = self.cfg.period_ns;
        let aligned = stamp_ns + self.cfg.margin_ns;
        if aligned >= earliest_ns {
            aligned
        } else {
            aligned + (earliest_ns - aligned).div_ceil(p) * p
        }
    }

    /// The phase error of a release at `tick_ns` against a state stamped `stamp_ns`, wrapped
    /// into (-P/2, P/2]; `None` when the stamp is too far away to mean anything.
    pub fn error_ns(&self, tick_ns: u64, stamp_ns: u64) -> Option<i64> {
        let p = self.cfg.period_ns as i128;
        let dist = tick_ns.abs_diff(stamp_ns);
        if dist >= PLAUSIBLE_PERIODS * self.cfg.period_ns {
            return None;
        }
        let raw = tick_ns as i128 - stamp_ns as i128 - self.cfg.margin_ns as i128;
        let r = raw.rem_euclid(p);
        Some((if r > p / 2 { r - p } else { r }) as i64)
    }

    /// One release, scheduled at `tick_ns`, with the stamp of the state that came new for it
    /// (`None`: none did). Returns the step for the next release: it is due at
    /// `tick + period + step`, and `|step| <= slew`. Never allocates.
    pub fn update(&mut self, tick_ns: u64, stamp_ns: Option<u64>) -> i64 {
        self.report.releases += 1;
        if self.state == LockState::Locked {
            self.report.locked_releases += 1;
        }
        let error = stamp_ns.and_then(|s| {
            let e = self.error_ns(tick_ns, s);
            if e.is_none() {
                self.report.implausible_stamps += 1;
            }
            e
        });
        let step = match error {
            Some(e) => self.measured(e),
            None => {
                self.without += 1;
                if self.without >= HOLD_RELEASES && self.state != LockState::Free {
                    self.lose();
                    self.state = LockState::Free;
                }
                self.freq_ns
            }
        };
        let slew = self.cfg.slew_ns as f64;
        let step = step.clamp(-slew, slew).round() as i64;
        self.report.max_step_ns = self.report.max_step_ns.max(step.unsigned_abs());
        if self.state == LockState::Locked {
            self.locked_run += 1;
            // The first releases of a lock still remove the error of the acquisition.
            if self.locked_run > SETTLE_RELEASES {
                self.locked_step_sum_ns += step;
                self.locked_steps += 1;
            }
        } else {
            self.locked_run = 0;
        }
        step
    }

    fn measured(&mut self, e: i64) -> f64 {
        self.report.measured += 1;
        self.without = 0;
        self.last_error_ns = e;
        let w = self.window_ns;
        let ef = e as f64;
        let inside = ef.abs() < w;
        self.outlier_share += (f64::from(u8::from(!inside)) - self.outlier_share) / OUTLIER_MEMORY;
        self.in_window = if inside { self.in_window + 1 } else { 0 };
        match self.state {
            LockState::Free => self.state = LockState::Acquiring,
            LockState::Acquiring if self.in_window >= LOCK_AFTER => {
                self.state = LockState::Locked;
                self.outlier_share = 0.0;
                self.holdover_ns = self.freq_ns;
                self.report
                    .first_lock_after_releases
                    .get_or_insert(self.report.releases);
            }
            LockState::Locked if self.outlier_share > UNLOCK_OUTLIER_SHARE => {
                self.lose();
                self.state = LockState::Acquiring;
                self.freq_ns = self.holdover_ns;
            }
            _ => {}
        }
        let ec = ef.clamp(-w, w);
        if self.state == LockState::Locked {
            self.errors.record(e.unsigned_abs());
            if inside {
                let m = self.cfg.max_offset_ns;
                self.freq_ns = (self.freq_ns - self.cfg.frequency_gain * ec).clamp(-m, m);
            }
            self.holdover_ns += (self.freq_ns - self.holdover_ns) / HOLDOVER_MEMORY;
        }
        self.freq_ns - self.cfg.phase_gain * ec
    }

    fn lose(&mut self) {
        if self.state == LockState::Locked {
            self.report.losses += 1;
        }
        self.in_window = 0;
    }

    /// Counts a locked release whose wait ended before its state came (the state's arrival
    /// then released the cycle).
    pub fn note_released_by_state(&mut self) {
        self.report.released_by_state += 1;
    }

    /// Counts a late state waited for at a locked release: `waited_ns` long, and whether it
    /// came within the grace time.
    pub fn note_late(&mut self, waited_ns: u64, came: bool) {
        self.report.late_waited += 1;
        if !came {
            self.report.late_missed += 1;
        }
        self.report.late_wait_max_ns = self.report.late_wait_max_ns.max(waited_ns);
    }

    /// The plant's clock rate relative to the controller's [ppm] (+: the plant is faster),
    /// as the lock measured it: the mean step of its settled locked releases (over N of them
    /// the phase error at either end adds only its own jitter / N), or, before a thousand of
    /// those, the long-term average of the integral (which itself moves with the jitter by a
    /// few ns per period).
    pub fn plant_offset_ppm(&self) -> f64 {
        let p = self.cfg.period_ns as f64;
        let f = if self.locked_steps >= 1000 {
            self.locked_step_sum_ns as f64 / self.locked_steps as f64
        } else {
            self.holdover_ns
        };
        // Plant period P + f: the plant's rate over ours is P / (P + f).
        (p / (p + f) - 1.0) * 1e6
    }

    /// What the lock did so far. Allocates nothing, but copies a small struct: call it
    /// outside the loop's timing budget.
    pub fn report(&self) -> LockReport {
        let mut r = self.report.clone();
        r.state = self.state;
        r.plant_offset_ppm = self.plant_offset_ppm();
        r.abs_error_ns = self.errors.percentiles().as_array();
        r
    }
}

/// Quantile of "when the wake would come after the state" that the lead covers: the wait
/// ends before the state in this share of the releases (then the state's own arrival
/// releases the cycle), and after it in the rest (then the cycle starts at once).
pub const LEAD_QUANTILE: f64 = 0.99;

/// Added to the learned quantile [ns]: the state's transport and the reading of the clock.
pub const LEAD_GUARD_NS: u64 = 5_000;

/// Width of one bin of the lead's histogram [ns].
const LEAD_BIN_NS: u64 = 2_000;

/// Bins of the lead's histogram: 0 to 512 us (a lead beyond a quarter period is refused
/// anyway).
const LEAD_BINS: usize = 256;

/// Observations after which the lead's histogram halves (its memory: about twice this many
/// releases, so it follows a host whose latency changes within seconds).
const LEAD_HALF_LIFE: u32 = 512;

/// The learned lead of a locked release: how long before the lock's release the wait for it
/// ends, so that the loop is awake before the state arrives and the state itself (its event,
/// or the poll of its subscriber) releases the cycle.
///
/// A fixed `margin` after the state makes every release pay the margin plus the wake-up
/// latency of the sleep on top of the state's arrival. The lead learns instead, per release,
/// `x = (wake - stamp) + lead_used`: how far after the state's stamp the wake would have come
/// with no lead. That is the arrival's jitter against the lock's phase (the plant's own
/// wake-up) plus this loop's wake-up latency, both measured. The lead is the
/// [`LEAD_QUANTILE`] of `x` plus [`LEAD_GUARD_NS`], bounded by `max_ns`. A decaying histogram
/// (fixed bins, halved every [`LEAD_HALF_LIFE`] observations) holds it: allocation-free after
/// `new`, and constant time per release.
#[derive(Debug, Clone)]
pub struct WakeLead {
    bins: [u32; LEAD_BINS],
    total: u32,
    seen: u32,
    max_ns: u64,
    lead_ns: u64,
}

impl WakeLead {
    /// A lead of 0 until the first observations, never beyond `max_ns`.
    pub fn new(max_ns: u64) -> WakeLead {
        WakeLead {
            bins: [0; LEAD_BINS],
            total: 0,
            seen: 0,
            max_ns,
            lead_ns: 0,
        }
    }

    /// The lead to use for the next release [ns].
    pub fn lead_ns(&self) -> u64 {
        self.lead_ns
    }

    /// One release that took a new state: it woke `woke_after_stamp_ns` after the state's
    /// stamp (negative: before it) with a lead of `lead_used_ns`.
    pub fn observe(&mut self, woke_after_stamp_ns: i64, lead_used_ns: u64) {
        let x = woke_after_stamp_ns
            .saturating_add(lead_used_ns as i64)
            .max(0) as u64;
        let bin = ((x / LEAD_BIN_NS) as usize).min(LEAD_BINS - 1);
        self.bins[bin] += 1;
        self.total += 1;
        self.seen += 1;
        if self.seen >= LEAD_HALF_LIFE {
            self.seen = 0;
            self.total = 0;
            for b in &mut self.bins {
                *b >>= 1;
                self.total += *b;
            }
        }
        let want = (f64::from(self.total) * LEAD_QUANTILE).ceil() as u32;
        let mut sum = 0;
        let mut q_bin = LEAD_BINS - 1;
        for (i, b) in self.bins.iter().enumerate() {
            sum += b;
            if sum >= want.max(1) {
                q_bin = i;
                break;
            }
        }
        // The bin's upper edge: the quantile is covered, not split.
        let q_ns = (q_bin as u64 + 1) * LEAD_BIN_NS;
        self.lead_ns = (q_ns + LEAD_GUARD_NS).min(self.max_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    fn cfg() -> LockConfig {
        LockSettings::default().validate(P).unwrap()
    }

    /// A deterministic pseudo-random sequence (xorshift), uniform in [0, 1).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// A plant publishing every `period` (its clock `ppm` fast) with a publish jitter, and
    /// the controller's clock driven by the lock. Returns, per release, the index of the
    /// newest state seen (after a grace wait, as the release source does), and the release
    /// times.
    struct Sim {
        lock: PhaseLock,
        stamps: Vec<u64>,
        tick: u64,
        newest: Option<usize>,
        ticks: Vec<u64>,
        seen: Vec<Option<usize>>,
    }

    impl Sim {
        /// States from `t = 0` at the plant's rate, each late by `jitter(k)` [ns].
        fn new(ppm: f64, n: usize, start_tick: u64, jitter: impl Fn(usize) -> u64) -> Sim {
            let pp = P as f64 / (1.0 + ppm * 1e-6);
            let stamps = (0..n)
                .map(|k| (k as f64 * pp).round() as u64 + 5_000_000 + jitter(k))
                .collect();
            Sim {
                lock: PhaseLock::new(cfg()),
                stamps,
                tick: start_tick,
                newest: None,
                ticks: Vec::new(),
                seen: Vec::new(),
            }
        }

        /// The newest state published by `t` (states stop after `stop_at` if given).
        fn newest_by(&self, t: u64, stop: Option<(usize, usize)>) -> Option<usize> {
            let mut k = self.stamps.partition_point(|&s| s <= t).checked_sub(1)?;
            if let Some((from, to)) = stop
                && (from..to).contains(&k)
            {
                k = from.checked_sub(1)?;
            }
            Some(k)
        }

        fn run(&mut self, releases: usize, stop: Option<(usize, usize)>) {
            for _ in 0..releases {
                let t = self.tick;
                let mut got = self.newest_by(t, stop).filter(|&k| Some(k) > self.newest);
                if got.is_none() && self.lock.waits_for_late_states() {
                    let g = self.lock.config().grace_ns;
                    got = self
                        .newest_by(t + g, stop)
                        .filter(|&k| Some(k) > self.newest);
                    let waited = got.map_or(g, |k| self.stamps[k].saturating_sub(t));
                    self.lock.note_late(waited, got.is_some());
                }
                if got.is_some() {
                    self.newest = got;
                }
                let step = self.lock.update(t, got.map(|k| self.stamps[k]));
                self.ticks.push(t);
                self.seen.push(got);
                self.tick = (t + P).saturating_add_signed(step);
            }
        }
    }

    fn steps_bounded(ticks: &[u64], slew: u64) {
        for w in ticks.windows(2) {
            let gap = w[1] - w[0];
            assert!(
                gap.abs_diff(P) <= slew,
                "a release {gap} ns after the one before: a step beyond the bound"
            );
        }
    }

    /// Each release from `from` on saw exactly the state after the one before.
    fn one_state_per_release(seen: &[Option<usize>], from: usize) -> usize {
        let mut bad = 0;
        for w in seen[from..].windows(2) {
            match (w[0], w[1]) {
                (Some(a), Some(b)) if b == a + 1 => {}
                _ => bad += 1,
            }
        }
        bad
    }

    #[test]
    fn acquires_from_any_phase_and_then_answers_every_state_exactly_once() {
        // 100 ppm fast plant, 0-40 us publish jitter; the controller starts at 16 phases.
        for i in 0..16u64 {
            let mut rng = Rng(0x9e37_79b9 + i);
            let jitter: Vec<u64> = (0..12_000)
                .map(|_| (rng.next() * 40_000.0) as u64)
                .collect();
            let mut sim = Sim::new(100.0, 12_000, 5_000_000 + i * P / 16, |k| jitter[k]);
            sim.run(11_000, None);
            let first = sim.lock.report().first_lock_after_releases.expect("locks");
            assert!(first < 200, "phase {i}: locked only after {first} releases");
            steps_bounded(&sim.ticks, cfg().slew_ns);
            // After the lock, 10 s of releases: no state skipped, none answered twice.
            assert_eq!(one_state_per_release(&sim.seen, 1_000), 0, "phase {i}");
            let r = sim.lock.report();
            assert_eq!((r.state, r.losses), (LockState::Locked, 0));
            // The estimate wanders with the jitter by a few ns per period.
            assert!(
                (r.plant_offset_ppm - 100.0).abs() < 10.0,
                "{}",
                r.plant_offset_ppm
            );
        }
    }

    #[test]
    fn follows_frequency_offsets_of_either_sign_with_no_phase_error_left() {
        for ppm in [-500.0, -100.0, 0.0, 100.0, 500.0] {
            let mut sim = Sim::new(ppm, 11_000, 5_300_000, |_| 0);
            sim.run(10_000, None);
            let r = sim.lock.report();
            assert!(
                (r.plant_offset_ppm - ppm).abs() < 1.0,
                "{ppm}: {}",
                r.plant_offset_ppm
            );
            // The integral removes the steady error a proportional lock would keep
            // (offset / gain: 2 us at 100 ppm, 10 us at 500 ppm).
            assert!(
                sim.lock.last_error_ns().abs() < 200,
                "{ppm}: {}",
                sim.lock.last_error_ns()
            );
            assert_eq!(one_state_per_release(&sim.seen, 1_000), 0, "{ppm}");
        }
    }

    #[test]
    fn late_states_within_the_grace_time_are_waited_for_not_skipped() {
        // Every 50th state comes 150 us late (beyond the margin, within the grace time).
        let mut sim = Sim::new(100.0, 12_000, 5_500_000, |k| {
            if k % 50 == 0 { 150_000 } else { 10_000 }
        });
        sim.run(11_000, None);
        assert_eq!(one_state_per_release(&sim.seen, 1_000), 0);
        let r = sim.lock.report();
        assert!(r.late_waited >= 190 && r.late_missed == 0, "{r:?}");
        assert_eq!(r.losses, 0);
    }

    #[test]
    fn when_states_stop_the_clock_keeps_its_period_and_locks_again_when_they_return() {
        let mut sim = Sim::new(100.0, 8_000, 5_200_000, |_| 5_000);
        // States 3000..3500 never come (the plant is gone for half a second).
        sim.run(7_000, Some((3_000, 3_500)));
        let r = sim.lock.report();
        assert_eq!(r.losses, 1, "{r:?}");
        assert_eq!(r.state, LockState::Locked);
        steps_bounded(&sim.ticks, cfg().slew_ns);
        // Free-running meanwhile at the period it had (the plant's, 100 ppm short).
        let gaps: Vec<u64> = sim.ticks[3_100..3_400]
            .windows(2)
            .map(|w| w[1] - w[0])
            .collect();
        assert!(gaps.iter().all(|&g| g == P - 100), "{:?}", &gaps[..5]);
        assert_eq!(one_state_per_release(&sim.seen, 4_000), 0);
    }

    #[test]
    fn wild_jitter_unlocks_and_never_steps_beyond_the_bound() {
        let mut sim = Sim::new(0.0, 12_000, 5_000_000, |_| 0);
        sim.run(3_000, None);
        assert_eq!(sim.lock.state(), LockState::Locked);
        // From state 3000 on, each state comes anywhere within a whole period.
        let mut rng = Rng(7);
        let mut stamps = sim.stamps.clone();
        for s in &mut stamps[3_000..] {
            *s += (rng.next() * P as f64) as u64;
        }
        stamps.sort_unstable();
        sim.stamps = stamps;
        sim.run(5_000, None);
        let r = sim.lock.report();
        assert!(r.losses >= 1 && r.state != LockState::Locked, "{r:?}");
        steps_bounded(&sim.ticks, cfg().slew_ns);
        // The frequency estimate did not wander: the integral runs only while locked.
        assert!(r.plant_offset_ppm.abs() < 50.0, "{}", r.plant_offset_ppm);
    }

    #[test]
    fn the_error_wraps_to_the_nearest_state_and_far_stamps_are_no_measurement() {
        let lock = PhaseLock::new(cfg());
        let m = cfg().margin_ns as i64;
        let t = 10 * P;
        assert_eq!(lock.error_ns(t, t - 100_000), Some(100_000 - m));
        // The state of this period comes 20 us after the tick: the newest one is from the
        // period before, and the error is the same as if this period's had been seen.
        assert_eq!(lock.error_ns(t, t + 20_000 - P), Some(-20_000 - m));
        assert_eq!(lock.error_ns(t, t + 20_000), Some(-20_000 - m));
        assert_eq!(lock.error_ns(t, t - 5 * P), None);
        assert_eq!(lock.error_ns(t, t + 5 * P), None);
        assert_eq!(lock.first_release_ns(3 * P, 3 * P), 3 * P + m as u64);
        assert_eq!(lock.first_release_ns(3 * P, 5 * P + 1), 5 * P + m as u64);
        assert_eq!(
            lock.first_release_ns(3 * P, 5 * P + m as u64 + 1),
            6 * P + m as u64
        );
    }

    #[test]
    fn settings_that_cannot_work_are_refused_with_the_key() {
        let bad = |f: fn(&mut LockSettings)| {
            let mut s = LockSettings::default();
            f(&mut s);
            s.validate(P).unwrap_err()
        };
        assert!(bad(|s| s.margin_us = 400.0).starts_with("lock.margin_us"));
        assert!(bad(|s| s.grace_us = 600.0).starts_with("lock.grace_us"));
        assert!(bad(|s| s.slew_us = 0.0).starts_with("lock.slew_us"));
        assert!(bad(|s| s.frequency_gain = 0.1).contains("below lock.phase_gain"));
        assert!(bad(|s| s.max_offset_ppm = 20_000.0).starts_with("lock.max_offset_ppm"));
        assert!(
            bad(|s| {
                s.slew_us = 0.5;
                s.max_offset_ppm = 1000.0
            })
            .contains("raise slew_us")
        );
    }

    #[test]
    fn the_lead_wakes_the_loop_before_the_state_in_most_releases_and_follows_the_host() {
        // The state comes 0-40 us after the lock's phase (the plant's wake-up), the loop wakes
        // 10-70 us after its target (its own): x = wake-up - arrival, -30 to 70 us.
        let mut rng = Rng(11);
        let mut lead = WakeLead::new(250_000);
        let mut early = 0;
        for i in 0..10_000 {
            let arrive = (rng.next() * 40_000.0) as i64;
            let wake = (10_000.0 + rng.next() * 60_000.0) as i64 - lead.lead_ns() as i64;
            if i >= 2_000 && wake < arrive {
                early += 1;
            }
            lead.observe(wake - arrive, lead.lead_ns());
        }
        // About the quantile (99 %) woke before the state; and the lead is not wasteful: its
        // q99 is 63.1 us, the largest x 70 us.
        assert!(
            early >= 7_800,
            "{early} of 8000 releases woke before the state"
        );
        let l = lead.lead_ns();
        assert!((63_000..=77_000).contains(&l), "lead {l} ns");
        // The host gets quieter (x 5-15 us): the lead follows within a few thousand releases.
        for _ in 0..4_000 {
            let x = (5_000.0 + rng.next() * 10_000.0) as i64;
            lead.observe(x - lead.lead_ns() as i64, lead.lead_ns());
        }
        let l = lead.lead_ns();
        assert!((15_000..=25_000).contains(&l), "lead {l} ns");
    }

    #[test]
    fn the_lead_is_bounded_and_a_wake_long_before_the_state_counts_as_none() {
        let mut lead = WakeLead::new(100_000);
        assert_eq!(lead.lead_ns(), 0, "nothing learned: no lead");
        for _ in 0..1_000 {
            lead.observe(900_000, 0);
        }
        assert_eq!(lead.lead_ns(), 100_000, "the bound");
        let mut lead = WakeLead::new(100_000);
        for _ in 0..1_000 {
            lead.observe(-50_000, 10_000);
        }
        // Woke 50 us before the state with 10 us of lead: x < 0, no lead needed beyond the
        // guard and one bin.
        assert_eq!(lead.lead_ns(), LEAD_BIN_NS + LEAD_GUARD_NS);
    }
}
