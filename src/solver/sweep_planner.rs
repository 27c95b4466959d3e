//! Planning a continuous sweep: the Cramér-Rao bound of v and of the lidar-rail time offset
//! τ for a sweep (span, feeds, passes, ramps, revolutions per second) before anything is
//! captured, and the quickest sweep that reaches a target.
//!
//! # Prediction
//! The rig (`base` of a [`ContinuousConfig`]: the ball, the lidar, the rail direction) is
//! swept noise-free with the simulator on a rail that follows its reports exactly
//! ([`ContinuousConfig::noise_free`], no report jitter or drops), the clean sphere returns
//! are taken from the simulator's labels, and [`crlb::continuous_bound`] gives
//! √trace (F⁻¹)_vv and √(F⁻¹)_ττ at the truth (the bound the continuous solver reaches
//! within about 1.1×, README "Continuous sweeps"). The lidar's start angle is random per
//! revolution; a sweep has hundreds of revolutions, so one seeded draw represents the mean.
//!
//! # Why one pass at one speed cannot determine τ
//! τ enters only through x(t + τ) ≈ x(t) + ẋτ. At one constant speed ẋτ is the same for
//! every return: the whole cloud moves by ẋτ along v, exactly as a shift of the sphere
//! centre along v does, so the two cannot be told apart ((F⁻¹)_ττ is infinite). A sweep
//! must change ẋ: forward and back (ẋτ changes sign), or two feeds; recorded ramps help a
//! little. [`ONE_SPEED_REASON`] says so to the user.
//!
//! # Search
//! σ(v)² and σ(τ)² fall as 1/(number of returns) for a fixed geometry, so at a feed f the
//! bound of 2N passes is that of two passes divided by √N. [`suggest_sweep`] predicts two
//! passes at each of [`FEEDS_MM_S`], scales to the fewest even number of passes that
//! reaches the targets, keeps the quickest ([`Sweep::duration_s`]), and checks it with a
//! full prediction (adding passes while it falls short).

use crate::model::RailToward;
use crate::sim::continuous::{ContinuousConfig, Sweep, try_simulate_continuous};
use crate::sim::{LidarModel, Scene, SimConfig, SimError, SphereShape};

use super::continuous::{ContinuousData, TimedStopPoints};
use super::crlb;
use super::geometry::RailSphere;
use super::planner::{PlanError, PlanSpec};

/// Why one pass at one constant speed cannot calibrate the time offset.
pub const ONE_SPEED_REASON: &str = "at one constant speed the offset moves every return by the same ẋτ along v, exactly as a shift of the sphere centre does, so no sweep at one speed in one direction can separate them: sweep forward and back, or at two feeds";

/// Feeds the search tries, mm/s.
pub const FEEDS_MM_S: &[f64] = &[5.0, 10.0, 20.0, 30.0, 40.0, 60.0, 80.0];

/// Most passes the search tries.
pub const MAX_PASSES: usize = 64;

/// Seed of the simulated start angles (the prediction is deterministic).
const SEED: u64 = 0x5EE9;

/// The rig a [`PlanSpec`] describes, swept as `sweep`: the ball alone (nothing else enters
/// the bound), the spec's lidar noise and angle step, the rail at the spec's tilt, frame 0
/// at the sweep's start. For `railcal plan --sweep` and the workbench's planner, which
/// describe a rig by these few numbers.
///
/// ```
/// use railcal::solver::planner::PlanSpec;
/// use railcal::solver::sweep_planner::{predict_sweep, sweep_config};
/// use railcal::sim::continuous::continuous_scenario;
/// let mut sweep = continuous_scenario("continuous").unwrap().sweep;
/// sweep.start_mm = 0.0;
/// sweep.end_mm = 170.0;
/// let p = predict_sweep(&sweep_config(&PlanSpec::new(114.0, 500.0, 0.0, 170.0), sweep)).unwrap();
/// assert!(p.time_offset_sigma_s.is_some() && p.direction_sigma_deg < 1.0);
/// ```
#[must_use]
pub fn sweep_config(spec: &PlanSpec, sweep: Sweep) -> ContinuousConfig {
    let v = spec.direction();
    let c = spec.center_mm(sweep.start_mm);
    let base = SimConfig {
        name: "plan".to_owned(),
        notes: String::new(),
        scene: Scene {
            sphere: Some(SphereShape {
                center_mm: [c.x, c.y, c.z],
                radius_mm: spec.radius_mm,
                reflectivity: 0.6,
            }),
            ..Scene::default()
        },
        file_sphere_radius_mm: None,
        direction: [v.x, v.y, v.z],
        rail_toward: RailToward::PlusZ,
        rail_mm: vec![sweep.start_mm],
        revolutions_per_stop: 1,
        lidar: LidarModel {
            angle_step_deg: spec.angle_step_deg,
            noise: spec.noise,
            ..LidarModel::default()
        },
        rail_error: crate::sim::RailError::default(),
    };
    ContinuousConfig { base, sweep }
}

/// The predicted bound of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPrediction {
    /// The sweep.
    pub sweep: Sweep,
    /// σ(v) with τ estimated, degrees (infinite when τ is not determined; see
    /// `direction_known_offset_deg`).
    pub direction_sigma_deg: f64,
    /// σ(τ), seconds; `None` when the sweep cannot determine τ (one speed, one direction).
    pub time_offset_sigma_s: Option<f64>,
    /// σ(v) with τ known (or held), degrees.
    pub direction_known_offset_deg: f64,
    /// Clean sphere returns of the sweep.
    pub sphere_returns: usize,
    /// Real-time duration of the sweep, s ([`Sweep::duration_s`]).
    pub seconds: f64,
}

impl SweepPrediction {
    /// σ(v) the solver would report: with τ estimated when the sweep determines it, else
    /// with τ held.
    pub fn usable_direction_sigma_deg(&self) -> f64 {
        if self.time_offset_sigma_s.is_some() {
            self.direction_sigma_deg
        } else {
            self.direction_known_offset_deg
        }
    }
}

/// Observability below which τ counts as undetermined: the bound of τ relative to its
/// bound without the other parameters, as the solver's test
/// ([`super::continuous::MIN_OFFSET_OBSERVABILITY`]) but on the bound (σ more than 1000 s
/// means F is numerically singular in τ).
const UNDETERMINED_TAU_S: f64 = 1e3;

/// Predicts σ(v) and σ(τ) of `cfg`'s sweep (module docs).
///
/// # Errors
/// An invalid configuration, or a sweep in which the ball is never seen.
pub fn predict_sweep(cfg: &ContinuousConfig) -> Result<SweepPrediction, PlanError> {
    let mut clean = cfg.noise_free();
    clean.sweep.report_jitter_s = 0.0;
    clean.sweep.report_drop_prob = 0.0;
    let invalid = |e: SimError| PlanError::Invalid(e.to_string());
    let (session, truth) = try_simulate_continuous(&clean, SEED).map_err(invalid)?;
    let track = session
        .rail_track
        .clone()
        .ok_or_else(|| PlanError::Invalid("the simulated sweep has no track".into()))?;
    let mut stops = Vec::new();
    for (k, (stop, labels)) in session.stops.iter().zip(&truth.labels).enumerate() {
        for (scan, scan_labels) in stop.scans.iter().zip(labels) {
            let Some(t_s) = &scan.t_s else { continue };
            let mut timed = TimedStopPoints {
                stop_index: k,
                points_mm: Vec::new(),
                t_s: Vec::new(),
            };
            for (i, label) in scan_labels.iter().enumerate() {
                if label.is_clean_sphere() && scan.is_valid(i) {
                    let (s, c) = scan.angle_deg[i].to_radians().sin_cos();
                    let r = scan.range_mm[i];
                    timed.points_mm.push(nalgebra::Point2::new(r * c, r * s));
                    timed.t_s.push(t_s[i]);
                }
            }
            if !timed.points_mm.is_empty() {
                stops.push(timed);
            }
        }
    }
    let sphere_returns = stops.iter().map(|s| s.points_mm.len()).sum();
    if sphere_returns == 0 {
        return Err(PlanError::Invalid(
            "the ball is never seen during this sweep".into(),
        ));
    }
    let data = ContinuousData {
        stops,
        track,
        rail0_mm: session.stops.first().map_or(0.0, |s| s.rail_mm),
    };
    let model = RailSphere {
        center_mm: nalgebra::Point3::from(truth.sphere_center_mm.unwrap_or_default()),
        direction: nalgebra::Vector3::from(truth.direction),
        radius_mm: truth
            .sphere_radius_mm
            .unwrap_or(cfg.base.scene.sphere.as_ref().map_or(0.0, |s| s.radius_mm)),
    };
    let noise = cfg.base.lidar.noise;
    let b = crlb::continuous_bound(&data, &model, cfg.sweep.time_offset_s, &noise, false)
        .map_err(|e| PlanError::Invalid(e.to_string()))?;
    let determined = b.time_offset_s.is_finite() && b.time_offset_s < UNDETERMINED_TAU_S;
    Ok(SweepPrediction {
        sweep: cfg.sweep.clone(),
        direction_sigma_deg: if determined {
            b.direction_deg
        } else {
            f64::INFINITY
        },
        time_offset_sigma_s: determined.then_some(b.time_offset_s),
        direction_known_offset_deg: b.direction_known_offset_deg,
        sphere_returns,
        seconds: cfg.sweep.duration_s(),
    })
}

/// The quickest sweep found and whether it reaches the targets.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSuggestion {
    /// The sweep and its prediction.
    pub prediction: SweepPrediction,
    /// Whether it reaches the targets.
    pub reached: bool,
    /// One sentence for the user.
    pub message: String,
}

/// The quickest sweep of `cfg`'s rig, span, ramps and lidar rate (forward and back, one
/// feed) whose σ(v) reaches `target_sigma_deg` and, when given, σ(τ) reaches
/// `target_offset_s` (module docs, "Search").
///
/// # Errors
/// A non-positive target, an invalid configuration.
pub fn suggest_sweep(
    cfg: &ContinuousConfig,
    target_sigma_deg: f64,
    target_offset_s: Option<f64>,
) -> Result<SweepSuggestion, PlanError> {
    let bad = |t: f64| !(t.is_finite() && t > 0.0);
    if bad(target_sigma_deg) || target_offset_s.is_some_and(bad) {
        return Err(PlanError::Invalid(format!(
            "targets {target_sigma_deg}° and {target_offset_s:?} s: must be > 0"
        )));
    }
    let with = |feed: f64, passes: usize| ContinuousConfig {
        base: cfg.base.clone(),
        sweep: Sweep {
            feeds_mm_s: vec![feed],
            passes,
            run_up: false,
            ..cfg.sweep.clone()
        },
    };
    // The factor by which two passes must be repeated: σ ∝ 1/√passes.
    let needed = |p: &SweepPrediction| {
        let mut ratio = (p.direction_sigma_deg / target_sigma_deg).powi(2);
        if let (Some(t), Some(s)) = (target_offset_s, p.time_offset_sigma_s) {
            ratio = ratio.max((s / t).powi(2));
        }
        ratio
    };
    let mut best: Option<(f64, f64, usize)> = None;
    for &feed in FEEDS_MM_S {
        let two = predict_sweep(&with(feed, 2))?;
        let ratio = needed(&two);
        if !ratio.is_finite() {
            continue;
        }
        let passes = (2.0 * ratio.ceil().max(1.0)) as usize;
        if passes > MAX_PASSES {
            continue;
        }
        let seconds = with(feed, passes).sweep.duration_s();
        if best.is_none_or(|(s, _, _)| seconds < s) {
            best = Some((seconds, feed, passes));
        }
    }
    let Some((_, feed, mut passes)) = best else {
        let p = predict_sweep(&with(FEEDS_MM_S[0], MAX_PASSES))?;
        return Ok(SweepSuggestion {
            message: format!(
                "no sweep of up to {MAX_PASSES} passes at {FEEDS_MM_S:?} mm/s reaches the target; the best is σ(v) ≈ {:.4}° in {:.0} s: a lidar with more returns on the ball, or a longer span, would help",
                p.direction_sigma_deg, p.seconds
            ),
            prediction: p,
            reached: false,
        });
    };
    // Check, adding passes while the scaling was optimistic.
    loop {
        let p = predict_sweep(&with(feed, passes))?;
        let reached = needed(&p) <= 1.0;
        if reached || passes + 2 > MAX_PASSES {
            let tau = p
                .time_offset_sigma_s
                .map_or("not determined".to_owned(), |s| {
                    format!("{:.3} ms", 1e3 * s)
                });
            return Ok(SweepSuggestion {
                message: format!(
                    "{passes} passes (forward and back) over {:.0}-{:.0} mm at {feed} mm/s: σ(v) ≈ {:.4}° (target {target_sigma_deg:.4}°), σ(τ) {tau}, about {:.1} s of sweep",
                    p.sweep.start_mm, p.sweep.end_mm, p.direction_sigma_deg, p.seconds
                ),
                prediction: p,
                reached,
            });
        }
        passes += 2;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::continuous::continuous_scenario;

    #[test]
    fn one_pass_at_one_speed_cannot_determine_the_offset_and_forward_and_back_can() {
        let one = continuous_scenario("continuous-one-pass").expect("named");
        let p = predict_sweep(&one).expect("valid");
        assert!(p.time_offset_sigma_s.is_none(), "{p:?}");
        assert!(p.usable_direction_sigma_deg().is_finite());
        let two = continuous_scenario("continuous").expect("named");
        let p = predict_sweep(&two).expect("valid");
        let s = p.time_offset_sigma_s.expect("determined forward and back");
        // The README's Monte Carlo bound of this sweep: 1.244 ms and 0.0619°.
        assert!((s - 1.244e-3).abs() < 0.15e-3, "{s}");
        assert!(
            (p.direction_sigma_deg - 0.0619).abs() < 0.008,
            "{}",
            p.direction_sigma_deg
        );
    }

    #[test]
    fn the_suggested_sweep_reaches_its_target() {
        let cfg = continuous_scenario("continuous").expect("named");
        let s = suggest_sweep(&cfg, 0.05, Some(1e-3)).expect("valid");
        assert!(s.reached, "{}", s.message);
        assert!(s.prediction.direction_sigma_deg <= 0.05, "{}", s.message);
        assert!(
            s.prediction.time_offset_sigma_s.is_some_and(|t| t <= 1e-3),
            "{}",
            s.message
        );
    }
}
