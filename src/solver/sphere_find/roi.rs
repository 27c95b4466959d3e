//! Region of interest: an angle range (which may wrap through 0/360°) and a range window.

use std::fmt;
use std::str::FromStr;

/// A region of interest in the lidar plane: returns whose angle lies in
/// [`angle_min_deg`, `angle_max_deg`] (counter-clockwise; `angle_min_deg > angle_max_deg`
/// means the range passes through the 0/360° seam) and whose range lies in
/// [`range_min_mm`, `range_max_mm`].
///
/// [`angle_min_deg`]: Roi::angle_min_deg
/// [`angle_max_deg`]: Roi::angle_max_deg
/// [`range_min_mm`]: Roi::range_min_mm
/// [`range_max_mm`]: Roi::range_max_mm
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Roi {
    /// Start of the angle range, degrees.
    pub angle_min_deg: f64,
    /// End of the angle range, degrees (counter-clockwise from the start).
    pub angle_max_deg: f64,
    /// Smallest accepted range, mm.
    pub range_min_mm: f64,
    /// Largest accepted range, mm.
    pub range_max_mm: f64,
}

/// Why a region of interest could not be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RoiParseError {
    /// Not four `:`-separated fields.
    #[error("a region of interest is A0:A1:R0:R1 (degrees, degrees, mm, mm), got {0:?}")]
    Shape(String),
    /// A field is not a finite number.
    #[error("region of interest field {field} ({text:?}) is not a finite number")]
    Number {
        /// Which field: "A0", "A1", "R0" or "R1".
        field: &'static str,
        /// The offending text.
        text: String,
    },
    /// An angle is outside [−360, 360].
    #[error("region of interest angle {0} deg is outside [-360, 360]")]
    Angle(f64),
    /// A0 and A1 name the same direction: the angle range would be empty.
    #[error("region of interest angle range {0}:{1} is empty (use 0:360 for the whole circle)")]
    EmptyAngles(f64, f64),
    /// The range window is empty or negative.
    #[error("region of interest range window {0}:{1} mm must satisfy 0 <= R0 < R1")]
    Ranges(f64, f64),
}

impl Roi {
    /// Checks the fields (what [`FromStr`] checks), for an ROI built in code.
    ///
    /// # Errors
    /// Non-finite fields, angles outside [−360, 360], an empty angle range, or a range
    /// window that is not 0 <= R0 < R1.
    pub fn validate(&self) -> Result<(), RoiParseError> {
        for (field, v) in [
            ("A0", self.angle_min_deg),
            ("A1", self.angle_max_deg),
            ("R0", self.range_min_mm),
        ] {
            if !v.is_finite() {
                return Err(RoiParseError::Number {
                    field,
                    text: v.to_string(),
                });
            }
        }
        // R1 may be +inf ("no upper limit") but not NaN.
        if self.range_max_mm.is_nan() {
            return Err(RoiParseError::Number {
                field: "R1",
                text: "NaN".into(),
            });
        }
        for a in [self.angle_min_deg, self.angle_max_deg] {
            if a.abs() > 360.0 {
                return Err(RoiParseError::Angle(a));
            }
        }
        if self.angle_span_deg() <= 0.0 {
            return Err(RoiParseError::EmptyAngles(
                self.angle_min_deg,
                self.angle_max_deg,
            ));
        }
        if !(self.range_min_mm >= 0.0 && self.range_min_mm < self.range_max_mm) {
            return Err(RoiParseError::Ranges(self.range_min_mm, self.range_max_mm));
        }
        Ok(())
    }

    /// Counter-clockwise extent of the angle range, degrees in [0, 360].
    pub fn angle_span_deg(&self) -> f64 {
        let diff = self.angle_max_deg - self.angle_min_deg;
        if diff >= 360.0 {
            360.0
        } else {
            diff.rem_euclid(360.0)
        }
    }

    /// Whether a return at `angle_deg`, `range_mm` lies inside the region.
    pub fn contains(&self, angle_deg: f64, range_mm: f64) -> bool {
        if !(range_mm >= self.range_min_mm && range_mm <= self.range_max_mm) {
            return false;
        }
        let span = self.angle_span_deg();
        if span >= 360.0 {
            return angle_deg.is_finite();
        }
        (angle_deg - self.angle_min_deg).rem_euclid(360.0) <= span
    }
}

impl fmt::Display for Roi {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}:{}",
            self.angle_min_deg, self.angle_max_deg, self.range_min_mm, self.range_max_mm
        )
    }
}

impl FromStr for Roi {
    type Err = RoiParseError;

    /// Parses the CLI form `A0:A1:R0:R1`: angles in degrees (A0 > A1 wraps through 0°),
    /// ranges in mm, e.g. `350:20:300:900`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let fields: Vec<&str> = s.split(':').map(str::trim).collect();
        let [a0, a1, r0, r1] = fields.as_slice() else {
            return Err(RoiParseError::Shape(s.to_string()));
        };
        let num = |field: &'static str, text: &str| -> Result<f64, RoiParseError> {
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(RoiParseError::Number {
                    field,
                    text: text.to_string(),
                }),
            }
        };
        let roi = Roi {
            angle_min_deg: num("A0", a0)?,
            angle_max_deg: num("A1", a1)?,
            range_min_mm: num("R0", r0)?,
            range_max_mm: num("R1", r1)?,
        };
        roi.validate()?;
        Ok(roi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_wraps_through_the_seam() {
        let roi: Roi = "350:20:300:900".parse().expect("parse");
        assert_eq!(roi.angle_min_deg, 350.0);
        assert!((roi.angle_span_deg() - 30.0).abs() < 1e-12);
        assert!(roi.contains(355.0, 500.0));
        assert!(roi.contains(0.0, 500.0));
        assert!(roi.contains(19.9, 500.0));
        assert!(!roi.contains(21.0, 500.0));
        assert!(!roi.contains(180.0, 500.0));
        assert!(!roi.contains(5.0, 950.0));
        assert!(!roi.contains(5.0, 250.0));
        assert!(roi.contains(-5.0, 500.0), "negative angles are normalised");
        let plain: Roi = " 10 : 40 : 0 : 1000 ".parse().expect("parse");
        assert!(plain.contains(25.0, 10.0));
        assert!(!plain.contains(45.0, 10.0));
        let full: Roi = "0:360:0:5000".parse().expect("parse");
        assert!(full.contains(359.99, 1.0) && full.contains(0.0, 1.0));
        let negative: Roi = "-30:30:0:5000".parse().expect("parse");
        assert!(negative.contains(340.0, 1.0) && !negative.contains(40.0, 1.0));
        assert_eq!(plain.to_string().parse::<Roi>(), Ok(plain));
    }

    #[test]
    fn rejects_bad_forms_with_clear_errors() {
        assert!(matches!(
            "1:2:3".parse::<Roi>(),
            Err(RoiParseError::Shape(_))
        ));
        assert!(matches!(
            "1:2:3:4:5".parse::<Roi>(),
            Err(RoiParseError::Shape(_))
        ));
        let e = "1:x:3:4".parse::<Roi>().expect_err("x");
        assert_eq!(
            e,
            RoiParseError::Number {
                field: "A1",
                text: "x".into()
            }
        );
        assert!(e.to_string().contains("A1"), "{e}");
        assert!(matches!(
            "1:2:nan:4".parse::<Roi>(),
            Err(RoiParseError::Number { .. })
        ));
        assert!(matches!(
            "1:2:3:inf".parse::<Roi>(),
            Err(RoiParseError::Number { .. })
        ));
        assert!(matches!(
            "10:10:0:4".parse::<Roi>(),
            Err(RoiParseError::EmptyAngles(..))
        ));
        assert!(matches!(
            "0:720:0:4".parse::<Roi>(),
            Err(RoiParseError::Angle(_))
        ));
        assert!(matches!(
            "0:90:500:400".parse::<Roi>(),
            Err(RoiParseError::Ranges(..))
        ));
        assert!(matches!(
            "0:90:-1:400".parse::<Roi>(),
            Err(RoiParseError::Ranges(..))
        ));
        assert!(matches!("".parse::<Roi>(), Err(RoiParseError::Shape(_))));
    }
}
