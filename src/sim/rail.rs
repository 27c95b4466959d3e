//! Simulated rail errors: where the lidar really is when the rail reports a position.
//!
//! An ideal rail puts the lidar origin of a stop at o = d·v in frame 0 (d the reported
//! travel `rail_mm − rail_mm[0]`, paper eq. 2). [`RailError`] adds two faults a real rail
//! has:
//!
//! - a scale error: the lidar really moves s·d (a stepper configured with the wrong
//!   steps/mm, a belt of the wrong pitch): o = s d v;
//! - a lateral bow: the carriage leaves the straight line along a parabola through the ends
//!   of the simulated travel, b(d) = β (1 − ((d − d_mid)/h)²) with β the sagitta at mid
//!   travel, d_mid and h the middle and half-width of the simulated travels, in a
//!   direction w ⟂ v: o = s d v + (b(d) − b(0)) w. The b(0) term keeps frame 0 the lidar
//!   frame of stop 0.
//!
//! The lidar keeps its orientation (the frames stay parallel): a bow moves the origin only.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::sim::{SimConfig, SimError, lidar_origin_mm};

/// The rail's errors in a simulated session. `Default`: an ideal rail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RailError {
    /// s: true travel per reported rail mm (1.01: the rail reports 100 mm for 101 mm of
    /// real travel). Default: 1.
    pub travel_scale: f64,
    /// β: lateral deviation of the lidar origin from the straight line at mid travel (the
    /// sagitta of the bow over the simulated travel), mm. Default: 0.
    pub bow_mm: f64,
    /// Direction of the bow in frame 0, made ⟂ v; `None`: the lidar's x axis made ⟂ v.
    /// Default: `None`.
    pub bow_direction: Option<[f64; 3]>,
}

impl Default for RailError {
    fn default() -> Self {
        RailError {
            travel_scale: 1.0,
            bow_mm: 0.0,
            bow_direction: None,
        }
    }
}

impl RailError {
    /// Whether this is an ideal rail (exactly the default).
    pub fn is_none(&self) -> bool {
        *self == RailError::default()
    }

    /// Checks the parameters.
    ///
    /// # Errors
    /// A non-finite or non-positive scale, a non-finite bow, a zero or non-finite bow
    /// direction.
    pub fn check(&self) -> Result<(), SimError> {
        if !(self.travel_scale.is_finite() && self.travel_scale > 0.0) {
            return Err(SimError::Config(format!(
                "rail_error.travel_scale = {}: must be finite and > 0",
                self.travel_scale
            )));
        }
        if !self.bow_mm.is_finite() {
            return Err(SimError::Config(format!(
                "rail_error.bow_mm = {}: must be finite",
                self.bow_mm
            )));
        }
        if let Some(w) = self.bow_direction {
            let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
            if !(n.is_finite() && n > 0.0) {
                return Err(SimError::Config(format!(
                    "rail_error.bow_direction = {w:?}: must be a non-zero vector"
                )));
            }
        }
        Ok(())
    }
}

/// The true path of the lidar origin for a configuration ([`RailError`] applied).
#[derive(Debug, Clone, PartialEq)]
pub struct RailPath {
    direction: [f64; 3],
    ideal: bool,
    scale: f64,
    bow_mm: f64,
    bow_dir: Vector3<f64>,
    d_mid_mm: f64,
    half_span_mm: f64,
}

impl RailPath {
    /// The path of `cfg`'s rail; `direction` is the unit v.
    pub fn new(cfg: &SimConfig, direction: [f64; 3]) -> RailPath {
        let e = &cfg.rail_error;
        let v = Vector3::new(direction[0], direction[1], direction[2]);
        let w = e
            .bow_direction
            .map_or(Vector3::x(), |w| Vector3::new(w[0], w[1], w[2]));
        let w = w - v * v.dot(&w);
        // A bow direction parallel to v has no lateral part: no bow.
        let bow_dir = w.try_normalize(1e-12).unwrap_or_else(Vector3::zeros);
        let rail0 = cfg.rail_mm.first().copied().unwrap_or(0.0);
        let (lo, hi) = cfg
            .rail_mm
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
                (lo.min(r - rail0), hi.max(r - rail0))
            });
        let (d_mid_mm, half_span_mm) = if lo.is_finite() && hi > lo {
            (0.5 * (lo + hi), 0.5 * (hi - lo))
        } else {
            (0.0, 0.0)
        };
        RailPath {
            direction,
            ideal: e.is_none(),
            scale: e.travel_scale,
            bow_mm: e.bow_mm,
            bow_dir,
            d_mid_mm,
            half_span_mm,
        }
    }

    /// Lateral deviation b(d) before removing b(0), mm.
    fn bow_at(&self, travel_mm: f64) -> f64 {
        if self.half_span_mm > 0.0 {
            let u = (travel_mm - self.d_mid_mm) / self.half_span_mm;
            self.bow_mm * (1.0 - u * u)
        } else {
            0.0
        }
    }

    /// The lidar origin in frame 0 at reported travel `travel_mm`; exactly
    /// [`lidar_origin_mm`] on an ideal rail.
    pub fn origin_mm(&self, travel_mm: f64) -> Point3<f64> {
        if self.ideal {
            return lidar_origin_mm(self.direction, travel_mm);
        }
        let v = Vector3::new(self.direction[0], self.direction[1], self.direction[2]);
        let lateral = self.bow_at(travel_mm) - self.bow_at(0.0);
        Point3::from(v * (self.scale * travel_mm) + self.bow_dir * lateral)
    }

    /// The lateral deviation of the origin from the straight line s·d·v, mm (signed, along
    /// the bow direction).
    pub fn lateral_mm(&self, travel_mm: f64) -> f64 {
        self.bow_at(travel_mm) - self.bow_at(0.0)
    }
}
