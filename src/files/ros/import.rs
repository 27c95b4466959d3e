//! A rosbag2 recording of a rig into a session: the lidar's `sensor_msgs/msg/LaserScan`
//! topic and the rail position from a `sensor_msgs/msg/JointState` (one named joint) or a
//! `std_msgs/msg/Float64` / `Float32` topic.
//!
//! Times. A scan's first return is at its `header.stamp` (the recorder's log time when the
//! stamp is zero) and return i at stamp + i·`time_increment` (or i·`scan_time`/n when the
//! driver leaves `time_increment` 0, or i/(n·rate) from the scans' own spacing when it gives
//! neither). A JointState sample is at its `header.stamp` (log time when zero); a Float64
//! sample, which has no header, at its log time. All times go on one clock whose origin is
//! the earliest of them.
//!
//! Ranges. LaserScan ranges are metres, angles radians counter-clockwise about z with x
//! forward (REP 103): railcal's lidar frame. A range outside [range_min, range_max] or not
//! finite is an invalid return (0). The rail position is `--rail-unit` (default m, SI as ROS
//! uses) times the sample, in mm.
//!
//! Capture time. The session's `captured_utc` is the first message's log time (the
//! recorder's system clock), left out when that is before 2000 (a simulated clock).
//!
//! Motion. A scan is *still* when the rail, interpolated over the scan's returns and every
//! sample within them, moves less than the standstill tolerance. Stop-and-go: consecutive
//! still scans at one position (within the tolerance) form a stop at their mean position;
//! scans while the rail moves are left out. Continuous: every scan within the rail track is
//! its own stop with per-return times, the stop's `rail_mm` the track at its first return,
//! and the track is every rail sample (formats.md "Continuous motion"). `Auto` takes
//! stop-and-go when at least half of the scans are still, else continuous.

use std::fmt;

use super::bag::Bag;
use super::msgs::{JointState, LaserScan, decode_float32, decode_float64, types};
use crate::model::{LidarInfo, Motion, RailInfo, RailToward, RailTrack, Scan, Session, Stop};

/// How to decide between stop-and-go and continuous.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MotionChoice {
    /// By the share of still scans (see the module docs).
    #[default]
    Auto,
    /// Group still scans into stops; leave out scans while the rail moves.
    StopAndGo,
    /// Every scan its own stop with per-return times and the rail track.
    Continuous,
}

/// Settings of [`import`].
#[derive(Debug, Clone, PartialEq)]
pub struct ImportOptions {
    /// The LaserScan topic.
    pub scan_topic: String,
    /// The rail topic (JointState, Float64 or Float32).
    pub rail_topic: String,
    /// The joint's name in a JointState topic; may be left out when it has one joint.
    pub joint: Option<String>,
    /// mm per unit of the rail samples. Default: 1000 (metres).
    pub rail_mm_per_unit: f64,
    /// Stop-and-go or continuous. Default: auto.
    pub motion: MotionChoice,
    /// Largest rail movement of a still scan, mm. Default: 0.05.
    pub standstill_mm: f64,
    /// The ball's radius, written into the session.
    pub sphere_radius_mm: Option<f64>,
    /// The session's `rail_toward`. Default: +z.
    pub rail_toward: RailToward,
}

impl ImportOptions {
    /// Defaults for the two topics.
    #[must_use]
    pub fn new(scan_topic: &str, rail_topic: &str) -> ImportOptions {
        ImportOptions {
            scan_topic: scan_topic.to_owned(),
            rail_topic: rail_topic.to_owned(),
            joint: None,
            rail_mm_per_unit: 1000.0,
            motion: MotionChoice::Auto,
            standstill_mm: 0.05,
            sphere_radius_mm: None,
            rail_toward: RailToward::PlusZ,
        }
    }
}

/// Why a bag could not become a session.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ImportError(pub String);

/// What the import did, for the user.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportSummary {
    /// LaserScan messages decoded.
    pub scans: usize,
    /// Rail samples decoded.
    pub rail_samples: usize,
    /// The motion chosen.
    pub motion: Motion,
    /// Whether `motion` was decided automatically.
    pub motion_auto: bool,
    /// Scans that were still.
    pub still_scans: usize,
    /// Scans left out because the rail moved during them (stop-and-go).
    pub moving_scans_left_out: usize,
    /// Scans left out because they lie outside the rail's track.
    pub outside_track: usize,
    /// Stops of the session.
    pub stops: usize,
    /// Span of the session's stops, mm.
    pub rail_span_mm: (f64, f64),
}

impl fmt::Display for ImportSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} scans, {} rail samples; {} ({}): {} stops from {:.3} to {:.3} mm",
            self.scans,
            self.rail_samples,
            self.motion.as_str(),
            if self.motion_auto {
                format!("{} of {} scans still", self.still_scans, self.scans)
            } else {
                "as asked".to_owned()
            },
            self.stops,
            self.rail_span_mm.0,
            self.rail_span_mm.1
        )?;
        if self.moving_scans_left_out > 0 {
            write!(
                f,
                "; {} scans taken while the rail moved left out",
                self.moving_scans_left_out
            )?;
        }
        if self.outside_track > 0 {
            write!(
                f,
                "; {} scans outside the rail's track left out",
                self.outside_track
            )?;
        }
        Ok(())
    }
}

/// A decoded scan on the bag's clock (absolute seconds; the origin is set later).
struct TimedScan {
    t_s: Vec<f64>,
    angle_deg: Vec<f64>,
    range_mm: Vec<f64>,
    intensity: Option<Vec<f64>>,
}

/// Nanoseconds to seconds.
fn ns_to_s(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The stamp in seconds, or the log time when the stamp is zero.
fn stamp_or_log(stamp: super::msgs::Time, log_time_ns: u64) -> f64 {
    if stamp.sec == 0 && stamp.nanosec == 0 {
        ns_to_s(log_time_ns)
    } else {
        stamp.seconds()
    }
}

fn decode_scans(bag: &Bag, topic: usize) -> Result<Vec<TimedScan>, ImportError> {
    let mut raw: Vec<(f64, LaserScan)> = Vec::new();
    for (i, m) in bag.messages.iter().filter(|m| m.topic == topic).enumerate() {
        let scan = LaserScan::decode(&m.data)
            .map_err(|e| ImportError(format!("LaserScan message {i}: {e}")))?;
        raw.push((stamp_or_log(scan.header.stamp, m.log_time_ns), scan));
    }
    raw.sort_by(|a, b| a.0.total_cmp(&b.0));
    // The scans' own period, for drivers that give neither time_increment nor scan_time.
    let period_s = {
        let mut gaps: Vec<f64> = raw
            .windows(2)
            .map(|w| w[1].0 - w[0].0)
            .filter(|g| *g > 0.0)
            .collect();
        gaps.sort_by(f64::total_cmp);
        gaps.get(gaps.len() / 2).copied().unwrap_or(0.0)
    };
    Ok(raw
        .into_iter()
        .map(|(t0, s)| {
            let n = s.ranges.len();
            let dt = if s.time_increment.is_finite() && s.time_increment > 0.0 {
                f64::from(s.time_increment)
            } else if s.scan_time.is_finite() && s.scan_time > 0.0 && n > 0 {
                f64::from(s.scan_time) / n as f64
            } else if n > 0 {
                period_s / n as f64
            } else {
                0.0
            };
            let (lo, hi) = (f64::from(s.range_min), f64::from(s.range_max));
            let range_mm = s
                .ranges
                .iter()
                .map(|&r| {
                    let r = f64::from(r);
                    let valid = r.is_finite() && r > 0.0 && r >= lo && (hi <= 0.0 || r <= hi);
                    if valid { r * 1000.0 } else { 0.0 }
                })
                .collect();
            let a0 = f64::from(s.angle_min);
            let da = f64::from(s.angle_increment);
            TimedScan {
                t_s: (0..n).map(|i| t0 + i as f64 * dt).collect(),
                angle_deg: (0..n).map(|i| (a0 + i as f64 * da).to_degrees()).collect(),
                range_mm,
                intensity: (s.intensities.len() == n && n > 0)
                    .then(|| s.intensities.iter().map(|&v| f64::from(v)).collect()),
            }
        })
        .filter(|s| !s.t_s.is_empty())
        .collect())
}

/// Rail samples (absolute seconds, mm), sorted, one per time.
fn decode_rail(
    bag: &Bag,
    topic: usize,
    opts: &ImportOptions,
) -> Result<Vec<(f64, f64)>, ImportError> {
    let info = &bag.topics[topic];
    let mut samples = Vec::new();
    let mut joint_index: Option<usize> = None;
    for (i, m) in bag.messages.iter().filter(|m| m.topic == topic).enumerate() {
        let (t, value) = match info.type_name.as_str() {
            types::JOINT_STATE => {
                let js = JointState::decode(&m.data)
                    .map_err(|e| ImportError(format!("JointState message {i}: {e}")))?;
                let k = match (&opts.joint, joint_index) {
                    (Some(name), _) => js.name.iter().position(|n| n == name).ok_or_else(|| {
                        ImportError(format!(
                            "{}: message {i} has no joint {name:?} (its joints: {:?})",
                            info.name, js.name
                        ))
                    })?,
                    (None, Some(k)) => k,
                    (None, None) if js.name.len() == 1 => 0,
                    (None, None) => {
                        return Err(ImportError(format!(
                            "{} has joints {:?}: say which one is the rail with --joint",
                            info.name, js.name
                        )));
                    }
                };
                joint_index = Some(k);
                let Some(&p) = js.position.get(k) else {
                    return Err(ImportError(format!(
                        "{}: message {i} has no position for joint {}",
                        info.name, k
                    )));
                };
                (stamp_or_log(js.header.stamp, m.log_time_ns), p)
            }
            types::FLOAT64 => (
                ns_to_s(m.log_time_ns),
                decode_float64(&m.data)
                    .map_err(|e| ImportError(format!("Float64 message {i}: {e}")))?,
            ),
            types::FLOAT32 => (
                ns_to_s(m.log_time_ns),
                decode_float32(&m.data)
                    .map_err(|e| ImportError(format!("Float32 message {i}: {e}")))?,
            ),
            other => {
                return Err(ImportError(format!(
                    "{} is {other:?}: the rail topic must be {}, {} or {}",
                    info.name,
                    types::JOINT_STATE,
                    types::FLOAT64,
                    types::FLOAT32
                )));
            }
        };
        if t.is_finite() && value.is_finite() {
            samples.push((t, value * opts.rail_mm_per_unit));
        }
    }
    samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    // One sample per time (the track's times must increase strictly).
    samples.dedup_by(|b, a| b.0 <= a.0);
    Ok(samples)
}

/// Linear interpolation of the samples at t (`None` outside them).
fn rail_at(samples: &[(f64, f64)], t: f64) -> Option<f64> {
    let first = samples.first()?;
    let last = samples.last()?;
    if t < first.0 || t > last.0 {
        return None;
    }
    let j = samples
        .partition_point(|s| s.0 <= t)
        .clamp(1, samples.len() - 1);
    let (a, b) = (samples[j - 1], samples[j]);
    let w = if b.0 > a.0 {
        (t - a.0) / (b.0 - a.0)
    } else {
        0.0
    };
    Some(a.1 + w * (b.1 - a.1))
}

/// The rail's (min, max) over [t0, t1]: the interpolated ends and every sample between.
fn rail_range(samples: &[(f64, f64)], t0: f64, t1: f64) -> Option<(f64, f64)> {
    let (a, b) = (rail_at(samples, t0)?, rail_at(samples, t1)?);
    let inside = samples.iter().filter(|s| s.0 > t0 && s.0 < t1).map(|s| s.1);
    Some(inside.fold((a.min(b), a.max(b)), |(lo, hi), x| (lo.min(x), hi.max(x))))
}

/// Log times before this (2000-01-01T00:00:00Z, Unix seconds) are no wall-clock time.
const EARLIEST_WALL_CLOCK_S: u64 = 946_684_800;

/// When the recording began: the first kept message's log time, as RFC 3339 UTC. rosbag2
/// logs the recorder's system time; a bag recorded on a simulated clock (`use_sim_time`)
/// has times near 0, which are no date, and gives `None`.
fn recorded_utc(bag: &Bag) -> Option<String> {
    let first_s = bag.messages.first()?.log_time_ns / 1_000_000_000;
    (first_s >= EARLIEST_WALL_CLOCK_S)
        .then(|| crate::report::format_rfc3339(i64::try_from(first_s).unwrap_or(i64::MAX)))
}

/// The bag's scans and rail topic as a session.
///
/// # Errors
/// A topic missing (the message lists what the bag holds), of the wrong type, no scan or
/// fewer than two rail samples, an undecodable message, or no scan left to make a stop.
pub fn import(bag: &Bag, opts: &ImportOptions) -> Result<(Session, ImportSummary), ImportError> {
    let find = |name: &str, what: &str| {
        bag.topic(name).ok_or_else(|| {
            ImportError(format!(
                "no {what} topic {name:?} in the bag; it holds:\n{}",
                bag.describe_topics()
            ))
        })
    };
    let scan_topic = find(&opts.scan_topic, "scan")?;
    let rail_topic = find(&opts.rail_topic, "rail")?;
    let scan_type = &bag.topics[scan_topic].type_name;
    if scan_type != types::LASER_SCAN {
        return Err(ImportError(format!(
            "{} is {scan_type:?}, not {}",
            opts.scan_topic,
            types::LASER_SCAN
        )));
    }
    let scans = decode_scans(bag, scan_topic)?;
    let rail = decode_rail(bag, rail_topic, opts)?;
    if scans.is_empty() {
        return Err(ImportError(format!(
            "{} has no LaserScan with returns",
            opts.scan_topic
        )));
    }
    if rail.len() < 2 {
        return Err(ImportError(format!(
            "{} has {} rail sample(s): at least two are needed",
            opts.rail_topic,
            rail.len()
        )));
    }
    // Classify the scans against the rail.
    let tol = opts.standstill_mm.max(0.0);
    let ranges: Vec<Option<(f64, f64)>> = scans
        .iter()
        .map(|s| rail_range(&rail, s.t_s[0], s.t_s[s.t_s.len() - 1]))
        .collect();
    let outside = ranges.iter().filter(|r| r.is_none()).count();
    let still: Vec<bool> = ranges
        .iter()
        .map(|r| r.is_some_and(|(lo, hi)| hi - lo <= tol))
        .collect();
    let still_count = still.iter().filter(|s| **s).count();
    let in_track = scans.len() - outside;
    let motion = match opts.motion {
        MotionChoice::StopAndGo => Motion::StopAndGo,
        MotionChoice::Continuous => Motion::Continuous,
        MotionChoice::Auto if 2 * still_count >= in_track => Motion::StopAndGo,
        MotionChoice::Auto => Motion::Continuous,
    };
    let origin = scans[0].t_s[0].min(rail[0].0);
    let mut stops: Vec<Stop> = Vec::new();
    let mut moving_left_out = 0;
    match motion {
        Motion::StopAndGo => {
            // (sum of positions, count) of the stop being built.
            let mut open: Option<(f64, usize)> = None;
            for ((scan, range), is_still) in scans.iter().zip(&ranges).zip(&still) {
                let Some((lo, hi)) = range else { continue };
                if !is_still {
                    moving_left_out += 1;
                    open = None;
                    continue;
                }
                let x = 0.5 * (lo + hi);
                let joins = open.is_some_and(|(sum, n)| (x - sum / n as f64).abs() <= tol)
                    && !stops.is_empty();
                let out = Scan {
                    angle_deg: scan.angle_deg.clone(),
                    range_mm: scan.range_mm.clone(),
                    intensity: scan.intensity.clone(),
                    t_s: None,
                };
                if let (true, Some((sum, n)), Some(stop)) = (joins, open, stops.last_mut()) {
                    stop.scans.push(out);
                    open = Some((sum + x, n + 1));
                    stop.rail_mm = (sum + x) / (n + 1) as f64;
                } else {
                    stops.push(Stop {
                        rail_mm: x,
                        scans: vec![out],
                    });
                    open = Some((x, 1));
                }
            }
        }
        Motion::Continuous => {
            for (scan, range) in scans.iter().zip(&ranges) {
                if range.is_none() {
                    continue;
                }
                let rail_mm = rail_at(&rail, scan.t_s[0]).unwrap_or(0.0);
                stops.push(Stop {
                    rail_mm,
                    scans: vec![Scan {
                        angle_deg: scan.angle_deg.clone(),
                        range_mm: scan.range_mm.clone(),
                        intensity: scan.intensity.clone(),
                        t_s: Some(scan.t_s.iter().map(|t| t - origin).collect()),
                    }],
                });
            }
        }
    }
    if stops.is_empty() {
        return Err(ImportError(format!(
            "no scan of {} could be placed on the rail ({} outside the rail samples' time span, \
             {} taken while it moved): check the topics and their clocks",
            opts.scan_topic, outside, moving_left_out
        )));
    }
    let span = stops
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
            (lo.min(s.rail_mm), hi.max(s.rail_mm))
        });
    let angle_step_deg = scans
        .first()
        .and_then(|s| s.angle_deg.windows(2).next().map(|w| (w[1] - w[0]).abs()))
        .filter(|d| *d > 0.0);
    let summary = ImportSummary {
        scans: scans.len(),
        rail_samples: rail.len(),
        motion,
        motion_auto: opts.motion == MotionChoice::Auto,
        still_scans: still_count,
        moving_scans_left_out: moving_left_out,
        outside_track: outside,
        stops: stops.len(),
        rail_span_mm: span,
    };
    let session = Session {
        sphere_radius_mm: opts.sphere_radius_mm,
        rail_toward: opts.rail_toward,
        lidar: Some(LidarInfo {
            model: Some(format!("LaserScan {}", opts.scan_topic)),
            range_resolution_mm: None,
            angle_step_deg,
            extra: serde_json::Map::new(),
        }),
        rail: Some(RailInfo {
            model: Some(format!("ROS {}", bag.topics[rail_topic].type_name)),
            axis: opts.joint.clone(),
            extra: serde_json::Map::new(),
        }),
        notes: Some(format!(
            "imported from a rosbag2 recording: {} and {}",
            opts.scan_topic, opts.rail_topic
        )),
        captured_utc: recorded_utc(bag),
        motion,
        rail_track: (motion == Motion::Continuous).then(|| RailTrack {
            t_s: rail.iter().map(|s| s.0 - origin).collect(),
            rail_mm: rail.iter().map(|s| s.1).collect(),
        }),
        stops,
    };
    Ok((session, summary))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::ros::bag::BagMessage;

    fn bag_at(log_time_ns: u64) -> Bag {
        Bag {
            topics: Vec::new(),
            messages: vec![BagMessage {
                topic: 0,
                log_time_ns,
                data: Vec::new(),
            }],
        }
    }

    #[test]
    fn the_recording_time_is_the_first_log_time_on_a_wall_clock_only() {
        // 2026-12-18T16:20:05.5Z in ns.
        let ns = 1_797_610_805_500_000_000;
        assert_eq!(
            recorded_utc(&bag_at(ns)).as_deref(),
            Some("2026-12-18T16:20:05Z")
        );
        // A simulated clock (100 s after its start) is no date.
        assert_eq!(recorded_utc(&bag_at(100_002_000_000)), None);
        assert_eq!(recorded_utc(&Bag::default()), None);
    }
}
