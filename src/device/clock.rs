//! [`Clock`]: the time base of the device runtime (real, or sped up for tests and demos).
//!
//! Every duration in the runtime's configuration (simulated lidar rate, rail speed and
//! settle time, sequencer settle and timeouts, ETA) is in *clock seconds*. The real clock
//! runs at speed 1; [`Clock::scaled`] runs `speed` times faster than the wall clock, so a
//! test can capture a 10 Hz lidar over a slow rail in a fraction of a second without any
//! code path differing from the real one. Receive timestamps stay [`Instant`]s (wall time):
//! they order events across threads whatever the speed.

use std::time::{Duration, Instant};

/// A monotonic clock running at a fixed multiple of wall time. Cheap to copy and share.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Clock {
    start: Instant,
    /// Clock seconds per wall second, as a rational kept in thousandths to stay `Eq`.
    speed_milli: u64,
}

impl Default for Clock {
    fn default() -> Self {
        Self::real()
    }
}

impl Clock {
    /// The wall clock (speed 1).
    #[must_use]
    pub fn real() -> Self {
        Self {
            start: Instant::now(),
            speed_milli: 1000,
        }
    }

    /// A clock running `speed` times faster than the wall clock. `speed` is clamped to
    /// [0.001, 10⁶]; a non-finite value gives speed 1.
    #[must_use]
    pub fn scaled(speed: f64) -> Self {
        let speed = if speed.is_finite() {
            speed.clamp(0.001, 1.0e6)
        } else {
            1.0
        };
        Self {
            start: Instant::now(),
            speed_milli: (speed * 1000.0).round() as u64,
        }
    }

    /// Clock seconds per wall second.
    #[must_use]
    pub fn speed(&self) -> f64 {
        self.speed_milli as f64 / 1000.0
    }

    /// Clock seconds since the clock was made.
    #[must_use]
    pub fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.speed()
    }

    /// The wall duration of `clock_s` clock seconds (zero for negative or non-finite input).
    #[must_use]
    pub fn wall(&self, clock_s: f64) -> Duration {
        Duration::try_from_secs_f64(clock_s / self.speed()).unwrap_or(Duration::ZERO)
    }

    /// Clock seconds of a wall duration.
    #[must_use]
    pub fn clock_s(&self, wall: Duration) -> f64 {
        wall.as_secs_f64() * self.speed()
    }

    /// The clock time of a wall instant, s (negative for an instant before the clock was
    /// made).
    #[must_use]
    pub fn at_s(&self, instant: Instant) -> f64 {
        match instant.checked_duration_since(self.start) {
            Some(d) => self.clock_s(d),
            None => -self.clock_s(self.start.duration_since(instant)),
        }
    }

    /// Sleeps for `clock_s` clock seconds (returns at once for 0 or less).
    pub fn sleep_s(&self, clock_s: f64) {
        let d = self.wall(clock_s);
        if !d.is_zero() {
            std::thread::sleep(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_clock_runs_faster() {
        let c = Clock::scaled(100.0);
        assert_eq!(c.speed(), 100.0);
        assert_eq!(c.wall(1.0), Duration::from_millis(10));
        assert_eq!(c.wall(-1.0), Duration::ZERO);
        assert_eq!(c.wall(f64::NAN), Duration::ZERO);
        let t0 = c.now_s();
        c.sleep_s(2.0); // 20 ms of wall time
        let dt = c.now_s() - t0;
        assert!(dt >= 2.0, "{dt} >= 2?");
        assert_eq!(Clock::scaled(f64::INFINITY).speed(), 1.0);
        assert_eq!(Clock::real().speed(), 1.0);
    }
}
