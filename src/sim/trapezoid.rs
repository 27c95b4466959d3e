//! [`Trapezoid`]: a rest-to-rest move with constant-acceleration ramps (a trapezoidal
//! velocity profile, as a stepper controller plans a single move).
//!
//! A move of length D at peak speed v_p and acceleration a accelerates for t_r = v_p/a
//! (covering d_r = v_p²/(2a)), cruises for t_c = (D − 2 d_r)/v_p and decelerates for t_r:
//! T = 2 t_r + t_c. The peak is the requested speed v when the move is long enough
//! (D ≥ v²/a); a shorter move never reaches it and is a triangle, v_p = √(a D), t_c = 0.
//! The travelled distance s(τ) is ½ a τ² in the first ramp, d_r + v_p (τ − t_r) in the
//! cruise and D − ½ a (T − τ)² in the last ramp: s and ṡ are continuous, s(0) = 0,
//! s(T) = D, ṡ(0) = ṡ(T) = 0.

/// A rest-to-rest move profile (see the module docs). Distances in mm, times in s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    distance_mm: f64,
    accel_mm_per_s2: f64,
    peak_mm_per_s: f64,
    ramp_s: f64,
    cruise_s: f64,
}

impl Trapezoid {
    /// The profile of a move of `distance_mm` (≥ 0) at up to `speed_mm_per_s` with ramps of
    /// `accel_mm_per_s2`. `None` when the distance is negative or any input is not finite,
    /// or the speed or acceleration is not positive.
    ///
    /// ```
    /// use railcal::sim::trapezoid::Trapezoid;
    ///
    /// // 100 mm at 50 mm/s, 500 mm/s²: 0.1 s ramps of 2.5 mm, 1.9 s cruise.
    /// let p = Trapezoid::new(100.0, 50.0, 500.0).expect("valid");
    /// assert!((p.duration_s() - 2.1).abs() < 1e-12);
    /// assert!((p.travelled_mm(0.1) - 2.5).abs() < 1e-12);
    /// // 1 mm never reaches 50 mm/s: a triangle peaking at √(500·1) ≈ 22.4 mm/s.
    /// let t = Trapezoid::new(1.0, 50.0, 500.0).expect("valid");
    /// assert!((t.peak_mm_per_s() - 500f64.sqrt()).abs() < 1e-12);
    /// ```
    #[must_use]
    pub fn new(distance_mm: f64, speed_mm_per_s: f64, accel_mm_per_s2: f64) -> Option<Self> {
        let usable = distance_mm.is_finite()
            && distance_mm >= 0.0
            && speed_mm_per_s.is_finite()
            && speed_mm_per_s > 0.0
            && accel_mm_per_s2.is_finite()
            && accel_mm_per_s2 > 0.0;
        if !usable {
            return None;
        }
        if distance_mm == 0.0 {
            return Some(Self::zero_length());
        }
        let peak = speed_mm_per_s.min((accel_mm_per_s2 * distance_mm).sqrt());
        let ramp_s = peak / accel_mm_per_s2;
        let ramp_mm = 0.5 * peak * ramp_s;
        Some(Self {
            distance_mm,
            accel_mm_per_s2,
            peak_mm_per_s: peak,
            ramp_s,
            cruise_s: ((distance_mm - 2.0 * ramp_mm) / peak).max(0.0),
        })
    }

    /// A move of length 0: over as soon as it starts.
    #[must_use]
    pub fn zero_length() -> Self {
        Self {
            distance_mm: 0.0,
            accel_mm_per_s2: 1.0,
            peak_mm_per_s: 0.0,
            ramp_s: 0.0,
            cruise_s: 0.0,
        }
    }

    /// Length of the move, mm.
    #[must_use]
    pub fn distance_mm(&self) -> f64 {
        self.distance_mm
    }

    /// The highest speed reached, mm/s (the requested speed unless the move is a triangle).
    #[must_use]
    pub fn peak_mm_per_s(&self) -> f64 {
        self.peak_mm_per_s
    }

    /// Duration of one ramp, s.
    #[must_use]
    pub fn ramp_s(&self) -> f64 {
        self.ramp_s
    }

    /// How long the move takes, s.
    #[must_use]
    pub fn duration_s(&self) -> f64 {
        2.0 * self.ramp_s + self.cruise_s
    }

    /// Distance covered `t_s` after the start, mm: 0 before it, D after the end.
    #[must_use]
    pub fn travelled_mm(&self, t_s: f64) -> f64 {
        let total = self.duration_s();
        let a = self.accel_mm_per_s2;
        if t_s.is_nan() || t_s <= 0.0 {
            0.0
        } else if t_s >= total {
            self.distance_mm
        } else if t_s < self.ramp_s {
            0.5 * a * t_s * t_s
        } else if t_s < self.ramp_s + self.cruise_s {
            0.5 * self.peak_mm_per_s * self.ramp_s + self.peak_mm_per_s * (t_s - self.ramp_s)
        } else {
            let left = total - t_s;
            self.distance_mm - 0.5 * a * left * left
        }
    }

    /// Speed `t_s` after the start, mm/s (0 outside the move).
    #[must_use]
    pub fn speed_mm_per_s(&self, t_s: f64) -> f64 {
        let total = self.duration_s();
        if t_s.is_nan() || t_s <= 0.0 || t_s >= total {
            0.0
        } else if t_s < self.ramp_s {
            self.accel_mm_per_s2 * t_s
        } else if t_s < self.ramp_s + self.cruise_s {
            self.peak_mm_per_s
        } else {
            self.accel_mm_per_s2 * (total - t_s)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central difference step, s.
    const H: f64 = 1e-6;
    /// Tolerance of a central difference of a piecewise quadratic, mm/s per mm/s²: within
    /// H of a ramp joint the difference is off by up to a·H/4.
    const DIFF_TOL_PER_ACCEL: f64 = H;

    fn check_profile(p: &Trapezoid, speed: f64, accel: f64) {
        let total = p.duration_s();
        assert_eq!(p.travelled_mm(0.0), 0.0);
        assert_eq!(p.travelled_mm(total), p.distance_mm());
        assert_eq!(p.travelled_mm(total + 1.0), p.distance_mm());
        assert_eq!(p.travelled_mm(-1.0), 0.0);
        assert!(p.peak_mm_per_s() <= speed + 1e-12);
        let n = 2000;
        let mut last = (0.0, 0.0);
        for k in 1..n {
            let t = total * f64::from(k) / f64::from(n);
            let (s, v) = (p.travelled_mm(t), p.speed_mm_per_s(t));
            // The speed is the derivative of the distance everywhere (continuity of s and
            // ṡ across the ramp/cruise joints included).
            let fd = (p.travelled_mm(t + H) - p.travelled_mm(t - H)) / (2.0 * H);
            assert!(
                (fd - v).abs() < DIFF_TOL_PER_ACCEL * accel,
                "t {t}: ds/dt {fd} vs {v}"
            );
            // Monotone, bounded acceleration.
            assert!(s >= last.0 - 1e-12, "t {t}: {s} < {}", last.0);
            let dt = total / f64::from(n);
            assert!(
                (v - last.1).abs() <= accel * dt * (1.0 + 1e-9) + 1e-9,
                "t {t}: speed jumps {} -> {v}",
                last.1
            );
            last = (s, v);
        }
        // Back to rest.
        assert!(p.speed_mm_per_s(total - 1e-9) < accel * 1e-8);
    }

    #[test]
    fn a_long_move_ramps_cruises_and_arrives_at_the_predicted_time() {
        let (d, v, a) = (100.0, 50.0, 500.0);
        let p = Trapezoid::new(d, v, a).unwrap();
        // T = D/v + v/a.
        assert!((p.duration_s() - (d / v + v / a)).abs() < 1e-12);
        assert_eq!(p.peak_mm_per_s(), v);
        assert!((p.ramp_s() - 0.1).abs() < 1e-15);
        assert!((p.speed_mm_per_s(1.0) - v).abs() < 1e-12);
        // In the cruise the position is the constant-speed one shifted by half a ramp.
        assert!((p.travelled_mm(1.0) - (v * 1.0 - 0.5 * v * v / a)).abs() < 1e-12);
        check_profile(&p, v, a);
    }

    #[test]
    fn a_short_move_is_a_triangle() {
        let (d, v, a) = (2.0, 50.0, 500.0);
        let p = Trapezoid::new(d, v, a).unwrap();
        let peak = (a * d).sqrt();
        assert!((p.peak_mm_per_s() - peak).abs() < 1e-12);
        // T = 2 √(D/a); half the distance at half the time.
        assert!((p.duration_s() - 2.0 * (d / a).sqrt()).abs() < 1e-12);
        assert!((p.travelled_mm(0.5 * p.duration_s()) - 1.0).abs() < 1e-12);
        check_profile(&p, v, a);
        // Exactly at the boundary D = v²/a the cruise has zero length.
        let edge = Trapezoid::new(v * v / a, v, a).unwrap();
        assert!((edge.duration_s() - 2.0 * v / a).abs() < 1e-12);
        check_profile(&edge, v, a);
    }

    #[test]
    fn zero_length_and_bad_inputs() {
        let z = Trapezoid::new(0.0, 10.0, 100.0).unwrap();
        assert_eq!(z, Trapezoid::zero_length());
        assert_eq!(z.duration_s(), 0.0);
        assert_eq!(z.travelled_mm(1.0), 0.0);
        assert_eq!(z.speed_mm_per_s(0.0), 0.0);
        for (d, v, a) in [
            (-1.0, 10.0, 100.0),
            (1.0, 0.0, 100.0),
            (1.0, 10.0, 0.0),
            (f64::NAN, 10.0, 100.0),
            (1.0, f64::INFINITY, 100.0),
            (1.0, 10.0, f64::INFINITY),
        ] {
            assert!(Trapezoid::new(d, v, a).is_none(), "{d} {v} {a}");
        }
    }
}
