//! Real-time loop primitives: the monotonic clock, absolute-deadline sleep, wake-up latency
//! statistics without allocation, and the optional real-time settings of a process.
//!
//! The cycle itself never allocates, locks or logs: [`LatencyHistogram`] is a fixed array, and
//! whatever leaves the loop goes through a lock-free ring (rtrb) to a non-real-time thread.

use serde::Serialize;

/// Nanoseconds on CLOCK_MONOTONIC (the same clock for every process on the host).
pub fn now_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (clock_nanosleep with
/// TIMER_ABSTIME; restarted on EINTR, so a signal does not shorten the cycle).
pub fn sleep_until_ns(deadline_ns: i64) {
    let ts = libc::timespec {
        tv_sec: deadline_ns.div_euclid(1_000_000_000),
        tv_nsec: deadline_ns.rem_euclid(1_000_000_000),
    };
    loop {
        // SAFETY: plain syscall with a valid timespec; the remainder pointer may be null.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            break;
        }
    }
}

/// Wake-up latency histogram: 1 µs bins to 20 ms, one overflow bin. Fixed size, no allocation
/// after construction.
#[derive(Clone)]
pub struct LatencyHistogram {
    bins: Box<[u64; HIST_BINS + 1]>,
    n: u64,
    max_ns: i64,
    sum_ns: i128,
}

const HIST_BINS: usize = 20_000;

/// Summary of a histogram.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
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
            bins: Box::new([0; HIST_BINS + 1]),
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
                    (i + 1) as f64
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
#[derive(Debug, Clone, Copy, Default, Serialize)]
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

/// A fixed-rate schedule on absolute deadlines: `start + k·period`.
pub struct Schedule {
    start_ns: i64,
    period_ns: i64,
    k: i64,
    /// Wake-up latency.
    pub latency: LatencyHistogram,
    /// Overruns and misses.
    pub timing: LoopTiming,
}

impl Schedule {
    /// A schedule starting at `start_ns` (CLOCK_MONOTONIC).
    pub fn new(start_ns: i64, period_ns: i64) -> Self {
        Schedule {
            start_ns,
            period_ns: period_ns.max(1),
            k: 0,
            latency: LatencyHistogram::default(),
            timing: LoopTiming::default(),
        }
    }

    /// Sleeps until the next deadline; returns (cycle index, deadline in ns since start).
    pub fn wait(&mut self) -> (i64, i64) {
        let deadline = self.start_ns + self.k * self.period_ns;
        sleep_until_ns(deadline);
        self.latency.add(now_ns() - deadline);
        (self.k, self.k * self.period_ns)
    }

    /// Ends a cycle: counts an overrun if the work passed the next deadline, and moves to the
    /// first deadline still ahead.
    pub fn done(&mut self) {
        let now = now_ns();
        let this = self.start_ns + self.k * self.period_ns;
        self.timing.cycles += 1;
        self.timing.max_work_us = self.timing.max_work_us.max((now - this) as f64 / 1e3);
        self.k += 1;
        let next = self.start_ns + self.k * self.period_ns;
        if now > next {
            self.timing.overruns += 1;
            let skip = (now - next) / self.period_ns + 1;
            self.timing.missed_deadlines += skip as u64;
            self.k += skip;
        }
    }
}

/// Optional real-time settings of a process (`[rt]` in the scenario, or command-line flags).
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// SCHED_FIFO priority (1..99); none: the default scheduler.
    pub fifo_priority: Option<i32>,
    /// Lock all memory (mlockall) so the loop never page-faults.
    pub mlockall: bool,
    /// Pin the loop thread to this CPU.
    pub cpu: Option<usize>,
    /// Hold /dev/cpu_dma_latency at this many µs while the process runs (0 keeps the CPUs out
    /// of deep idle states, as cyclictest does by default).
    pub cpu_dma_latency_us: Option<i32>,
}

/// The open /dev/cpu_dma_latency: the request holds while the file is open.
static DMA_LATENCY: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

/// What applying the settings did: each item either applied or a warning (no privilege).
pub fn apply(settings: &RtSettings) -> Vec<String> {
    let mut warnings = Vec::new();
    if let Some(us) = settings.cpu_dma_latency_us {
        use std::io::Write;
        let r = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .and_then(|mut f| f.write_all(&us.to_ne_bytes()).map(|_| f));
        match r {
            Ok(f) => {
                let _ = DMA_LATENCY.set(f);
            }
            Err(e) => warnings.push(format!(
                "/dev/cpu_dma_latency {us} us failed ({e}); carrying on"
            )),
        }
    }
    if settings.mlockall {
        // SAFETY: mlockall has no memory-safety preconditions.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            warnings.push(format!(
                "mlockall failed ({}); carrying on unlocked",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(cpu) = settings.cpu {
        // SAFETY: cpu_set_t is plain data; CPU_SET indexes within it for cpu < CPU_SETSIZE.
        let r = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            } else {
                -1
            }
        };
        if r != 0 {
            warnings.push(format!(
                "CPU affinity {cpu} failed ({}); carrying on unpinned",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(p) = settings.fifo_priority {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: plain syscall on the calling thread with a valid sched_param.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            warnings.push(format!(
                "SCHED_FIFO priority {p} failed ({}); carrying on with the default scheduler",
                std::io::Error::last_os_error()
            ));
        }
    }
    warnings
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

    #[test]
    fn schedule_counts_overruns_and_skips_without_bursting() {
        let period = 2_000_000; // 2 ms
        let mut s = Schedule::new(now_ns(), period);
        s.wait();
        s.done();
        s.wait();
        std::thread::sleep(std::time::Duration::from_millis(7));
        s.done();
        assert_eq!(s.timing.overruns, 1);
        assert!(s.timing.missed_deadlines >= 2);
        let (k, _) = s.wait();
        assert!(
            k >= 4,
            "resumed at the first deadline ahead, not in a burst: {k}"
        );
    }
}
