//! The arbiter's own time per step (observation received -> command handed to DDS) as a
//! histogram with logarithmic buckets: a fixed array, so recording a step allocates nothing
//! and costs a few instructions.
//!
//! Buckets: values below 16 ns are exact; above, each power of two is split into 16 buckets,
//! so a quantile is reported to within 1/16 (6.25 %) of the true value (the bucket's upper
//! bound, never above the largest value recorded). The range covers every `u64` nanosecond
//! count (584 years).

use std::time::Duration;

/// Sub-buckets per power of two, as a power of two.
const SUB_BITS: u32 = 4;
const SUB: usize = 1 << SUB_BITS;
/// Buckets for every u64: 16 exact ones, then 16 for each of the 60 octaves from 2^4 on.
const BUCKETS: usize = SUB * (64 - SUB_BITS as usize + 1);

/// A histogram of step times. See the module docs.
#[derive(Clone)]
pub struct StepTiming {
    counts: Box<[u64; BUCKETS]>,
    count: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl std::fmt::Debug for StepTiming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StepTiming")
            .field("count", &self.count)
            .field("max_ns", &self.max_ns)
            .finish_non_exhaustive()
    }
}

impl Default for StepTiming {
    fn default() -> Self {
        StepTiming::new()
    }
}

/// Quantiles of a [`StepTiming`] (each within 6.25 % of the true value, see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepTimes {
    pub count: u64,
    pub p50: Duration,
    pub p99: Duration,
    pub p999: Duration,
    pub max: Duration,
    pub mean: Duration,
}

fn bucket(ns: u64) -> usize {
    if ns < SUB as u64 {
        return ns as usize;
    }
    let msb = 63 - ns.leading_zeros(); // >= SUB_BITS
    let shift = msb - SUB_BITS;
    let sub = ((ns >> shift) as usize) & (SUB - 1);
    ((shift as usize + 1) << SUB_BITS) + sub
}

/// The largest value that falls in bucket `i`.
fn upper(i: usize) -> u64 {
    if i < SUB {
        return i as u64;
    }
    let shift = (i >> SUB_BITS) - 1;
    let sub = (i & (SUB - 1)) as u64;
    let lower = (SUB as u64 + sub) << shift;
    lower + ((1u64 << shift) - 1)
}

impl StepTiming {
    pub fn new() -> StepTiming {
        StepTiming {
            counts: Box::new([0; BUCKETS]),
            count: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    /// Records one step (no allocation).
    pub fn record(&mut self, d: Duration) {
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        self.counts[bucket(ns)] += 1;
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += u128::from(ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// The `q`-quantile (0 <= q <= 1): the upper bound of the bucket holding the
    /// `ceil(q * count)`-th smallest value, at most the maximum. `None` before the first step.
    pub fn quantile(&self, q: f64) -> Option<Duration> {
        if self.count == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Some(Duration::from_nanos(upper(i).min(self.max_ns)));
            }
        }
        Some(Duration::from_nanos(self.max_ns))
    }

    /// p50, p99, p99.9, max and mean; `None` before the first step.
    pub fn summary(&self) -> Option<StepTimes> {
        Some(StepTimes {
            count: self.count,
            p50: self.quantile(0.5)?,
            p99: self.quantile(0.99)?,
            p999: self.quantile(0.999)?,
            max: Duration::from_nanos(self.max_ns),
            mean: Duration::from_nanos((self.sum_ns / u128::from(self.count)) as u64),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_contiguous_and_cover_u64() {
        // Every bucket starts one after the previous one's upper bound.
        for i in 1..BUCKETS {
            assert_eq!(bucket(upper(i - 1) + 1), i, "bucket {i}");
            assert_eq!(bucket(upper(i)), i, "bucket {i}");
        }
        assert_eq!(bucket(u64::MAX), BUCKETS - 1);
        assert_eq!(upper(BUCKETS - 1), u64::MAX);
    }

    #[test]
    fn bucket_width_is_within_one_sixteenth() {
        for i in SUB..BUCKETS {
            let lo = upper(i - 1) + 1;
            let width = upper(i) - lo + 1;
            assert!(
                width as f64 <= lo as f64 / 16.0 + 1.0,
                "bucket {i}: {lo} +{width}"
            );
        }
    }

    #[test]
    fn quantiles_of_known_values() {
        let mut h = StepTiming::new();
        assert_eq!(h.summary(), None);
        // 1..=1000 us: p50 = 500 us, p99 = 990 us, p99.9 = 999 us, to 6.25 %.
        for us in 1..=1000u64 {
            h.record(Duration::from_micros(us));
        }
        let s = h.summary().unwrap();
        assert_eq!(s.count, 1000);
        let near = |d: Duration, want_us: f64| {
            let got = d.as_secs_f64() * 1e6;
            assert!(
                got >= want_us && got <= want_us * 1.0625,
                "{got} us for {want_us} us"
            );
        };
        near(s.p50, 500.0);
        near(s.p99, 990.0);
        near(s.p999, 999.0);
        assert_eq!(s.max, Duration::from_micros(1000));
        assert_eq!(s.mean, Duration::from_nanos(500_500));
    }

    #[test]
    fn one_slow_step_shows_in_the_tail_only() {
        let mut h = StepTiming::new();
        for _ in 0..999 {
            h.record(Duration::from_micros(20));
        }
        h.record(Duration::from_millis(40));
        let s = h.summary().unwrap();
        assert!(s.p50 >= Duration::from_micros(20) && s.p50 < Duration::from_micros(22));
        assert!(s.p99 < Duration::from_micros(22));
        assert!(s.p999 < Duration::from_micros(22));
        assert_eq!(s.max, Duration::from_millis(40));
        assert_eq!(h.quantile(1.0), Some(Duration::from_millis(40)));
    }

    #[test]
    fn small_values_are_exact_and_huge_ones_saturate() {
        let mut h = StepTiming::new();
        h.record(Duration::from_nanos(7));
        assert_eq!(h.quantile(0.5), Some(Duration::from_nanos(7)));
        h.record(Duration::MAX);
        assert_eq!(h.quantile(1.0), Some(Duration::from_nanos(u64::MAX)));
        assert_eq!(h.count(), 2);
    }
}
