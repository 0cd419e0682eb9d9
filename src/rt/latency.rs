//! Wake-up latency statistics without allocation in the cycle, and the loop's timing counters.

use serde::{Deserialize, Serialize};

/// Wake-up latency histogram: 1 µs bins to 20 ms, one overflow bin. Fixed size, no allocation
/// after construction.
#[derive(Clone)]
pub struct LatencyHistogram {
    /// Zeroed pages from the allocator (calloc), touched only where latencies fall: a run
    /// starts without writing 160 KB.
    bins: Box<[u64]>,
    n: u64,
    max_ns: i64,
    sum_ns: i128,
}

const HIST_BINS: usize = 20_000;

/// Summary of a histogram.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Default)]
pub struct LatencySummary {
    /// Samples.
    pub n: u64,
    /// Median, µs (bin resolution 1 µs).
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
        let bin = ((l / 1000) as usize).min(HIST_BINS);
        self.bins[bin] += 1;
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
                // Bin i holds [i, i+1) µs; report its upper edge (conservative), the max for
                // the overflow bin.
                return if i == HIST_BINS {
                    self.max_ns as f64 / 1e3
                } else {
                    ((i + 1) as f64).min(self.max_ns as f64 / 1e3)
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
}
