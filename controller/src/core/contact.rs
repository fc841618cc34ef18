//! The contact supervisor of one force axis (`[task.contact]`): a guarded approach, a gentle
//! engagement of the force loop, and a release back to position control without a jump.
//!
//! The paper's law alone drives the tip into the surface with the compensator's integrator
//! winding up on the whole force error (216 N of impact for a 100 N set-point from a 2 mm
//! gap), and after lift-off the integrator keeps what it wound up, so the tip ends short of
//! its target. This supervisor changes the set-point the law sees, nothing else:
//!
//! - **free** (no force commanded, or after a release): position control on the task's
//!   position; `H` is held reset and its output replaced by the bleed-off value.
//! - **hold**: a force is commanded but the force sensor is being tared: the tip holds where
//!   it was.
//! - **approach**: a force is commanded and there is no contact yet: the position set-point
//!   moves from where the tip was towards the surface (the direction of the commanded force)
//!   at `approach_speed_m_s`, at most `max_travel_m`; `H` stays off, so the tip meets the
//!   surface at the approach speed, not at whatever speed the wound-up integrator reached.
//! - **contact**: once the sensed force along the push exceeds `threshold_n` for
//!   `persist_cycles` cycles, `H` runs again from a zero state, with the force set-point
//!   starting at the force sensed at detection and joining the task's along a quintic over
//!   `ramp_s` (so the force error starts at zero: no kick); the position set-point joins the
//!   task's the same way.
//! - **release**: when the task's force set-point is zero again, or the sensed force stays
//!   below `release_threshold_n` for `persist_cycles` cycles after the ramp while a force is
//!   commanded (contact lost), the axis goes back to free: `H` is reset and its last output
//!   fades to zero along a quintic over `bleed_s`, so the acceleration command is continuous
//!   and nothing wound up survives in free space. A lost contact does not start a new
//!   approach until the task's force set-point has been zero (no chasing a lost surface).

use serde::Deserialize;
use tdyn_scenario::KeyError;

use super::task::Setpoint;
use super::types::AxisArray;

/// `[task.contact]` of the scenario file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ContactConfig {
    /// The force axis this supervises (default `z`).
    #[serde(default = "axis_z")]
    pub axis: String,
    /// Speed of the guarded approach [m/s].
    pub approach_speed_m_s: f64,
    /// Longest approach: the set-point stops this far from where it started [m].
    pub max_travel_m: f64,
    /// Sensed force along the push above which contact is detected [N].
    pub threshold_n: f64,
    /// Sensed force along the push below which the contact counts as lost [N] (default half
    /// of `threshold_n`).
    #[serde(default)]
    pub release_threshold_n: Option<f64>,
    /// Cycles in a row a threshold must be crossed (default 3).
    #[serde(default = "three")]
    pub persist_cycles: u32,
    /// Ramp of the force set-point from the force at contact to the task's [s].
    pub ramp_s: f64,
    /// Time over which the compensator's output fades out after a release [s].
    pub bleed_s: f64,
}

fn axis_z() -> String {
    "z".to_string()
}
fn three() -> u32 {
    3
}

/// What happened on a cycle, for the event log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContactEvent {
    /// Contact detected: the force loop engages.
    Touched,
    /// Contact lost while a force was commanded: back to position control.
    Lost,
    /// The task's force set-point reached zero: back to position control.
    Released,
    /// The approach travelled `max_travel_m` without finding the surface; it holds there.
    NoSurface,
}

impl ContactEvent {
    /// Code for the event ring.
    pub fn code(self) -> u8 {
        match self {
            ContactEvent::Touched => 0,
            ContactEvent::Lost => 1,
            ContactEvent::Released => 2,
            ContactEvent::NoSurface => 3,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Free,
    Hold {
        x0: f64,
    },
    Approach {
        t0: f64,
        x0: f64,
        sign: f64,
        stopped: bool,
    },
    Contact {
        t_c: f64,
        df: f64,
        dx: f64,
        sign: f64,
    },
}

/// A quintic fade of an offset from 1 to 0 over `[start, start + d]`: remaining fraction
/// `r` and its first two derivatives.
fn fade(t_s: f64, start_s: f64, d_s: f64) -> (f64, f64, f64) {
    let tau = (t_s - start_s) / d_s;
    if tau >= 1.0 {
        return (0.0, 0.0, 0.0);
    }
    let tau = tau.max(0.0);
    let r = 1.0 - tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
    let dr = -30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / d_s;
    let ddr = -60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (d_s * d_s);
    (r, dr, ddr)
}

/// The supervisor's state machine (built once from the validated config; never allocates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactSupervisor {
    axis: usize,
    speed: f64,
    max_travel: f64,
    threshold: f64,
    release_threshold: f64,
    persist: u32,
    ramp_s: f64,
    bleed_s: f64,
    state: State,
    count: u32,
    armed: bool,
    last_h: f64,
    bleed: Option<(f64, f64, f64)>,
    losses: u64,
}

fn err(key: impl Into<String>, message: impl Into<String>) -> KeyError {
    KeyError::new(key, message)
}

impl ContactSupervisor {
    /// Validates `cfg` (error keys relative to `[task.contact]`) against the task's axis names.
    pub fn new(cfg: &ContactConfig, axes: &[&str]) -> Result<ContactSupervisor, KeyError> {
        let axis = axes.iter().position(|a| *a == cfg.axis).ok_or_else(|| {
            err(
                "axis",
                format!(
                    "unknown axis {:?}: expected one of {}",
                    cfg.axis,
                    axes.join(", ")
                ),
            )
        })?;
        let positive = |key: &str, v: f64, unit: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(err(key, format!("must be > 0 {unit}, got {v}")))
            }
        };
        let speed = positive("approach_speed_m_s", cfg.approach_speed_m_s, "m/s")?;
        let max_travel = positive("max_travel_m", cfg.max_travel_m, "m")?;
        let threshold = positive("threshold_n", cfg.threshold_n, "N")?;
        let release_threshold = match cfg.release_threshold_n {
            None => 0.5 * threshold,
            Some(v) => {
                let v = positive("release_threshold_n", v, "N")?;
                if v > threshold {
                    return Err(err(
                        "release_threshold_n",
                        format!(
                            "must be at most threshold_n = {threshold} N, got {v} (the contact would count as lost as soon as it is found)"
                        ),
                    ));
                }
                v
            }
        };
        if cfg.persist_cycles == 0 {
            return Err(err("persist_cycles", "must be at least 1"));
        }
        let ramp_s = positive("ramp_s", cfg.ramp_s, "s")?;
        let bleed_s = positive("bleed_s", cfg.bleed_s, "s")?;
        Ok(ContactSupervisor {
            axis,
            speed,
            max_travel,
            threshold,
            release_threshold,
            persist: cfg.persist_cycles,
            ramp_s,
            bleed_s,
            state: State::Free,
            count: 0,
            armed: true,
            last_h: 0.0,
            bleed: None,
            losses: 0,
        })
    }

    /// The supervised axis.
    pub fn axis(&self) -> usize {
        self.axis
    }

    /// Times contact was lost while a force was commanded.
    pub fn losses(&self) -> u64 {
        self.losses
    }

    /// Whether the force loop is engaged (contact found and not released).
    pub fn in_contact(&self) -> bool {
        matches!(self.state, State::Contact { .. })
    }

    /// After safe mode: back to free and armed, so that a commanded force is found again by a
    /// guarded approach from where the tool is and ramped from the force found, never blended
    /// into free space. (`H` was reset by the resumption: nothing is bled off.)
    pub fn restart(&mut self) {
        self.state = State::Free;
        self.armed = true;
        self.count = 0;
        self.bleed = None;
        self.last_h = 0.0;
    }

    /// The compensator's output of the cycle (called after the law ran), for the bleed-off
    /// on release.
    pub fn observe_h(&mut self, h_out: f64) {
        self.last_h = h_out;
    }

    fn bleed_value(&mut self, t_s: f64) -> f64 {
        match self.bleed {
            None => 0.0,
            Some((start, h0, _)) => {
                let (r, _, _) = fade(t_s, start, self.bleed_s);
                if r == 0.0 {
                    self.bleed = None;
                }
                h0 * r
            }
        }
    }

    fn release(&mut self, t_s: f64, x_offset: f64) {
        self.bleed = Some((t_s, self.last_h, x_offset));
        self.state = State::Free;
        self.count = 0;
    }

    /// The set-point the law tracks at task time `t_s`, from the task's `task_sp`, the
    /// measured task position `x` and sensed force `f`; `hold` keeps the tip where it is
    /// before an approach (a tare is running). Pure apart from the state; never allocates.
    pub fn apply(
        &mut self,
        t_s: f64,
        task_sp: &Setpoint,
        x: &AxisArray,
        f: &AxisArray,
        hold: bool,
    ) -> (Setpoint, Option<ContactEvent>) {
        let n = self.axis;
        let mut sp = *task_sp;
        let f_task = task_sp.f_n[n];
        let commanded = f_task != 0.0;
        let mut event = None;
        if !commanded {
            self.armed = true;
        }
        // Transitions out of free, hold and approach.
        match self.state {
            State::Free if commanded && self.armed => {
                self.armed = false;
                self.count = 0;
                self.state = if hold {
                    State::Hold { x0: x[n] }
                } else {
                    State::Approach {
                        t0: t_s,
                        x0: x[n],
                        sign: f_task.signum(),
                        stopped: false,
                    }
                };
            }
            State::Hold { x0 } if !hold => {
                self.state = State::Approach {
                    t0: t_s,
                    x0,
                    sign: f_task.signum(),
                    stopped: false,
                };
            }
            State::Hold { .. } | State::Approach { .. } if !commanded => {
                self.state = State::Free;
            }
            _ => {}
        }
        match self.state {
            State::Free => {
                let h = self.bleed_value(t_s);
                if let Some((start, _, dx)) = self.bleed {
                    let (r, dr, ddr) = fade(t_s, start, self.bleed_s);
                    sp.x_m[n] += dx * r;
                    sp.xd_m_s[n] += dx * dr;
                    sp.xdd_m_s2[n] += dx * ddr;
                }
                sp.f_n[n] = 0.0;
                sp.h_override[n] = Some(h);
            }
            State::Hold { x0 } => {
                sp.x_m[n] = x0;
                sp.xd_m_s[n] = 0.0;
                sp.xdd_m_s2[n] = 0.0;
                sp.f_n[n] = 0.0;
                sp.h_override[n] = Some(self.bleed_value(t_s));
            }
            State::Approach {
                t0,
                x0,
                sign,
                stopped,
            } => {
                let travel = self.speed * (t_s - t0);
                let (xd, rate) = if travel >= self.max_travel {
                    if !stopped {
                        event = Some(ContactEvent::NoSurface);
                        self.state = State::Approach {
                            t0,
                            x0,
                            sign,
                            stopped: true,
                        };
                    }
                    (x0 + sign * self.max_travel, 0.0)
                } else {
                    (x0 + sign * travel, sign * self.speed)
                };
                sp.x_m[n] = xd;
                sp.xd_m_s[n] = rate;
                sp.xdd_m_s2[n] = 0.0;
                sp.f_n[n] = 0.0;
                sp.h_override[n] = Some(self.bleed_value(t_s));
                if f[n] * sign > self.threshold {
                    self.count += 1;
                } else {
                    self.count = 0;
                }
                if self.count >= self.persist {
                    self.count = 0;
                    self.bleed = None;
                    self.state = State::Contact {
                        t_c: t_s,
                        df: f[n] - f_task,
                        dx: xd - task_sp.x_m[n],
                        sign,
                    };
                    event = Some(ContactEvent::Touched);
                    // H starts from zero this very cycle, on a zero force error.
                    sp.f_n[n] = f[n];
                    sp.h_override[n] = None;
                    sp.x_m[n] = xd;
                    sp.xd_m_s[n] = 0.0;
                }
            }
            State::Contact { t_c, df, dx, sign } => {
                let (r, dr, ddr) = fade(t_s, t_c, self.ramp_s);
                sp.f_n[n] += df * r;
                sp.x_m[n] += dx * r;
                sp.xd_m_s[n] += dx * dr;
                sp.xdd_m_s2[n] += dx * ddr;
                let ramped = t_s >= t_c + self.ramp_s;
                if ramped && commanded && f[n] * sign < self.release_threshold {
                    self.count += 1;
                } else {
                    self.count = 0;
                }
                if !commanded {
                    event = Some(ContactEvent::Released);
                    self.release(t_s, dx * r);
                    sp.h_override[n] = Some(self.last_h);
                } else if self.count >= self.persist {
                    event = Some(ContactEvent::Lost);
                    self.losses += 1;
                    self.release(t_s, dx * r);
                    sp.f_n[n] = 0.0;
                    sp.h_override[n] = Some(self.last_h);
                }
            }
        }
        (sp, event)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::types::MAX_AXES;

    fn cfg() -> ContactConfig {
        ContactConfig {
            axis: "z".into(),
            approach_speed_m_s: 0.02,
            max_travel_m: 0.01,
            threshold_n: 5.0,
            release_threshold_n: None,
            persist_cycles: 3,
            ramp_s: 0.1,
            bleed_s: 0.2,
        }
    }

    fn sp(z: f64, f: f64) -> Setpoint {
        let mut s = Setpoint::zero();
        s.x_m[1] = z;
        s.f_n[1] = f;
        s
    }

    fn ax(z: f64) -> AxisArray {
        let mut a = [0.0; MAX_AXES];
        a[1] = z;
        a
    }

    #[test]
    fn approach_moves_at_the_bounded_speed_then_engages_on_a_persistent_force() {
        let mut c = ContactSupervisor::new(&cfg(), &["y", "z"]).unwrap();
        let task = sp(0.0, -100.0);
        let (s, e) = c.apply(0.0, &task, &ax(0.002), &ax(0.0), false);
        assert_eq!(e, None);
        assert_eq!(s.h_override[1], Some(0.0));
        assert_eq!((s.x_m[1], s.xd_m_s[1], s.f_n[1]), (0.002, -0.02, 0.0));
        let (s, _) = c.apply(0.05, &task, &ax(0.001), &ax(0.0), false);
        assert!((s.x_m[1] - 0.001).abs() < 1e-15);
        // One or two cycles above the threshold are not contact (a spike); three are.
        for k in 0..2 {
            let (_, e) = c.apply(0.051 + k as f64 * 1e-3, &task, &ax(0.0), &ax(-6.0), false);
            assert_eq!(e, None);
        }
        let (s, e) = c.apply(0.053, &task, &ax(0.0), &ax(-8.0), false);
        assert_eq!(e, Some(ContactEvent::Touched));
        assert_eq!((s.f_n[1], s.h_override[1]), (-8.0, None));
        // The force set-point ramps from the contact force to the task's.
        let (s, _) = c.apply(0.103, &task, &ax(0.0), &ax(-50.0), false);
        assert!(s.f_n[1] < -8.0 && s.f_n[1] > -100.0, "{}", s.f_n[1]);
        let (s, _) = c.apply(0.2, &task, &ax(0.0), &ax(-100.0), false);
        assert_eq!(s.f_n[1], -100.0);
        assert!(c.in_contact());
    }

    #[test]
    fn release_fades_the_compensator_out_and_a_lost_contact_is_counted() {
        let mut c = ContactSupervisor::new(&cfg(), &["y", "z"]).unwrap();
        let task = sp(0.0, -100.0);
        c.apply(0.0, &task, &ax(0.002), &ax(0.0), false);
        for k in 0..3 {
            c.apply(0.1 + k as f64 * 1e-3, &task, &ax(0.0), &ax(-10.0), false);
        }
        assert!(c.in_contact());
        c.observe_h(-3.0);
        // The force vanishes after the ramp while -100 N is still commanded: lost.
        let mut last = None;
        for k in 0..3 {
            last = c
                .apply(0.5 + k as f64 * 1e-3, &task, &ax(0.01), &ax(0.0), false)
                .1;
        }
        assert_eq!(last, Some(ContactEvent::Lost));
        assert_eq!(c.losses(), 1);
        // The compensator's output continues from where it was, fades, and is gone.
        let (s, _) = c.apply(0.503, &task, &ax(0.01), &ax(0.0), false);
        assert!((s.h_override[1].unwrap() + 3.0).abs() < 1e-3);
        let (s, _) = c.apply(0.6, &task, &ax(0.01), &ax(0.0), false);
        let mid = s.h_override[1].unwrap();
        assert!(mid > -3.0 && mid < 0.0, "{mid}");
        let (s, e) = c.apply(0.8, &task, &ax(0.01), &ax(0.0), false);
        assert_eq!((s.h_override[1], e), (Some(0.0), None));
        // No new approach while the force is still commanded; after it went to zero, yes.
        assert_eq!(s.xd_m_s[1], 0.0);
        c.apply(1.0, &sp(0.0, 0.0), &ax(0.01), &ax(0.0), false);
        let (s, _) = c.apply(1.001, &task, &ax(0.01), &ax(0.0), false);
        assert_eq!(s.xd_m_s[1], -0.02);
    }

    #[test]
    fn zero_force_set_point_releases_and_hold_waits() {
        let mut c = ContactSupervisor::new(&cfg(), &["y", "z"]).unwrap();
        let task = sp(0.0, -100.0);
        let (s, _) = c.apply(0.0, &task, &ax(0.002), &ax(0.0), true);
        assert_eq!((s.x_m[1], s.xd_m_s[1]), (0.002, 0.0));
        let (s, _) = c.apply(0.1, &task, &ax(0.002), &ax(0.0), false);
        assert_eq!(s.xd_m_s[1], -0.02);
        for k in 0..3 {
            c.apply(0.2 + k as f64 * 1e-3, &task, &ax(0.0), &ax(-10.0), false);
        }
        c.observe_h(1.5);
        let (s, e) = c.apply(1.0, &sp(0.05, 0.0), &ax(0.0), &ax(-1.0), false);
        assert_eq!(
            (e, s.h_override[1]),
            (Some(ContactEvent::Released), Some(1.5))
        );
        assert_eq!(c.losses(), 0);
    }

    #[test]
    fn the_guard_stops_the_approach_and_says_so() {
        let mut c = ContactSupervisor::new(&cfg(), &["y", "z"]).unwrap();
        let task = sp(0.0, -100.0);
        c.apply(0.0, &task, &ax(0.002), &ax(0.0), false);
        let (s, e) = c.apply(1.0, &task, &ax(-0.008), &ax(0.0), false);
        assert_eq!(e, Some(ContactEvent::NoSurface));
        assert!((s.x_m[1] - (0.002 - 0.01)).abs() < 1e-15 && s.xd_m_s[1] == 0.0);
        assert_eq!(c.apply(1.1, &task, &ax(-0.008), &ax(0.0), false).1, None);
    }

    #[test]
    fn a_restart_after_safe_mode_re_approaches_from_where_the_tool_is() {
        let mut c = ContactSupervisor::new(&cfg(), &["y", "z"]).unwrap();
        let task = sp(0.0, -100.0);
        c.apply(0.0, &task, &ax(0.002), &ax(0.0), false);
        for k in 0..3 {
            c.apply(0.1 + k as f64 * 1e-3, &task, &ax(0.0), &ax(-10.0), false);
        }
        assert!(c.in_contact());
        // Safe mode pushed the tool 3 mm off the surface; on resumption the supervisor starts
        // over: an approach from the tool's position at the bounded speed, no force asked.
        c.restart();
        let (s, e) = c.apply(2.0, &task, &ax(0.003), &ax(0.0), false);
        assert_eq!(e, None);
        assert_eq!((s.x_m[1], s.xd_m_s[1], s.f_n[1]), (0.003, -0.02, 0.0));
        assert_eq!(s.h_override[1], Some(0.0));
        // Found again: the force ramps from the force found.
        for k in 0..3 {
            c.apply(2.1 + k as f64 * 1e-3, &task, &ax(0.0), &ax(-12.0), false);
        }
        assert!(c.in_contact());
        // Still in contact at the resumption: found within persist_cycles, ramp from there.
        c.restart();
        let mut e = None;
        for k in 0..3 {
            e = c
                .apply(3.0 + k as f64 * 1e-3, &task, &ax(0.0), &ax(-90.0), false)
                .1;
        }
        assert_eq!(e, Some(ContactEvent::Touched));
    }

    #[test]
    fn bad_values_name_the_key() {
        let mut c = cfg();
        c.threshold_n = 0.0;
        assert_eq!(
            ContactSupervisor::new(&c, &["y", "z"]).unwrap_err().key,
            "threshold_n"
        );
        let mut c = cfg();
        c.release_threshold_n = Some(6.0);
        assert_eq!(
            ContactSupervisor::new(&c, &["y", "z"]).unwrap_err().key,
            "release_threshold_n"
        );
        let mut c = cfg();
        c.axis = "x".into();
        assert_eq!(
            ContactSupervisor::new(&c, &["y", "z"]).unwrap_err().key,
            "axis"
        );
    }
}
