//! The BSG speed controller: a two-degree-of-freedom PI with anti-windup.
//!
//! `u = K_c (b·ω_R − ω) + z`, `dz/dt = (K_c / T_c)(ω_R − ω)`. With set-point weight `b = 0`
//! (the default) this is the I-P form: the PI zero does not act on the reference, so a speed step
//! follows the closed-loop denominator alone (paper eq. 15). With the zero in the forward path
//! (`b = 1`) the damping-optimum design overshoots about 29 % instead of about 5 % (design notes
//! §2). Anti-windup by conditional integration: the integrator stops when the output is at the
//! torque/power limit and the error would drive it further in.

/// Controller state.
#[derive(Debug, Clone)]
pub struct SpeedController {
    kc_nms_rad: f64,
    tc_s: f64,
    setpoint_weight: f64,
    integral_nm: f64,
}

/// One controller output.
#[derive(Debug, Clone, Copy, Default)]
pub struct ControlOutput {
    /// Torque request, within the limit.
    pub torque_nm: f64,
    /// The unlimited output exceeded the limit.
    pub saturated: bool,
}

impl SpeedController {
    /// A controller with gains K_c, T_c and set-point weight b.
    pub fn new(kc_nms_rad: f64, tc_s: f64, setpoint_weight: f64) -> Self {
        SpeedController {
            kc_nms_rad,
            tc_s,
            setpoint_weight,
            integral_nm: 0.0,
        }
    }

    /// Clears the integrator (speed control released or re-armed).
    pub fn reset(&mut self) {
        self.integral_nm = 0.0;
    }

    /// Restarts the controller where the machine already is, its next output zero whatever the
    /// set-point weight: the integrator takes `K_c (ω − b·ω_R)`, cancelling the proportional part
    /// (a plain reset gives `K_c (b·ω_R − ω)` at once: full reverse torque in the I-P form when
    /// torque control resumes with the rotor spinning, a full forward step with `b = 1` and the
    /// rotor near its reference).
    pub fn reset_at(&mut self, ref_rad_s: f64, meas_rad_s: f64) {
        let z = self.kc_nms_rad * (meas_rad_s - self.setpoint_weight * ref_rad_s);
        self.integral_nm = if z.is_finite() { z } else { 0.0 };
    }

    /// One sample: reference and measured BSG speed, torque limit magnitude, sample period.
    pub fn step(
        &mut self,
        ref_rad_s: f64,
        meas_rad_s: f64,
        limit_nm: f64,
        dt_s: f64,
    ) -> ControlOutput {
        let err = ref_rad_s - meas_rad_s;
        let unsat =
            self.kc_nms_rad * (self.setpoint_weight * ref_rad_s - meas_rad_s) + self.integral_nm;
        let torque = unsat.clamp(-limit_nm, limit_nm);
        let saturated = unsat != torque;
        let winding = (unsat > limit_nm && err > 0.0) || (unsat < -limit_nm && err < 0.0);
        if !winding {
            self.integral_nm += self.kc_nms_rad / self.tc_s * err * dt_s;
        }
        ControlOutput {
            torque_nm: torque,
            saturated,
        }
    }
}
