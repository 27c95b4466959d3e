//! The simulated carriage's true motion over time, kept as a short history of commanded
//! segments so the lidar and the rail's position reports can ask where the carriage was
//! at any recent instant (a revolution is synthesised at its end, a report a little after
//! the instant it describes).
//!
//! Each segment is a rest-to-rest [`Trapezoid`] from `from_mm` to `to_mm` started at
//! `t0_s`, or a feed hold (at rest at `from_mm` from `t0_s`, the carriage stopped there at
//! once). The segment in force at t is the last one started at or before t. A stop (what
//! starts the sway) is the end of a move or the start of a hold.

use std::collections::VecDeque;

use crate::sim::trapezoid::Trapezoid;

/// Segments kept: far more than a revolution's or a report's look-back ever needs.
const HISTORY: usize = 64;

/// One commanded piece of the carriage's motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Segment {
    /// Position at `t0_s`, mm.
    pub from_mm: f64,
    /// Where the segment ends (equal to `from_mm` at rest), mm.
    pub to_mm: f64,
    /// Clock time the segment starts, s.
    pub t0_s: f64,
    /// The move's profile over |to − from|.
    profile: Trapezoid,
    /// A feed hold: at rest from `t0_s` after an abrupt stop.
    pub held: bool,
}

impl Segment {
    /// At rest at `at_mm` from `t0_s` (`held`: because of a feed hold).
    fn rest(at_mm: f64, t0_s: f64, held: bool) -> Self {
        Self {
            from_mm: at_mm,
            to_mm: at_mm,
            t0_s,
            profile: Trapezoid::zero_length(),
            held,
        }
    }

    /// When the move ends, clock s (`t0_s` at rest).
    pub fn arrival_s(&self) -> f64 {
        self.t0_s + self.profile.duration_s()
    }

    /// Position at `t_s`, mm (`to_mm` exactly from the arrival on).
    pub fn position_mm(&self, t_s: f64) -> f64 {
        if t_s >= self.arrival_s() {
            return self.to_mm;
        }
        let sign = (self.to_mm - self.from_mm).signum();
        self.from_mm + sign * self.profile.travelled_mm(t_s - self.t0_s)
    }

    /// Signed velocity at `t_s`, mm/s.
    pub fn velocity_mm_per_s(&self, t_s: f64) -> f64 {
        let sign = (self.to_mm - self.from_mm).signum();
        sign * self.profile.speed_mm_per_s(t_s - self.t0_s)
    }

    fn moves(&self) -> bool {
        self.to_mm != self.from_mm
    }
}

/// Why a move cannot be planned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct BadMove;

/// The carriage's recent motion (see the module docs). Never empty.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Carriage {
    segments: VecDeque<Segment>,
    accel_mm_per_s2: f64,
}

impl Carriage {
    /// At rest at `at_mm` since time 0, ramping at `accel_mm_per_s2` when it moves.
    pub fn at_rest(at_mm: f64, accel_mm_per_s2: f64) -> Self {
        Self {
            segments: VecDeque::from([Segment::rest(at_mm, 0.0, false)]),
            accel_mm_per_s2,
        }
    }

    /// The segment in force now (the latest).
    pub fn current(&self) -> Segment {
        // Never empty: built with one segment, and `push` only ever trims the front.
        self.segments
            .back()
            .copied()
            .unwrap_or_else(|| Segment::rest(0.0, 0.0, false))
    }

    /// The segment in force at `t_s` (the first one for earlier times).
    fn segment_at(&self, t_s: f64) -> Segment {
        let i = self.segments.partition_point(|s| s.t0_s <= t_s);
        self.segments
            .get(i.saturating_sub(1))
            .copied()
            .unwrap_or_else(|| self.current())
    }

    /// True position at `t_s`, mm.
    pub fn position_mm(&self, t_s: f64) -> f64 {
        self.segment_at(t_s).position_mm(t_s)
    }

    /// True velocity at `t_s`, mm/s.
    pub fn velocity_mm_per_s(&self, t_s: f64) -> f64 {
        self.segment_at(t_s).velocity_mm_per_s(t_s)
    }

    /// Starts a move at `t0_s` from where the carriage is then to `to_mm` at up to
    /// `speed_mm_per_s`.
    ///
    /// # Errors
    /// The speed is not a positive finite number.
    pub fn start_move(
        &mut self,
        t0_s: f64,
        to_mm: f64,
        speed_mm_per_s: f64,
    ) -> Result<(), BadMove> {
        let from_mm = self.position_mm(t0_s);
        let profile = Trapezoid::new(
            (to_mm - from_mm).abs(),
            speed_mm_per_s,
            self.accel_mm_per_s2,
        )
        .ok_or(BadMove)?;
        self.push(Segment {
            from_mm,
            to_mm,
            t0_s,
            profile,
            held: false,
        });
        Ok(())
    }

    /// A feed hold at `t0_s`: the carriage stops where it is, at once.
    pub fn hold(&mut self, t0_s: f64) {
        let at = self.position_mm(t0_s);
        self.push(Segment::rest(at, t0_s, true));
    }

    fn push(&mut self, s: Segment) {
        self.segments.push_back(s);
        while self.segments.len() > HISTORY {
            self.segments.pop_front();
        }
    }

    /// The latest stop at or before `t_s` (end of a move, start of a hold), clock s.
    pub fn last_stop_s(&self, t_s: f64) -> Option<f64> {
        let n = self.segments.len();
        (0..n).rev().find_map(|i| {
            let s = self.segments.get(i)?;
            let stop = if s.held {
                s.t0_s
            } else if s.moves() {
                // A move cut short by the next segment (a hold) stopped when that began.
                let next = self.segments.get(i + 1).map_or(f64::INFINITY, |n| n.t0_s);
                s.arrival_s().min(next)
            } else {
                return None;
            };
            (stop <= t_s).then_some(stop)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_history_answers_for_past_instants() {
        let mut c = Carriage::at_rest(10.0, 500.0);
        assert_eq!(c.position_mm(5.0), 10.0);
        assert_eq!(c.last_stop_s(5.0), None);
        // 10 → 110 mm at 50 mm/s from t = 1: arrives at 1 + 2 + 0.1 = 3.1.
        c.start_move(1.0, 110.0, 50.0).unwrap();
        assert!((c.current().arrival_s() - 3.1).abs() < 1e-12);
        assert_eq!(c.position_mm(0.5), 10.0);
        assert!((c.position_mm(2.05) - 60.0).abs() < 1e-12, "mid-move");
        assert_eq!(c.position_mm(3.1), 110.0);
        assert_eq!(c.last_stop_s(3.0), None);
        assert_eq!(c.last_stop_s(4.0), Some(c.current().arrival_s()));
        // Back down, held half way at t = 5: the hold is the latest stop, and the move
        // before it is still answered for earlier instants.
        c.start_move(4.0, 10.0, 50.0).unwrap();
        c.hold(5.0);
        let held_at = c.position_mm(5.0);
        // 0.1 s of ramp (2.5 mm) and 0.9 s at 50 mm/s.
        assert!(
            (held_at - (110.0 - 2.5 - 50.0 * 0.9)).abs() < 1e-9,
            "{held_at}"
        );
        assert_eq!(c.position_mm(9.0), held_at);
        assert_eq!(c.velocity_mm_per_s(9.0), 0.0);
        assert!((c.velocity_mm_per_s(4.5) + 50.0).abs() < 1e-12);
        assert_eq!(c.last_stop_s(4.5), Some(3.1));
        assert_eq!(c.last_stop_s(6.0), Some(5.0));
        assert!(c.start_move(9.0, 0.0, 0.0).is_err());
    }

    #[test]
    fn old_segments_are_forgotten() {
        let mut c = Carriage::at_rest(0.0, 100.0);
        for k in 0..(2 * HISTORY) {
            c.start_move(k as f64, (k % 2) as f64, 10.0).unwrap();
        }
        assert_eq!(c.segments.len(), HISTORY);
        assert_eq!(c.current().to_mm, 1.0);
    }
}
