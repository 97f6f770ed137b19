//! Touchdown detection: a leg bears load when its screw currents stay above a threshold for a
//! number of consecutive cycles (debounce against current spikes while swinging).

/// One leg's detector.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TouchdownDetector {
    over: u32,
}

impl TouchdownDetector {
    /// Feed one cycle's screw currents (per mille of rated); true once the load has lasted
    /// `debounce_cycles` cycles.
    pub fn update(
        &mut self,
        currents_per_mille: &[f64; 3],
        threshold: f64,
        debounce_cycles: u32,
    ) -> bool {
        // The leg's load shows on all its screws; the largest magnitude is the robust measure.
        let load = currents_per_mille
            .iter()
            .fold(0.0f64, |a, c| a.max(c.abs()));
        if load >= threshold {
            self.over = self.over.saturating_add(1);
        } else {
            self.over = 0;
        }
        self.over >= debounce_cycles
    }

    /// Consecutive cycles, this one included, that the load has been over the threshold.
    pub fn loaded_cycles(&self) -> u32 {
        self.over
    }

    pub fn reset(&mut self) {
        self.over = 0;
    }
}

/// The last few cycles of something (newest last), to look back to the cycle in which a load
/// began.
#[derive(Debug, Clone)]
pub struct Recent<T> {
    items: std::collections::VecDeque<T>,
    capacity: usize,
}

impl<T: Copy> Recent<T> {
    pub fn new(capacity: usize) -> Self {
        Self {
            items: std::collections::VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
        }
    }

    pub fn push(&mut self, item: T) {
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        self.items.push_back(item);
    }

    /// The item `ago` cycles before the newest (0: the newest), if still kept.
    pub fn back(&self, ago: usize) -> Option<T> {
        let at = self.items.len().checked_sub(ago + 1)?;
        Some(self.items[at])
    }

    /// The oldest item kept.
    pub fn oldest(&self) -> Option<T> {
        self.items.front().copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touchdown_needs_the_load_to_last_and_spikes_do_not_count() {
        let mut d = TouchdownDetector::default();
        let (low, high) = ([10.0, 20.0, -5.0], [40.0, -160.0, 90.0]);
        assert!(!d.update(&high, 150.0, 3));
        assert!(!d.update(&high, 150.0, 3));
        assert!(!d.update(&low, 150.0, 3), "a spike of two cycles");
        assert!(!d.update(&high, 150.0, 3));
        assert!(!d.update(&high, 150.0, 3));
        assert!(d.update(&high, 150.0, 3));
        assert_eq!(
            d.loaded_cycles(),
            3,
            "the load began two cycles before this one"
        );
        d.reset();
        assert!(!d.update(&high, 150.0, 3));
    }
}
