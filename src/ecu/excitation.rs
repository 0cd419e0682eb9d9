//! Torque excitation for identifying the belt through the inverter (`[ecu.identify]`): a
//! multisine, a logarithmic chirp or a PRBS, added to the ECU's torque request once the engine
//! idles. Pure: the value is a function of the time since the excitation began; the ECU clamps
//! the sum to its torque limit and, on real hardware, the node's arming envelope bounds it again.
//!
//! - `multisine`: every frequency of the period's grid (k / period_s) in [f_min, f_max] with
//!   equal amplitude and Schroeder phases (a low crest factor), scaled so that the peak over a
//!   period is `amplitude_nm`; periodic, so whole periods leave no leakage.
//! - `chirp`: f_min → f_max logarithmically over the excitation, amplitude `amplitude_nm`.
//! - `prbs`: a maximum-length 2^n − 1 sequence (an LFSR from `seed`) of ±`amplitude_nm`, one bit
//!   per `1 / (2.5 f_max)` (its spectrum is flat to within 3 dB up to about f_max), held.

use serde::{Deserialize, Serialize};

/// The signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Signal {
    /// Schroeder-phased multisine.
    Multisine,
    /// Logarithmic sweep.
    Chirp,
    /// Pseudo-random binary sequence.
    Prbs,
}

/// `[ecu.identify]`: the excitation the ECU adds once the engine idles.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(from = "RawIdentifyConfig")]
pub struct IdentifyConfig {
    /// The signal.
    pub signal: Signal,
    /// Peak torque of the excitation (N m at the BSG).
    pub amplitude_nm: f64,
    /// Lowest frequency excited.
    pub f_min_hz: f64,
    /// Highest frequency excited.
    pub f_max_hz: f64,
    /// Length of the excitation.
    pub duration_s: f64,
    /// Wait after the release before it begins (the release's transient settles).
    pub settle_s: f64,
    /// Multisine period (its frequency grid is 1 / period); the analysis' segment length
    /// (default by signal: [`default_period`]).
    pub period_s: f64,
    /// PRBS: the LFSR's seed (non-zero).
    pub seed: u32,
}

/// `[ecu.identify]` as written: `period_s` defaults by signal.
#[derive(Deserialize)]
#[serde(deny_unknown_fields, expecting = "an [ecu.identify] table")]
struct RawIdentifyConfig {
    signal: Signal,
    amplitude_nm: f64,
    f_min_hz: f64,
    f_max_hz: f64,
    duration_s: f64,
    #[serde(default = "default_settle")]
    settle_s: f64,
    period_s: Option<f64>,
    #[serde(default = "default_seed")]
    seed: u32,
}

impl From<RawIdentifyConfig> for IdentifyConfig {
    fn from(r: RawIdentifyConfig) -> Self {
        IdentifyConfig {
            signal: r.signal,
            amplitude_nm: r.amplitude_nm,
            f_min_hz: r.f_min_hz,
            f_max_hz: r.f_max_hz,
            duration_s: r.duration_s,
            settle_s: r.settle_s,
            period_s: r.period_s.unwrap_or(default_period(r.signal)),
            seed: r.seed,
        }
    }
}

fn default_settle() -> f64 {
    1.0
}

/// The analysis' segment when `period_s` is not given: the multisine's 2 s period; 4 s for the
/// sweep and the PRBS, which are not periodic in a segment: a segment's speed then carries the
/// response to the torque of the one before, and the belt mode (half-power width about 0.4 Hz on
/// the stiffer belt, ringing for about a second) smeared over 0.5 Hz bins reads its damping
/// high (measured on the stiffer belt at 1000 rpm: PRBS +15 % with 2 s, +5 % with 4 s; chirp
/// at 2 N m +22 % and +11 %).
pub fn default_period(signal: Signal) -> f64 {
    match signal {
        Signal::Multisine => 2.0,
        Signal::Chirp | Signal::Prbs => 4.0,
    }
}
fn default_seed() -> u32 {
    0x5A5A
}

impl IdentifyConfig {
    /// Range checks.
    pub fn validate(&self, v: &mut crate::validate::Validator) {
        v.pos("ecu.identify.amplitude_nm", self.amplitude_nm);
        v.pos("ecu.identify.f_min_hz", self.f_min_hz);
        v.pos("ecu.identify.duration_s", self.duration_s);
        v.non_neg("ecu.identify.settle_s", self.settle_s);
        v.pos("ecu.identify.period_s", self.period_s);
        if self.f_max_hz <= self.f_min_hz {
            v.fail(
                "ecu.identify.f_max_hz",
                format!(
                    "{} Hz must be above ecu.identify.f_min_hz ({} Hz)",
                    self.f_max_hz, self.f_min_hz
                ),
            );
        }
        if self.duration_s < self.period_s {
            v.fail(
                "ecu.identify.duration_s",
                format!(
                    "{} s must hold at least one ecu.identify.period_s ({} s{})",
                    self.duration_s,
                    self.period_s,
                    if self.period_s == default_period(self.signal) {
                        ", the default for this signal"
                    } else {
                        ""
                    }
                ),
            );
        }
        if self.f_min_hz * self.period_s < 1.0 {
            v.fail(
                "ecu.identify.f_min_hz",
                format!(
                    "{} Hz is below the resolution 1 / period_s = {} Hz",
                    self.f_min_hz,
                    1.0 / self.period_s
                ),
            );
        }
        if self.seed == 0 {
            v.fail(
                "ecu.identify.seed",
                "an LFSR seed must be non-zero".to_string(),
            );
        }
    }
}

/// The excitation of one run.
#[derive(Debug, Clone)]
pub struct Excitation {
    cfg: IdentifyConfig,
    /// Multisine: (angular frequency, phase), and the scale to the peak.
    tones: Vec<(f64, f64)>,
    scale: f64,
    /// PRBS bits (±1) and the bit period.
    bits: Vec<f64>,
    bit_s: f64,
}

impl Excitation {
    /// The excitation `cfg` describes.
    pub fn new(cfg: &IdentifyConfig) -> Self {
        let mut x = Excitation {
            cfg: cfg.clone(),
            tones: Vec::new(),
            scale: 1.0,
            bits: Vec::new(),
            bit_s: 1.0 / (2.5 * cfg.f_max_hz),
        };
        match cfg.signal {
            Signal::Multisine => {
                let k0 = (cfg.f_min_hz * cfg.period_s).ceil().max(1.0) as u64;
                let k1 = (cfg.f_max_hz * cfg.period_s).floor() as u64;
                let n = (k1.saturating_sub(k0) + 1) as f64;
                x.tones = (k0..=k1)
                    .enumerate()
                    .map(|(i, k)| {
                        let i = i as f64 + 1.0;
                        // Schroeder: phi_i = -pi i (i - 1) / n.
                        (
                            2.0 * std::f64::consts::PI * k as f64 / cfg.period_s,
                            -std::f64::consts::PI * i * (i - 1.0) / n,
                        )
                    })
                    .collect();
                // The peak over one period, on a fine grid.
                let m = 20_000;
                let peak = (0..m)
                    .map(|j| x.raw_multisine(cfg.period_s * j as f64 / m as f64).abs())
                    .fold(0.0, f64::max);
                x.scale = if peak > 0.0 { 1.0 / peak } else { 0.0 };
            }
            Signal::Prbs => {
                // A maximal 2^15 - 1 sequence (x^15 + x^14 + 1), or shorter if the excitation is.
                let n = ((cfg.duration_s / x.bit_s).ceil() as usize).clamp(1, (1 << 15) - 1);
                let mut r: u32 = cfg.seed & 0x7FFF;
                if r == 0 {
                    r = 1;
                }
                x.bits = (0..n)
                    .map(|_| {
                        let b = ((r >> 14) ^ (r >> 13)) & 1;
                        r = ((r << 1) | b) & 0x7FFF;
                        if b == 1 {
                            1.0
                        } else {
                            -1.0
                        }
                    })
                    .collect();
            }
            Signal::Chirp => {}
        }
        x
    }

    fn raw_multisine(&self, t: f64) -> f64 {
        self.tones.iter().map(|&(w, p)| (w * t + p).cos()).sum()
    }

    /// The configuration.
    pub fn config(&self) -> &IdentifyConfig {
        &self.cfg
    }

    /// The torque at `t_s` after the excitation began (0 outside it).
    pub fn value_nm(&self, t_s: f64) -> f64 {
        let c = &self.cfg;
        if !(0.0..c.duration_s).contains(&t_s) {
            return 0.0;
        }
        c.amplitude_nm
            * match c.signal {
                Signal::Multisine => self.scale * self.raw_multisine(t_s),
                Signal::Chirp => {
                    // Phase of a log sweep: 2 pi f0 T / ln(f1/f0) (exp(t ln(f1/f0) / T) - 1).
                    let k = (c.f_max_hz / c.f_min_hz).ln() / c.duration_s;
                    (2.0 * std::f64::consts::PI * c.f_min_hz / k * ((k * t_s).exp() - 1.0)).sin()
                }
                Signal::Prbs => {
                    let i = (t_s / self.bit_s) as usize;
                    self.bits
                        .get(i % self.bits.len().max(1))
                        .copied()
                        .unwrap_or(0.0)
                }
            }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `period_s` defaults by signal when it is not written, and is kept when it is; a key the
    /// table does not have is refused by name.
    #[test]
    fn the_segment_defaults_by_signal_and_unknown_keys_are_refused() {
        let table = |signal: &str, extra: &str| {
            format!(
                "signal = \"{signal}\"\namplitude_nm = 2.0\nf_min_hz = 2.0\nf_max_hz = 40.0\nduration_s = 20.0\n{extra}"
            )
        };
        for (signal, want) in [("multisine", 2.0), ("chirp", 4.0), ("prbs", 4.0)] {
            let c: IdentifyConfig = toml::from_str(&table(signal, "")).unwrap();
            assert_eq!(c.period_s, want, "{signal}");
            let c: IdentifyConfig = toml::from_str(&table(signal, "period_s = 5.0")).unwrap();
            assert_eq!(c.period_s, 5.0, "{signal}");
        }
        let e = toml::from_str::<IdentifyConfig>(&table("chirp", "periodd_s = 3.0"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `periodd_s`"), "{e}");
    }

    fn cfg(signal: Signal) -> IdentifyConfig {
        IdentifyConfig {
            signal,
            amplitude_nm: 5.0,
            f_min_hz: 2.0,
            f_max_hz: 40.0,
            duration_s: 10.0,
            settle_s: 1.0,
            period_s: 2.0,
            seed: 0x5A5A,
        }
    }

    #[test]
    fn each_signal_stays_within_its_amplitude_and_excites_its_band() {
        for s in [Signal::Multisine, Signal::Chirp, Signal::Prbs] {
            let x = Excitation::new(&cfg(s));
            let v: Vec<f64> = (0..10_000).map(|k| x.value_nm(k as f64 * 1e-3)).collect();
            let peak = v.iter().fold(0.0f64, |a, b| a.max(b.abs()));
            assert!(peak <= 5.0 + 1e-9 && peak > 4.0, "{s:?}: peak {peak}");
            assert_eq!(x.value_nm(10.0), 0.0);
            assert_eq!(x.value_nm(-0.1), 0.0);
        }
        // The multisine's tones: 2.0, 2.5, ... 40 Hz on the 0.5 Hz grid, a period of 2 s.
        let x = Excitation::new(&cfg(Signal::Multisine));
        assert_eq!(x.tones.len(), 77);
        assert!((x.value_nm(0.3) - x.value_nm(2.3)).abs() < 1e-9);
        // Schroeder phases keep the crest factor low (77 equal cosines in phase would be 8.8x
        // their RMS; Schroeder's is near 1.5-2).
        let v: Vec<f64> = (0..2000).map(|k| x.value_nm(k as f64 * 1e-3)).collect();
        let rms = (v.iter().map(|a| a * a).sum::<f64>() / v.len() as f64).sqrt();
        assert!(5.0 / rms < 2.2, "crest factor {}", 5.0 / rms);
    }
}
