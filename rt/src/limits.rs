//! Saturation and rate limit of joint torques: the last step of the controller's
//! conditioning, and a plant's own last line of defence (a drive enforces its limits whatever
//! it is sent). Pure, fixed size, constant time.

/// What [`limit_torque`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Limited {
    /// At least one joint was clipped to its saturation.
    pub saturated: bool,
    /// At least one joint's change was clipped to its rate limit.
    pub rate_limited: bool,
}

/// Clips the first `dof` entries of `tau_nm` to `+-tau_max_nm`, then their change from `last_nm`
/// (when there is one) to `+-step_max_nm`. Limits are > 0 (validated by the configs). A change
/// within `step_max_nm * (1 + rate_tolerance)` passes as it is: a plant checking a command
/// that another process already rate limited must not flag the rounding of `last + step`.
pub fn limit_torque<const N: usize>(
    tau_nm: &mut [f64; N],
    last_nm: Option<&[f64; N]>,
    tau_max_nm: &[f64; N],
    step_max_nm: &[f64; N],
    dof: usize,
    rate_tolerance: f64,
) -> Limited {
    let mut out = Limited::default();
    for i in 0..dof.min(N) {
        let max = tau_max_nm[i];
        if tau_nm[i].abs() > max {
            tau_nm[i] = tau_nm[i].clamp(-max, max);
            out.saturated = true;
        }
    }
    if let Some(last) = last_nm {
        for i in 0..dof.min(N) {
            let step = tau_nm[i] - last[i];
            if step.abs() > step_max_nm[i] * (1.0 + rate_tolerance) {
                tau_nm[i] = last[i] + step.clamp(-step_max_nm[i], step_max_nm[i]);
                out.rate_limited = true;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturation_then_rate_limit_per_joint() {
        let mut tau = [150.0, -80.0, 7.0];
        let l = limit_torque(&mut tau, None, &[100.0, 50.0, 1.0], &[1e9; 3], 2, 0.0);
        assert_eq!(tau, [100.0, -50.0, 7.0], "entries beyond dof untouched");
        assert!(l.saturated && !l.rate_limited);
        let mut tau = [100.0, -3.0, 0.0];
        let l = limit_torque(&mut tau, Some(&[0.0; 3]), &[1e4; 3], &[10.0; 3], 2, 0.0);
        assert_eq!(tau, [10.0, -3.0, 0.0]);
        let mut tau = [10.0 + 1e-12, 0.0, 0.0];
        let l2 = limit_torque(&mut tau, Some(&[0.0; 3]), &[1e4; 3], &[10.0; 3], 2, 1e-9);
        assert!(!l2.rate_limited, "rounding within the tolerance passes");
        assert!(l.rate_limited && !l.saturated);
    }
}
