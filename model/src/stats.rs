//! Percentiles of a process's own timings for its status: over a bounded window of its latest
//! samples (plan latency at the servo, the stages of a depth image in perception), or over its
//! whole run in fixed memory (the servo's cycle times, a thousand a second).

use std::collections::VecDeque;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The latest `capacity` samples of one figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    capacity: usize,
    samples: VecDeque<f64>,
    /// Samples taken over the window's life, beyond those kept.
    count: u64,
}

impl Window {
    /// A window of `capacity` samples (at least one).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            samples: VecDeque::new(),
            count: 0,
        }
    }

    /// Add a sample; a non-finite one is ignored (returns false).
    pub fn push(&mut self, sample: f64) -> bool {
        if !sample.is_finite() {
            return false;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back(sample);
        self.count += 1;
        true
    }

    /// The samples kept.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// p50, p99 and max of the kept samples (nearest rank), zeros when there are none.
    pub fn percentiles(&self) -> Percentiles {
        let mut sorted: Vec<f64> = self.samples.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| match sorted.len() {
            0 => 0.0,
            n => sorted[((n as f64 * q).ceil() as usize).clamp(1, n) - 1],
        };
        Percentiles {
            p50: at(0.5),
            p99: at(0.99),
            max: at(1.0),
            count: self.count,
        }
    }
}

/// A figure's p50, p99 and max over a window, and how many samples were ever taken.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub count: u64,
}

impl Percentiles {
    pub fn is_finite(&self) -> bool {
        [self.p50, self.p99, self.max].iter().all(|v| v.is_finite())
    }
}

/// Every sample of a run in buckets of `bucket` width from 0 up to `limit` (the ones above
/// counted apart): percentiles to a bucket's width, in fixed memory, however long the run.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    bucket: f64,
    counts: Vec<u64>,
    above: u64,
    count: u64,
    max: f64,
}

impl Histogram {
    /// Buckets of `bucket` (positive) up to `limit`.
    pub fn new(bucket: f64, limit: f64) -> Self {
        let bucket = if bucket > 0.0 { bucket } else { 1.0 };
        let n = (limit / bucket).ceil().clamp(1.0, 1e7) as usize;
        Self {
            bucket,
            counts: vec![0; n],
            above: 0,
            count: 0,
            max: 0.0,
        }
    }

    /// Add a sample; a negative or non-finite one is ignored (returns false).
    pub fn push(&mut self, sample: f64) -> bool {
        if !(sample.is_finite() && sample >= 0.0) {
            return false;
        }
        match self.counts.get_mut((sample / self.bucket) as usize) {
            Some(c) => *c += 1,
            None => self.above += 1,
        }
        self.count += 1;
        self.max = self.max.max(sample);
        true
    }

    /// p50 and p99 (nearest rank, as the upper edge of their bucket, at most the max) and the
    /// exact max; zeros when there are no samples. One pass over the buckets: the servo asks on
    /// its control thread.
    pub fn percentiles(&self) -> Percentiles {
        if self.count == 0 {
            return Percentiles::default();
        }
        let rank = |q: f64| ((self.count as f64 * q).ceil() as u64).max(1);
        let ranks = [rank(0.5), rank(0.99)];
        let mut found = [self.max; 2];
        let mut next = 0;
        let mut seen = 0;
        for (k, c) in self.counts.iter().enumerate() {
            seen += c;
            while next < 2 && seen >= ranks[next] {
                found[next] = ((k + 1) as f64 * self.bucket).min(self.max);
                next += 1;
            }
            if next == 2 {
                break;
            }
        }
        Percentiles {
            p50: found[0],
            p99: found[1],
            max: self.max,
            count: self.count,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_histogram_s_percentiles_are_its_samples_to_a_bucket() {
        let mut h = Histogram::new(1.0, 1000.0);
        assert_eq!(h.percentiles(), Percentiles::default());
        // 1000 samples 0.5, 1.5, ..., 999.5 and two beyond the limit.
        for k in 0..1000 {
            h.push(f64::from(k) + 0.5);
        }
        h.push(5000.0);
        h.push(2500.0);
        assert!(!h.push(f64::NAN) && !h.push(-1.0));
        let p = h.percentiles();
        // Of 1002, the 501st is 500.5 (bucket 500, upper edge 501), the 992nd 991.5.
        assert_eq!((p.p50, p.p99, p.max, p.count), (501.0, 992.0, 5000.0, 1002));
        // Everything beyond the limit: the max.
        let mut high = Histogram::new(1.0, 10.0);
        high.push(50.0);
        high.push(70.0);
        assert_eq!(
            (high.percentiles().p50, high.percentiles().max),
            (70.0, 70.0)
        );
    }

    #[test]
    fn nearest_rank_percentiles_of_the_latest_samples() {
        let mut w = Window::new(100);
        for k in 1..=100 {
            w.push(f64::from(k));
        }
        let p = w.percentiles();
        assert_eq!((p.p50, p.p99, p.max, p.count), (50.0, 99.0, 100.0, 100));
        // 50 more: the window holds 51..=150.
        for k in 101..=150 {
            w.push(f64::from(k));
        }
        let p = w.percentiles();
        assert_eq!((p.p50, p.p99, p.max, p.count), (100.0, 149.0, 150.0, 150));
    }

    #[test]
    fn empty_and_non_finite() {
        let mut w = Window::new(4);
        assert_eq!(w.percentiles(), Percentiles::default());
        assert!(!w.push(f64::NAN) && !w.push(f64::INFINITY));
        assert!(w.push(2.0));
        let p = w.percentiles();
        assert_eq!((p.p50, p.p99, p.max, p.count), (2.0, 2.0, 2.0, 1));
    }
}
