//! Belt vibration as a drives engineer measures it, from a trace: the belt torque band-passed
//! (zero phase, [`super::band`]) to the belt's band (4-40 Hz) and to each belt mode's band
//! (Ω0, Ω02 ±20 %), as RMS over named windows of the start (run-up, speed hold, after release,
//! steady idle); the inverter's own stress (its torque above the belt band, the time it spends
//! saturated) apart, so that inverter chatter the belt does not carry is never counted as belt
//! vibration.

use std::collections::BTreeMap;
use std::f64::consts::PI;

use serde::Serialize;

use super::band;
use crate::trace::TraceRow;

/// Belt vibration as a drives engineer measures it: the belt torque band-passed (zero phase,
/// [`band`]) to the belt's band and to each belt mode's, as RMS over named windows; the
/// inverter's own stress apart.
#[derive(Debug, Clone, Serialize)]
pub struct VibrationSummary {
    /// The belt's band, Hz: the belt modes Ω02 and Ω0 and the engine's second order during the
    /// run-up in it; the smooth run-up torque (below) and the inverter's chatter (above) out.
    pub band_hz: [f64; 2],
    /// The band of the free belt mode Ω0, ±20 %.
    pub omega0_band_hz: [f64; 2],
    /// The band of the crank-side mode Ω02, ±20 %.
    pub omega02_band_hz: [f64; 2],
    /// The windows, s: `start` (crank begin to release), `run_up` (to 95 % of the cranking
    /// speed), `speed_hold` (from there to the release), `after_release` (0.6 s), and
    /// `steady_idle` (1.1-2.1 s after the release, when the run is that long).
    pub windows: BTreeMap<String, [f64; 2]>,
    /// RMS of the belt torque in the belt band, per window, N m.
    pub belt_nm: BTreeMap<String, f64>,
    /// ... in the Ω0 band.
    pub belt_omega0_nm: BTreeMap<String, f64>,
    /// ... in the Ω02 band.
    pub belt_omega02_nm: BTreeMap<String, f64>,
    /// The inverter's torque above the belt band (> 40 Hz: what the belt does not carry), RMS
    /// per window, N m.
    pub bsg_torque_above_band_nm: BTreeMap<String, f64>,
    /// The inverter's torque in the belt band, RMS per window, N m: what it spends shaping the
    /// belt's motion (idle damping's effort after the release).
    pub bsg_torque_in_band_nm: BTreeMap<String, f64>,
    /// Fraction of the start window with the speed controller saturated.
    pub saturated_fraction_start: f64,
}

/// The belt band, Hz.
pub const BELT_BAND_HZ: [f64; 2] = [4.0, 40.0];

/// The vibration figures of a trace (evenly sampled).
pub fn summarize(
    trace: &[TraceRow],
    o0: f64,
    o02: f64,
    begin: f64,
    release: Option<f64>,
    hold_from: Option<f64>,
    end: f64,
) -> VibrationSummary {
    // A diverged run ends in non-finite values, which an FFT would spread over every sample:
    // the figures are of the trace up to its first non-finite row.
    let finite = trace
        .iter()
        .position(|r| !(r.belt_torque_nm.is_finite() && r.bsg_torque_nm.is_finite()))
        .unwrap_or(trace.len());
    let trace = &trace[..finite];
    let end = trace.last().map_or(begin, |r| r.t_s).min(end);
    let t: Vec<f64> = trace.iter().map(|r| r.t_s).collect();
    let dt = if t.len() > 1 {
        (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64
    } else {
        1.0
    };
    let belt: Vec<f64> = trace.iter().map(|r| r.belt_torque_nm).collect();
    let bsg: Vec<f64> = trace.iter().map(|r| r.bsg_torque_nm).collect();
    let (f0, f02) = (o0 / (2.0 * PI), o02 / (2.0 * PI));
    let b0 = [0.8 * f0, 1.2 * f0];
    let b02 = [0.8 * f02, 1.2 * f02];
    let mut planner = rustfft::FftPlanner::new();
    let belt_band = (BELT_BAND_HZ[0], BELT_BAND_HZ[1]);
    let [belt_bp, belt_0, belt_02]: [Vec<f64>; 3] = band::band_pass_many(
        &mut planner,
        &belt,
        dt,
        &[belt_band, (b0[0], b0[1]), (b02[0], b02[1])],
    )
    .try_into()
    .unwrap_or_else(|_| unreachable!("three bands in, three out"));
    let [bsg_hf, bsg_bp]: [Vec<f64>; 2] = band::band_pass_many(
        &mut planner,
        &bsg,
        dt,
        &[(BELT_BAND_HZ[1], f64::INFINITY), belt_band],
    )
    .try_into()
    .unwrap_or_else(|_| unreachable!("two bands in, two out"));
    let stop = release.unwrap_or(end);
    let mut windows = BTreeMap::new();
    windows.insert("start".to_string(), [begin, stop]);
    if let Some(h) = hold_from.filter(|&h| h < stop) {
        windows.insert("run_up".to_string(), [begin, h]);
        windows.insert("speed_hold".to_string(), [h, stop]);
    }
    if let Some(r) = release {
        windows.insert("after_release".to_string(), [r, (r + 0.6).min(end)]);
        if end >= r + 2.1 {
            windows.insert("steady_idle".to_string(), [r + 1.1, r + 2.1]);
        }
    }
    let per = |x: &[f64]| -> BTreeMap<String, f64> {
        windows
            .iter()
            .filter_map(|(k, w)| band::window_rms(&t, x, w[0], w[1]).map(|v| (k.clone(), v)))
            .collect()
    };
    let in_start: Vec<&TraceRow> = trace
        .iter()
        .filter(|r| r.t_s >= begin && r.t_s < stop)
        .collect();
    VibrationSummary {
        band_hz: BELT_BAND_HZ,
        omega0_band_hz: b0,
        omega02_band_hz: b02,
        belt_nm: per(&belt_bp),
        belt_omega0_nm: per(&belt_0),
        belt_omega02_nm: per(&belt_02),
        bsg_torque_above_band_nm: per(&bsg_hf),
        bsg_torque_in_band_nm: per(&bsg_bp),
        saturated_fraction_start: if in_start.is_empty() {
            0.0
        } else {
            in_start.iter().filter(|r| r.saturated).count() as f64 / in_start.len() as f64
        },
        windows,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic trace: belt torque = a smooth ramp + sinusoids at Ω02, Ω0 and 60 Hz (out of
    /// the belt band), BSG torque = a 150 Hz chatter. Each figure must be the RMS of its own
    /// sinusoids, to 2 %.
    #[test]
    fn recovers_known_sinusoids_per_band_and_window() {
        let (f02, f0) = (7.54, 21.4);
        let (o02, o0) = (2.0 * PI * f02, 2.0 * PI * f0);
        let dt = 5e-4;
        let trace: Vec<TraceRow> = (0..6400)
            .map(|k| {
                let t = k as f64 * dt;
                // Ω02 only for the first 1.6 s (well after the speed hold window), Ω0 throughout.
                let a02 = if t < 1.6 { 10.0 } else { 0.0 };
                TraceRow {
                    t_s: t,
                    belt_torque_nm: 50.0 * t
                        + a02 * (o02 * t).sin()
                        + 4.0 * (o0 * t + 0.4).sin()
                        + 30.0 * (2.0 * PI * 60.0 * t).sin(),
                    bsg_torque_nm: 12.0 + 20.0 * (2.0 * PI * 150.0 * t).sin(),
                    saturated: t < 0.25,
                    ..TraceRow::default()
                }
            })
            .collect();
        let v = summarize(&trace, o0, o02, 0.0, Some(1.0), Some(0.4), 3.2);
        let sine = |a: f64| a / 2f64.sqrt();
        let both = |a: f64, b: f64| (sine(a).powi(2) + sine(b).powi(2)).sqrt();
        let near = |got: f64, want: f64, what: &str| {
            assert!((got / want - 1.0).abs() < 0.02, "{what}: {got} vs {want}");
        };
        // The edges of the run (odd-reflection padding) are outside the checked windows.
        near(
            v.belt_nm["speed_hold"],
            both(10.0, 4.0),
            "belt band, speed hold",
        );
        near(v.belt_omega0_nm["speed_hold"], sine(4.0), "Ω0 band");
        near(v.belt_omega02_nm["speed_hold"], sine(10.0), "Ω02 band");
        near(
            v.belt_nm["steady_idle"],
            sine(4.0),
            "belt band, steady idle",
        );
        // A ±20 % band rings for about 1/bandwidth after a tone stops: 5 % left 0.5 s later.
        let gone = v.belt_omega02_nm["steady_idle"];
        assert!(gone < 0.05 * sine(10.0), "Ω02 after it stopped: {gone}");
        near(
            v.bsg_torque_above_band_nm["speed_hold"],
            sine(20.0),
            "inverter chatter",
        );
        assert_eq!(v.windows["steady_idle"], [2.1, 3.1]);
        assert!((v.saturated_fraction_start - 0.25).abs() < 1e-3);
    }
}
