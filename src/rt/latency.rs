//! Wake-up latency statistics without allocation in the cycle, and the loop's timing counters.

use serde::{Deserialize, Serialize};

/// Wake-up latency histogram, log-linear as HdrHistogram's: 1 µs bins below 256 µs, then 128
/// bins per octave (each at most 1/128 of its value wide) to 2.1 s, one overflow bin. 15 KB,
/// fixed size, no allocation after construction. (It was 20 000 bins of 1 µs: 160 KB zeroed
/// per loop (calloc zeroes a chunk the heap hands back) and scanned three times for the
/// quantiles, in the profile 6 % of an offline run's loop.)
#[derive(Clone)]
pub struct LatencyHistogram {
    bins: Box<[u64]>,
    n: u64,
    max_ns: i64,
    sum_ns: i128,
}

/// Bins of 1 µs below `SUB` µs, and `SUB` bins in each octave above.
const SUB_BITS: u32 = 7;
const SUB: u64 = 1 << SUB_BITS;
/// Octaves above the linear part: to 2^(SUB_BITS + OCTAVES) µs ≈ 2.1 s.
const OCTAVES: u32 = 14;
const HIST_BINS: usize = (SUB as usize) * (OCTAVES as usize + 1);

/// The bin of `us` microseconds (`HIST_BINS`: overflow).
fn bin_of(us: u64) -> usize {
    if us < SUB {
        return us as usize;
    }
    let k = 63 - us.leading_zeros(); // floor(log2 us) >= SUB_BITS
    let octave = k - SUB_BITS;
    if octave >= OCTAVES {
        return HIST_BINS;
    }
    let sub = (us >> octave) - SUB; // 0..SUB
    (SUB as usize) * (octave as usize + 1) + sub as usize
}

/// The upper edge of bin `i` (not the overflow bin), µs.
fn upper_edge_us(i: usize) -> f64 {
    let sub = SUB as usize;
    if i < sub {
        return (i + 1) as f64;
    }
    let octave = (i / sub - 1) as u32;
    let start = (SUB + (i % sub) as u64) << octave;
    (start + (1 << octave)) as f64
}

/// Summary of a histogram.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Default)]
pub struct LatencySummary {
    /// Samples.
    pub n: u64,
    /// Median, µs (bin resolution 1 µs below 256 µs, at most 1/128 of the value above).
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            bins: vec![0; HIST_BINS + 1].into_boxed_slice(),
            n: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }
}

impl LatencyHistogram {
    /// Adds one latency (negative values count as 0).
    #[inline]
    pub fn add(&mut self, latency_ns: i64) {
        let l = latency_ns.max(0);
        self.bins[bin_of((l / 1000) as u64)] += 1;
        self.n += 1;
        self.max_ns = self.max_ns.max(l);
        self.sum_ns += i128::from(l);
    }

    fn quantile_us(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let target = ((q * self.n as f64).ceil() as u64).clamp(1, self.n);
        let mut acc = 0;
        for (i, &c) in self.bins.iter().enumerate() {
            acc += c;
            if acc >= target {
                // Report the bin's upper edge (conservative), never above the max; the max for
                // the overflow bin.
                let max_us = self.max_ns as f64 / 1e3;
                return if i == HIST_BINS {
                    max_us
                } else {
                    upper_edge_us(i).min(max_us)
                };
            }
        }
        self.max_ns as f64 / 1e3
    }

    /// p50/p99/p99.9/max/mean.
    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            n: self.n,
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_ns as f64 / 1e3,
            mean_us: if self.n > 0 {
                self.sum_ns as f64 / self.n as f64 / 1e3
            } else {
                0.0
            },
        }
    }
}

/// Timing of a fixed-rate loop.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct LoopTiming {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles whose work ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped because of overruns (the loop never runs cycles in a burst).
    pub missed_deadlines: u64,
    /// Longest work time in a cycle, µs.
    pub max_work_us: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles() {
        let mut h = LatencyHistogram::default();
        for us in 1..=100 {
            h.add(us * 1000 - 500);
        }
        let s = h.summary();
        assert_eq!(s.n, 100);
        assert_eq!(s.p50_us, 50.0);
        assert_eq!(s.p99_us, 99.0);
        assert!((s.max_us - 99.5).abs() < 1e-9);
        h.add(1_000_000_000);
        assert_eq!(h.summary().max_us, 1e6);
    }

    /// Every bin holds the values it claims, edge to edge, and the quantiles of a wide spread
    /// of latencies (1 µs to 2 s, the top of the bins) are the exact order statistics' within the bin width: at most
    /// 1 µs below 128 µs, 1/128 of the value above, never below it (the upper edge is reported).
    #[test]
    fn log_linear_bins_bound_the_exact_quantiles() {
        for us in 0..(1u64 << 22) {
            let b = bin_of(us);
            if b < HIST_BINS {
                assert!((us as f64) < upper_edge_us(b), "{us} above bin {b}");
                assert!(
                    b == 0 || us as f64 >= upper_edge_us(b - 1),
                    "{us} below bin {b}"
                );
            } else {
                assert!(us >= SUB << OCTAVES);
            }
        }
        let mut h = LatencyHistogram::default();
        let mut v: Vec<i64> = Vec::new();
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        for _ in 0..100_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            // Log-uniform from 1 µs to ~1.96 s.
            let e = (state >> 11) as f64 / (1u64 << 53) as f64 * 20.9;
            let ns = (1000.0 * e.exp2()) as i64;
            v.push(ns);
            h.add(ns);
        }
        v.sort_unstable();
        let s = h.summary();
        for (q, got) in [(0.5, s.p50_us), (0.99, s.p99_us), (0.999, s.p999_us)] {
            let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
            let exact = v[k] as f64 / 1e3;
            let width = if exact < 128.0 { 1.0 } else { exact / 128.0 };
            assert!(
                got >= exact && got <= exact + width + 1e-9,
                "q {q}: {got} vs {exact}"
            );
        }
        assert_eq!(s.max_us, *v.last().unwrap() as f64 / 1e3);
        // Past the bins: the overflow bin, whose quantile is the max; the largest i64 too.
        let mut h = LatencyHistogram::default();
        h.add(3_000_000_000);
        assert_eq!(h.summary().p50_us, 3e6);
        h.add(i64::MAX);
        let s = h.summary();
        assert_eq!((s.n, s.max_us), (2, i64::MAX as f64 / 1e3));
        assert_eq!(s.p999_us, s.max_us);
    }
}
