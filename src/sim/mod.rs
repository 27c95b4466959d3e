//! Seeded scene simulator: ray-cast lidar scans of a sphere and clutter at rail stops.
//!
//! # Frames
//! Everything is expressed in the lidar frame of stop 0 ("frame 0"), in mm. The lidar
//! frames of all stops are parallel (pure translation, paper eq. 2):
//! P(0) = P(k) + d_k v with d_k = `rail_mm[k] − rail_mm[0]`, so the lidar origin of stop k
//! is o_k = d_k·v in frame 0 and the beam at angle θ has direction u = (cos θ, sin θ, 0).
//! A beam's nearest hit at distance t gives the range ρ = t (before the lidar's errors,
//! see [`lidar`]). The scan plane of stop k is z = d_k v_z, so the true signed distance
//! from it to the sphere centre c is h_k = c_z − d_k v_z.
//!
//! # Use
//! [`simulate`] turns a [`SimConfig`] and a seed into a [`Session`] and its [`Truth`];
//! [`scenario()`] gives the named configurations listed in [`SCENARIOS`]. The lower level
//! simulates one revolution at a time, for a virtual lidar streaming in real time:
//! [`VirtualLidar::revolution`] (scene, lidar model, rail direction and RNG in one), or
//! [`Scene::prepare`] + [`scan_revolution`] with your own origin, start angle and RNG.
//!
//! The same seed and configuration always give the same session, bit for bit: the only
//! randomness is one `ChaCha20Rng::seed_from_u64(seed)`, consumed in stop, revolution and
//! beam order.

pub mod box_scene;
pub mod continuous;
pub mod lidar;
pub mod rail;
pub mod scenario;
pub mod scene;
pub mod synth;
pub mod trapezoid;
pub mod truth;

use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};

use crate::model::{LidarInfo, RailInfo, RailToward, Scan, Session, Stop};

pub use box_scene::{BoxOnTable, TruePlane};
pub use lidar::{
    LidarError, LidarModel, ReturnKind, ReturnLabel, beam_dir, scan_revolution,
    scan_revolution_labelled, scan_revolution_moving,
};
pub use rail::{RailError, RailPath};
pub use scenario::{SCENARIOS, densified, scenario};
pub use scene::{
    BoxShape, CylinderShape, Hit, MovingCylinder, ObjectId, PlaneBounds, PlaneShape, PreparedScene,
    Ray, Scene, SceneError, SphereShape,
};
pub use truth::{TRUTH_FORMAT, TrueCircle, Truth, TruthStats};

/// Everything that defines a simulated session (apart from the seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Scenario name, e.g. "paper-like".
    pub name: String,
    /// One-line description, written to the session's `notes`.
    #[serde(default)]
    pub notes: String,
    /// The objects, in frame 0 (the sphere, if any, is `scene.sphere`).
    pub scene: Scene,
    /// The sphere radius written to the session file; `None` writes the true radius. Set it
    /// to something else to simulate a wrongly labelled ball.
    #[serde(default)]
    pub file_sphere_radius_mm: Option<f64>,
    /// True direction v of rail travel in the lidar frame (normalised when used); the
    /// sign of v_z must agree with `rail_toward`.
    pub direction: [f64; 3],
    /// Sign convention written to the session.
    #[serde(default)]
    pub rail_toward: RailToward,
    /// Rail position of every stop, in capture order (any order, repeats allowed).
    pub rail_mm: Vec<f64>,
    /// Revolutions recorded at every stop (≥ 1).
    pub revolutions_per_stop: usize,
    /// The lidar and its errors.
    pub lidar: LidarModel,
    /// The rail's errors: scale of the reported positions, bow. Default: none (omitted
    /// from JSON when none, so older configurations and truth files are unchanged).
    #[serde(default, skip_serializing_if = "RailError::is_none")]
    pub rail_error: RailError,
}

/// A configuration that cannot be simulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A scene object is malformed.
    #[error("scene: {0}")]
    Scene(#[from] SceneError),
    /// A lidar parameter is out of range.
    #[error(transparent)]
    Lidar(#[from] LidarError),
    /// Something else in the configuration.
    #[error("{0}")]
    Config(String),
}

impl SimConfig {
    /// The same configuration with a perfect lidar (see [`LidarModel::noise_free`]): every
    /// return is the exact ray-cast range.
    pub fn noise_free(&self) -> SimConfig {
        SimConfig {
            lidar: self.lidar.noise_free(),
            ..self.clone()
        }
    }

    /// The unit direction v.
    ///
    /// # Errors
    /// v is zero or not finite, or the sign of v_z disagrees with `rail_toward`.
    pub fn unit_direction(&self) -> Result<[f64; 3], SimError> {
        let v = scene::unit(&self.direction)
            .ok_or_else(|| SimError::Config("direction is zero or not finite".to_owned()))?;
        if v.z * self.rail_toward.sign() <= 0.0 {
            return Err(SimError::Config(format!(
                "direction {:?} has v_z of the wrong sign for rail_toward {}",
                self.direction,
                self.rail_toward.as_str()
            )));
        }
        Ok([v.x, v.y, v.z])
    }

    /// The radius the session file will carry.
    pub fn written_sphere_radius_mm(&self) -> Option<f64> {
        self.file_sphere_radius_mm
            .or(self.scene.sphere.as_ref().map(|s| s.radius_mm))
    }

    /// Checks the whole configuration.
    ///
    /// # Errors
    /// The first problem found.
    pub fn validate(&self) -> Result<(), SimError> {
        self.scene.prepare()?;
        self.lidar.check()?;
        self.unit_direction()?;
        if self.rail_mm.is_empty() {
            return Err(SimError::Config("rail_mm is empty".to_owned()));
        }
        if let Some(r) = self
            .rail_mm
            .iter()
            .find(|r| !r.is_finite() || r.abs() > 1e7)
        {
            return Err(SimError::Config(format!(
                "rail_mm holds {r}: not finite or |rail_mm| > 1e7"
            )));
        }
        self.rail_error.check()?;
        if self.revolutions_per_stop == 0 {
            return Err(SimError::Config("revolutions_per_stop is 0".to_owned()));
        }
        if let Some(r) = self.file_sphere_radius_mm
            && !(r.is_finite() && r > 0.0)
        {
            return Err(SimError::Config(format!(
                "file_sphere_radius_mm = {r} is not positive"
            )));
        }
        Ok(())
    }
}

/// A simulated lidar riding the rail through a scene (fixed, but for its moving objects,
/// which are placed by the travel of each revolution), one revolution at a time: what
/// a virtual rig streams. [`simulate`] is built on it, so the revolutions a `VirtualLidar`
/// yields for the same configuration, seed and sequence of travels are exactly those of
/// the simulated session.
#[derive(Debug, Clone)]
pub struct VirtualLidar {
    scene: PreparedScene,
    lidar: LidarModel,
    direction: [f64; 3],
    path: RailPath,
    rng: ChaCha20Rng,
}

impl VirtualLidar {
    /// A virtual lidar for `cfg`'s scene, lidar model and rail direction (its `rail_mm`
    /// and `revolutions_per_stop` are not used), seeded with `seed`.
    ///
    /// # Errors
    /// The configuration is invalid ([`SimConfig::validate`]).
    pub fn new(cfg: &SimConfig, seed: u64) -> Result<VirtualLidar, SimError> {
        cfg.validate()?;
        let direction = cfg.unit_direction()?;
        Ok(VirtualLidar {
            scene: cfg.scene.prepare()?,
            lidar: cfg.lidar.clone(),
            direction,
            path: RailPath::new(cfg, direction),
            rng: ChaCha20Rng::seed_from_u64(seed),
        })
    }

    /// The true unit rail direction v.
    pub fn direction(&self) -> [f64; 3] {
        self.direction
    }

    /// The lidar model.
    pub fn lidar(&self) -> &LidarModel {
        &self.lidar
    }

    /// One revolution with the lidar `travel_mm` along the rail from the reference stop
    /// (origin d·v in frame 0 on an ideal rail, [`RailPath::origin_mm`] with rail errors),
    /// with its per-beam truth. `travel_mm` is the reported travel (rail_mm − rail_mm[0]).
    pub fn revolution_labelled(&mut self, travel_mm: f64) -> (Scan, Vec<ReturnLabel>) {
        let start = if self.lidar.random_start {
            self.rng.random_range(0.0..360.0)
        } else {
            0.0
        };
        let origin = self.path.origin_mm(travel_mm);
        if self.scene.has_moving() {
            self.scene.place_moving(travel_mm);
        }
        scan_revolution_labelled(&self.scene, &self.lidar, origin, start, &mut self.rng)
    }

    /// One revolution with the lidar `travel_mm` along the rail from the reference stop.
    pub fn revolution(&mut self, travel_mm: f64) -> Scan {
        self.revolution_labelled(travel_mm).0
    }
}

/// The lidar origin in frame 0 after `travel_mm` of rail travel from stop 0: o = d·v
/// (paper eq. 2 with P(k) = 0). `direction` must be the unit v.
pub fn lidar_origin_mm(direction: [f64; 3], travel_mm: f64) -> Point3<f64> {
    Point3::new(
        travel_mm * direction[0],
        travel_mm * direction[1],
        travel_mm * direction[2],
    )
}

/// Simulates a session.
///
/// # Errors
/// The configuration is invalid ([`SimConfig::validate`]).
pub fn try_simulate(cfg: &SimConfig, seed: u64) -> Result<(Session, Truth), SimError> {
    let mut lidar = VirtualLidar::new(cfg, seed)?;
    let rail0 = cfg.rail_mm.first().copied().unwrap_or(0.0);
    let mut stops = Vec::with_capacity(cfg.rail_mm.len());
    let mut labels = Vec::with_capacity(cfg.rail_mm.len());
    for &rail_mm in &cfg.rail_mm {
        let mut scans = Vec::with_capacity(cfg.revolutions_per_stop);
        let mut stop_labels = Vec::with_capacity(cfg.revolutions_per_stop);
        for _ in 0..cfg.revolutions_per_stop {
            let (scan, l) = lidar.revolution_labelled(rail_mm - rail0);
            scans.push(scan);
            stop_labels.push(l);
        }
        stops.push(Stop { rail_mm, scans });
        labels.push(stop_labels);
    }
    let v = lidar.direction();
    let session = session_of(cfg, seed, stops);
    let truth = Truth::new(cfg, seed, v, labels);
    Ok((session, truth))
}

/// The session file of simulated `stops`: the radius label, `rail_toward`, the lidar and
/// rail metadata and the notes of `cfg` (stop-and-go).
pub(crate) fn session_of(cfg: &SimConfig, seed: u64, stops: Vec<Stop>) -> Session {
    let q = cfg.lidar.noise.quantisation_mm;
    Session {
        sphere_radius_mm: cfg.written_sphere_radius_mm(),
        rail_toward: cfg.rail_toward,
        lidar: Some(LidarInfo {
            model: Some(cfg.lidar.model.clone()),
            range_resolution_mm: (q > 0.0).then_some(q),
            angle_step_deg: Some(cfg.lidar.angle_step_deg),
            extra: serde_json::Map::new(),
        }),
        rail: Some(RailInfo {
            model: Some("railcal-sim".to_owned()),
            axis: Some("Z".to_owned()),
            extra: serde_json::Map::new(),
        }),
        notes: Some(if cfg.notes.is_empty() {
            format!("{} (seed {seed})", cfg.name)
        } else {
            format!("{}: {} (seed {seed})", cfg.name, cfg.notes)
        }),
        // Simulated: no capture time, so a seed always gives the same file.
        captured_utc: None,
        motion: crate::model::Motion::StopAndGo,
        rail_track: None,
        stops,
    }
}

/// Simulates a session: seeded and deterministic (the same configuration and seed give
/// identical sessions).
///
/// ```
/// use railcal::sim::{scenario, simulate};
///
/// let cfg = scenario("paper-like").expect("a named scenario");
/// let (session, truth) = simulate(&cfg, 1001);
/// assert_eq!(session.stops.len(), 35);
/// assert_eq!(session.sphere_radius_mm, Some(114.0));
/// // Stop 17 (d = 85 mm) passes 2 mm below the sphere centre.
/// assert!((truth.stats.h_mm_per_stop[17] - 2.0).abs() < 1e-9);
/// assert!(truth.stats.clean_sphere_returns_per_stop.iter().all(|&n| n > 20));
/// assert_eq!(simulate(&cfg, 1001).0, session);
/// ```
///
/// # Panics
/// If the configuration is invalid; use [`try_simulate`] for configurations from outside
/// (files, command line). Every named [`scenario()`] is valid.
pub fn simulate(cfg: &SimConfig, seed: u64) -> (Session, Truth) {
    match try_simulate(cfg, seed) {
        Ok(x) => x,
        Err(e) => panic!("invalid simulator configuration {:?}: {e}", cfg.name),
    }
}
