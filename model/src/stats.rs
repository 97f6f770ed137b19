//! Percentiles of a process's own timings (plan latency at the servo, the stages of a depth
//! image in perception) over a bounded window of its latest samples, for its status.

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

#[cfg(test)]
mod tests {
    use super::*;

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
