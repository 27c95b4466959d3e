//! How the simulated rail's position reports reach the host: late, with jitter, some lost.
//!
//! A report describes the true position at the instant t the controller measured it and is
//! stamped on receipt at s = t + τ + j, τ = [`SimRigConfig::time_offset_s`] the mean
//! latency and j a zero-mean Gaussian jitter of σ = [`SimRigConfig::report_jitter_s`],
//! clamped to ±0.4 report periods so consecutive reports of one stream keep their order.
//! This is the convention of the session format ("Continuous motion"): the rail position
//! of a lidar return stamped t (the lidar stamps true time) is the track interpolated at
//! t + τ. The jitter is symmetric, not one-sided, so that τ is exactly the mean latency a
//! solver recovers (any constant part of a real, one-sided latency belongs to τ).
//! A report is lost with probability [`SimRigConfig::report_drop_prob`], except the one
//! that ends a move (the controller always sees its Idle report).
//!
//! Every report draws the same two numbers (a normal, a uniform) from its own seeded
//! stream in measurement order, so the reports are a function of the seed and the
//! measurement instants only, however the caller's steps are spaced.
//!
//! [`SimRigConfig::time_offset_s`]: super::SimRigConfig::time_offset_s
//! [`SimRigConfig::report_jitter_s`]: super::SimRigConfig::report_jitter_s
//! [`SimRigConfig::report_drop_prob`]: super::SimRigConfig::report_drop_prob

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rand_distr::StandardNormal;

/// Largest jitter, in report periods (keeps the stamps of one stream increasing).
const MAX_JITTER_PERIODS: f64 = 0.4;

/// The report latency model (see the module docs).
#[derive(Debug, Clone)]
pub(super) struct Latency {
    offset_s: f64,
    jitter_s: f64,
    drop_prob: f64,
    rng: ChaCha20Rng,
    dropped: u64,
}

impl Latency {
    /// The model with mean latency `offset_s`, jitter σ `jitter_s` and loss probability
    /// `drop_prob`, its randomness drawn from `seed`.
    pub fn new(offset_s: f64, jitter_s: f64, drop_prob: f64, seed: u64) -> Self {
        Self {
            offset_s,
            jitter_s,
            drop_prob,
            rng: ChaCha20Rng::seed_from_u64(seed),
            dropped: 0,
        }
    }

    /// The receipt stamp of a report measured at `true_s` in a stream of one report per
    /// `period_s`, or `None` when it is lost (only a `droppable` one can be).
    pub fn stamp(&mut self, true_s: f64, period_s: f64, droppable: bool) -> Option<f64> {
        let z: f64 = self.rng.sample(StandardNormal);
        let u: f64 = self.rng.random();
        if droppable && u < self.drop_prob {
            self.dropped += 1;
            return None;
        }
        let max = MAX_JITTER_PERIODS * period_s;
        Some(true_s + self.offset_s + (z * self.jitter_s).clamp(-max, max))
    }

    /// Reports lost so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Items waiting for their delivery time, delivered in time order (equal times in the
/// order pushed).
#[derive(Debug, Clone)]
pub(super) struct Outbox<T> {
    queue: VecDeque<(f64, T)>,
}

impl<T> Default for Outbox<T> {
    fn default() -> Self {
        Self {
            queue: VecDeque::new(),
        }
    }
}

impl<T> Outbox<T> {
    /// Queues `item` for delivery at `due_s`.
    pub fn push(&mut self, due_s: f64, item: T) {
        let i = self.queue.partition_point(|(t, _)| *t <= due_s);
        self.queue.insert(i, (due_s, item));
    }

    /// The next item due at or before `now_s`.
    pub fn pop_due(&mut self, now_s: f64) -> Option<T> {
        if self.queue.front().is_some_and(|(t, _)| *t <= now_s) {
            self.queue.pop_front().map(|(_, item)| item)
        } else {
            None
        }
    }

    /// When the next item is due.
    pub fn next_due_s(&self) -> Option<f64> {
        self.queue.front().map(|(t, _)| *t)
    }

    /// Forgets everything queued (the link is gone).
    pub fn clear(&mut self) {
        self.queue.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_are_late_by_the_offset_with_bounded_symmetric_jitter() {
        let mut l = Latency::new(0.02, 0.001, 0.0, 5);
        let n = 20_000;
        let jitter: Vec<f64> = (0..n)
            .map(|k| {
                let t = f64::from(k) * 0.05;
                l.stamp(t, 0.05, true).unwrap() - t - 0.02
            })
            .collect();
        let mean = jitter.iter().sum::<f64>() / f64::from(n);
        let sd = (jitter.iter().map(|j| (j - mean).powi(2)).sum::<f64>() / f64::from(n)).sqrt();
        // Mean 0 within 4 standard errors; σ within 3 %.
        assert!(mean.abs() < 4.0 * 0.001 / f64::from(n).sqrt(), "{mean}");
        assert!((sd / 0.001 - 1.0).abs() < 0.03, "{sd}");
        assert!(jitter.iter().any(|j| *j < 0.0) && jitter.iter().any(|j| *j > 0.0));
        // A wide jitter is clamped to 0.4 periods.
        let mut wide = Latency::new(0.0, 1.0, 0.0, 5);
        for k in 0..1000 {
            let j = wide.stamp(f64::from(k), 0.05, true).unwrap() - f64::from(k);
            assert!(j.abs() <= 0.02 + 1e-12, "{j}");
        }
    }

    #[test]
    fn the_outbox_delivers_in_time_order() {
        let mut o = Outbox::default();
        o.push(2.0, "b");
        o.push(1.0, "a");
        o.push(2.0, "c");
        assert_eq!(o.next_due_s(), Some(1.0));
        assert_eq!(o.pop_due(0.5), None);
        assert_eq!(o.pop_due(5.0), Some("a"));
        assert_eq!(o.pop_due(5.0), Some("b"));
        assert_eq!(o.pop_due(5.0), Some("c"));
        assert_eq!(o.pop_due(5.0), None);
        o.push(1.0, "d");
        o.clear();
        assert_eq!(o.next_due_s(), None);
    }
}
