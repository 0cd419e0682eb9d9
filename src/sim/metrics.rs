//! Reductions of a run to the paper's figures: belt vibration RMS, the time the crank reaches a
//! speed.
//!
//! Vibration is "the belt torque's oscillation, trend removed". Two trends are computed:
//! - primary ([`deviation_rms`]): the trend is the torque a rigid belt would carry under the
//!   same BSG torque, BSG friction and engine torque
//!   ([`crate::plant::belt::TwoMass::rigid_belt_torque_nm`]). What remains is exactly what the
//!   belt's compliance adds; a smooth run-up (the torque that accelerates the crank) is trend,
//!   however fast it is. Its blind spot: an oscillation that the controller itself drives
//!   through the BSG torque (the stiff design's Ω02 mode) is partly "rigid" by this measure.
//! - secondary ([`detrended_rms`]): the trend is a centred moving average over one period of
//!   Ω02 (≈ 133 ms), which passes Ω02 and Ω0 fully. Its blind spot: a smooth transient shorter
//!   than the window (the active-damping run-up hump, ≈ 150 ms) leaks into the "vibration".
//!
//! Both go into summary.json; README discusses what they show.

/// Centred moving average with half-width `hw` samples, shrinking symmetrically at the ends.
pub fn centred_moving_average(x: &[f64], hw: usize) -> Vec<f64> {
    let n = x.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    for v in x {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + v);
    }
    (0..n)
        .map(|i| {
            let h = hw.min(i).min(n - 1 - i);
            let (a, b) = (i - h, i + h + 1);
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect()
}

/// RMS of `x − trend(x)` over samples with `t` in `[t0, t1)`; `period_s` is the detrend window.
/// `None` if the window holds no sample.
pub fn detrended_rms(t: &[f64], x: &[f64], period_s: f64, t0: f64, t1: f64) -> Option<f64> {
    if t.len() < 2 || t.len() != x.len() {
        return None;
    }
    let dt = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    let hw = ((period_s / dt) / 2.0).round() as usize;
    let trend = centred_moving_average(x, hw);
    let (mut sum, mut n) = (0.0, 0usize);
    for i in 0..t.len() {
        if t[i] >= t0 && t[i] < t1 {
            let r = x[i] - trend[i];
            sum += r * r;
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// RMS of `x − reference` over samples with `t` in `[t0, t1)`; `None` if the window is empty.
pub fn deviation_rms(t: &[f64], x: &[f64], reference: &[f64], t0: f64, t1: f64) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for ((&t, &x), &r) in t.iter().zip(x).zip(reference) {
        if t >= t0 && t < t1 {
            sum += (x - r) * (x - r);
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// First time `x` reaches `level`, linearly interpolated between samples.
pub fn first_crossing(t: &[f64], x: &[f64], level: f64) -> Option<f64> {
    for i in 1..t.len().min(x.len()) {
        if x[i - 1] < level && x[i] >= level {
            let f = (level - x[i - 1]) / (x[i] - x[i - 1]);
            return Some(t[i - 1] + f * (t[i] - t[i - 1]));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detrend_keeps_oscillation_removes_ramp() {
        // ramp + 2 N m sine at Ω02; the RMS of the residual is the sine's, 2/√2.
        let o02: f64 = 47.38;
        let period = 2.0 * std::f64::consts::PI / o02;
        let dt = 5e-4;
        let t: Vec<f64> = (0..2000).map(|k| k as f64 * dt).collect();
        let x: Vec<f64> = t
            .iter()
            .map(|&t| 100.0 * t + 2.0 * (o02 * t).sin())
            .collect();
        let r = detrended_rms(&t, &x, period, 0.2, 0.8).unwrap();
        assert!((r - 2.0 / 2f64.sqrt()).abs() < 0.03, "{r}");
        // A faster mode (Ω0) also stays.
        let x: Vec<f64> = t.iter().map(|&t| 50.0 + 3.0 * (134.4 * t).sin()).collect();
        let r = detrended_rms(&t, &x, period, 0.2, 0.8).unwrap();
        assert!((r - 3.0 / 2f64.sqrt()).abs() < 0.2, "{r}");
        assert!(detrended_rms(&t, &x, period, 5.0, 6.0).is_none());
    }

    #[test]
    fn crossing_interpolates() {
        let t = [0.0, 1.0, 2.0];
        let x = [0.0, 10.0, 20.0];
        assert_eq!(first_crossing(&t, &x, 15.0), Some(1.5));
        assert_eq!(first_crossing(&t, &x, 25.0), None);
    }
}
