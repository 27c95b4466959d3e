//! Revolution assembly and mounting, shared by every lidar protocol.
//!
//! A decoder yields [`LidarSample`]s in measurement order, in our convention (angles
//! counter-clockwise seen from +z, degrees, of the *device*). [`RevolutionAssembler`] cuts
//! that stream into complete revolutions and applies the unit's [`Mounting`] to every angle
//! before it stores anything, emitting [`Scan`]s.
//!
//! # Where a revolution ends
//!
//! The device angle θ is unwrapped: u accumulates each step θ_k − θ_{k−1} taken into
//! (−180°, 180°], so a step across 0° counts as a small step, not a jump of 360° (u is kept
//! as θ plus whole turns, so it does not drift). The sweep
//! direction s (±1; a clockwise vendor converted to our convention sweeps with s = −1) is
//! read from the stream once the unwrapped angle has moved [`DIRECTION_SWEEP_DEG`] from the
//! first sample. In progress units p = s·u, a revolution ends at each multiple of 360°, i.e.
//! where the device angle passes 0°, and the next boundary is always one turn after the
//! last one: samples that jitter back across 0° stay in the revolution they fell in and do
//! not start another. Missing frames only leave a gap in the revolution they belong to (a
//! gap that spans 0° still ends it). A gap of 180° or more cannot be unwrapped and is read
//! as the shorter way round.
//!
//! Where the protocol marks a revolution start (Delta-2: start angle 0; RPLIDAR: the S
//! bit), that mark also cuts, once the current revolution has swept at least
//! [`FLAG_MIN_SWEEP_DEG`] (so a mark next to the angle wrap does not cut twice), and the
//! next boundary moves one turn after the mark.
//!
//! Everything before the first boundary is a partial revolution and is dropped (counted),
//! even when it happens to start exactly at 0°.
//!
//! Within a [`Scan`] the returns keep their measurement order. Samples pushed with a time
//! ([`RevolutionAssembler::push_timed`], e.g. from [`super::timing::FrameStamper`]) fill
//! the scan's `t_s` in step with `angle_deg`; a revolution that holds a sample without a
//! time has no `t_s`.

use super::{LidarSample, ScanFrame, normalize_deg};
use crate::model::{LidarInfo, Scan};

/// Unwrapped sweep from the first sample after which the sweep direction is decided.
pub const DIRECTION_SWEEP_DEG: f64 = 30.0;
/// Least sweep of the current revolution for a protocol start mark to cut it.
pub const FLAG_MIN_SWEEP_DEG: f64 = 180.0;
/// Most samples one revolution may hold (STL-27L: 21600 samples/s, so this allows a turn
/// slower than 0.1 Hz). A stream that stops turning (a stalled motor whose angles only
/// jitter) would otherwise grow without bound: past this, the revolution in progress is
/// dropped (counted) and the assembler waits for the next cut as at the start.
pub const MAX_SAMPLES_PER_REVOLUTION: usize = 1 << 18;
/// The key under which [`Mounting::record`] stores itself in [`LidarInfo::extra`].
pub const MOUNTING_KEY: &str = "mounting";

/// The warning for revolutions whose every return is 0 (no valid range at all): a covered
/// lidar, one still spinning up, or one in a space with nothing in range. Such revolutions
/// are kept (they are what the lidar saw) and the user is told; `None` when `empty` is 0.
///
/// ```
/// use railcal::device::lidar::revolution::empty_revolutions_warning;
/// assert!(empty_revolutions_warning(0, 5).is_none());
/// let w = empty_revolutions_warning(2, 5).unwrap();
/// assert!(w.starts_with("2 of 5 revolutions have no return"), "{w}");
/// ```
pub fn empty_revolutions_warning(empty: usize, total: usize) -> Option<String> {
    (empty > 0).then(|| {
        format!(
            "{empty} of {total} revolution{} have no return (every range is 0): is the lidar covered, still spinning up, or facing nothing in range? They are kept as recorded",
            if total == 1 { "" } else { "s" }
        )
    })
}

/// How a lidar is mounted: θ_ours = normalise(±θ_device + offset).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Mounting {
    /// The unit is upside down: its angles are mirrored (θ → −θ) before the offset.
    pub mirrored: bool,
    /// Added after mirroring, degrees (must be finite).
    pub angle_offset_deg: f64,
}

impl Mounting {
    /// The mounted angle in [0, 360): (mirrored ? −θ : θ) + offset, normalised. A non-finite
    /// input or offset gives NaN.
    pub fn apply_deg(&self, device_angle_deg: f64) -> f64 {
        let a = if self.mirrored {
            -device_angle_deg
        } else {
            device_angle_deg
        };
        let r = normalize_deg(a + self.angle_offset_deg);
        if r.is_finite() { r } else { f64::NAN }
    }

    /// Whether the offset is finite (a non-finite one would turn every angle into NaN).
    pub fn is_valid(&self) -> bool {
        self.angle_offset_deg.is_finite()
    }

    /// The description stored in a session's `lidar` metadata:
    /// `{"mirrored": bool, "angle_offset_deg": number}` (keys come out sorted).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "mirrored": self.mirrored,
            "angle_offset_deg": self.angle_offset_deg,
        })
    }

    /// Records this mounting in `info.extra["mounting"]`, replacing any earlier entry.
    pub fn record(&self, info: &mut LidarInfo) {
        info.extra.insert(MOUNTING_KEY.to_owned(), self.to_json());
    }

    /// Reads a mounting recorded by [`Mounting::record`]; `None` when there is none or it is
    /// not of that shape (both fields required, the offset finite).
    pub fn from_info(info: &LidarInfo) -> Option<Mounting> {
        let m = info.extra.get(MOUNTING_KEY)?.as_object()?;
        let mounting = Mounting {
            mirrored: m.get("mirrored")?.as_bool()?,
            angle_offset_deg: m.get("angle_offset_deg")?.as_f64()?,
        };
        mounting.is_valid().then_some(mounting)
    }
}

/// Counters of a [`RevolutionAssembler`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RevolutionStats {
    /// Complete revolutions emitted.
    pub revolutions: u64,
    /// Samples of the partial first revolution, dropped.
    pub partial_samples_dropped: u64,
    /// Samples with a non-finite angle, dropped.
    pub invalid_samples_dropped: u64,
    /// Samples of revolutions that grew past [`MAX_SAMPLES_PER_REVOLUTION`] (or of a
    /// stream whose direction could not be told within that many samples), dropped.
    pub overlong_samples_dropped: u64,
}

/// The sweep direction, once known.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Sweep {
    /// Not decided yet: samples wait in `undecided` with their unwrapped angle and flag.
    Undecided,
    /// Decided: s = `sign`; the next cut happens when s·u reaches `next_boundary`.
    Decided {
        /// ±1.
        sign: f64,
        /// Progress (s·u) at which the current revolution ends.
        next_boundary: f64,
        /// Progress at the first sample of the current revolution.
        revolution_start: f64,
    },
}

/// Cuts a sample stream into complete revolutions (see the module docs for the rule) and
/// applies the mounting.
#[derive(Debug, Clone)]
pub struct RevolutionAssembler {
    mounting: Mounting,
    sweep: Sweep,
    /// Last device angle seen and the unwrapped angle there.
    last: Option<(f64, f64)>,
    /// Unwrapped angle of the first sample.
    first_u: f64,
    /// Samples seen while the direction is undecided: (sample, time, unwrapped angle,
    /// start mark).
    undecided: Vec<(LidarSample, Option<f64>, f64, bool)>,
    /// Whether the current revolution is the partial first one.
    in_first_partial: bool,
    current: Scan,
    stats: RevolutionStats,
}

impl RevolutionAssembler {
    /// An assembler applying `mounting` to every stored angle.
    pub fn new(mounting: Mounting) -> Self {
        RevolutionAssembler {
            mounting,
            sweep: Sweep::Undecided,
            last: None,
            first_u: 0.0,
            undecided: Vec::new(),
            in_first_partial: true,
            current: empty_scan(),
            stats: RevolutionStats::default(),
        }
    }

    /// The mounting applied.
    pub fn mounting(&self) -> Mounting {
        self.mounting
    }

    /// Counters so far.
    pub fn stats(&self) -> RevolutionStats {
        self.stats
    }

    /// Returns collected for the revolution in progress (not yet emitted).
    pub fn in_progress_len(&self) -> usize {
        self.current.angle_deg.len() + self.undecided.len()
    }

    /// Adds every sample of `frame`, the protocol's start mark applying to its first sample,
    /// and appends completed revolutions to `out`.
    pub fn push_frame<F: ScanFrame + ?Sized>(&mut self, frame: &F, out: &mut Vec<Scan>) {
        self.push_frame_timed(frame, &[], out);
    }

    /// As [`RevolutionAssembler::push_frame`], sample i timed `t_s[i]` (samples past the
    /// end of `t_s` untimed).
    pub fn push_frame_timed<F: ScanFrame + ?Sized>(
        &mut self,
        frame: &F,
        t_s: &[f64],
        out: &mut Vec<Scan>,
    ) {
        let mut mark = frame.starts_revolution();
        for (i, s) in frame.samples().iter().enumerate() {
            if let Some(scan) = self.push_timed(*s, t_s.get(i).copied(), mark) {
                out.push(scan);
            }
            mark = false;
        }
    }

    /// Adds one sample (device angle, our convention); `starts_revolution` is the protocol's
    /// start mark, `false` where it has none. Returns the revolution this sample completes,
    /// if any.
    pub fn push(&mut self, sample: LidarSample, starts_revolution: bool) -> Option<Scan> {
        self.push_timed(sample, None, starts_revolution)
    }

    /// As [`RevolutionAssembler::push`], with the sample's time (seconds on the session's
    /// clock) stored in the scan's `t_s`. Times must come non-decreasing for the scan's
    /// `t_s` to be.
    pub fn push_timed(
        &mut self,
        sample: LidarSample,
        t_s: Option<f64>,
        starts_revolution: bool,
    ) -> Option<Scan> {
        if !sample.angle_deg.is_finite() {
            self.stats.invalid_samples_dropped += 1;
            return None;
        }
        let angle = normalize_deg(sample.angle_deg);
        let u = match self.last {
            None => {
                self.first_u = angle;
                angle
            }
            Some((last_angle, last_u)) => {
                // Snap to angle + whole turns so that u does not drift: a sample at exactly
                // 0° lands exactly on a boundary however many steps came before.
                let drifting = last_u + wrap_step(angle - last_angle);
                angle + 360.0 * ((drifting - angle) / 360.0).round()
            }
        };
        self.last = Some((angle, u));
        let sample = LidarSample {
            angle_deg: angle,
            ..sample
        };
        match self.sweep {
            Sweep::Decided { .. } => self.place(sample, t_s, u, starts_revolution),
            Sweep::Undecided => {
                if self.undecided.len() >= MAX_SAMPLES_PER_REVOLUTION {
                    // Not turning: start over from this sample.
                    self.stats.overlong_samples_dropped += self.undecided.len() as u64;
                    self.undecided.clear();
                    self.first_u = u;
                }
                self.undecided.push((sample, t_s, u, starts_revolution));
                if (u - self.first_u).abs() < DIRECTION_SWEEP_DEG {
                    return None;
                }
                let sign = if u > self.first_u { 1.0 } else { -1.0 };
                self.sweep = Sweep::Decided {
                    sign,
                    next_boundary: ((sign * self.first_u) / 360.0).floor() * 360.0 + 360.0,
                    revolution_start: sign * self.first_u,
                };
                // At most one revolution can end within the first DIRECTION_SWEEP_DEG.
                let mut done = None;
                for (s, t, u, mark) in std::mem::take(&mut self.undecided) {
                    if let Some(scan) = self.place(s, t, u, mark) {
                        done = Some(scan);
                    }
                }
                done
            }
        }
    }

    /// Files one sample once the direction is known.
    fn place(&mut self, sample: LidarSample, t_s: Option<f64>, u: f64, mark: bool) -> Option<Scan> {
        let Sweep::Decided {
            sign,
            next_boundary,
            revolution_start,
        } = self.sweep
        else {
            return None;
        };
        let p = sign * u;
        let crossed = p >= next_boundary;
        let marked = mark && (self.in_first_partial || p - revolution_start >= FLAG_MIN_SWEEP_DEG);
        let mut done = None;
        if crossed || marked {
            let mut boundary = if crossed { next_boundary } else { p };
            while boundary + 360.0 <= p {
                boundary += 360.0;
            }
            let finished = std::mem::replace(&mut self.current, empty_scan());
            if self.in_first_partial {
                self.stats.partial_samples_dropped += finished.angle_deg.len() as u64;
            } else if !finished.angle_deg.is_empty() {
                self.stats.revolutions += 1;
                done = Some(finished);
            }
            self.in_first_partial = false;
            self.sweep = Sweep::Decided {
                sign,
                next_boundary: boundary + 360.0,
                revolution_start: p,
            };
        }
        if self.current.angle_deg.len() >= MAX_SAMPLES_PER_REVOLUTION {
            // Not turning any more: drop what there is and wait for a cut, as at the start.
            self.stats.overlong_samples_dropped += self.current.angle_deg.len() as u64;
            self.current = empty_scan();
            self.in_first_partial = true;
        }
        // A revolution is timed when its first sample is; one untimed sample untimes it.
        match (t_s, self.current.angle_deg.is_empty()) {
            (Some(t), true) => self.current.t_s = Some(vec![t]),
            (Some(t), false) => {
                if let Some(times) = self.current.t_s.as_mut() {
                    times.push(t);
                }
            }
            (None, _) => self.current.t_s = None,
        }
        self.current
            .angle_deg
            .push(self.mounting.apply_deg(sample.angle_deg));
        self.current.range_mm.push(sample.range_mm);
        if let Some(i) = self.current.intensity.as_mut() {
            i.push(sample.intensity);
        }
        done
    }
}

/// An empty scan with an intensity column.
fn empty_scan() -> Scan {
    Scan {
        angle_deg: Vec::new(),
        range_mm: Vec::new(),
        intensity: Some(Vec::new()),
        t_s: None,
    }
}

/// A difference of angles taken into (−180°, 180°].
pub(crate) fn wrap_step(diff_deg: f64) -> f64 {
    // Differences of two angles in [0, 360) lie in (−360, 360): no division needed there.
    let d = if (0.0..360.0).contains(&diff_deg) {
        diff_deg
    } else if (-360.0..0.0).contains(&diff_deg) {
        diff_deg + 360.0
    } else {
        diff_deg.rem_euclid(360.0)
    };
    if d > 180.0 { d - 360.0 } else { d }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_step_range() {
        assert_eq!(wrap_step(359.0), -1.0);
        assert_eq!(wrap_step(-359.0), 1.0);
        assert_eq!(wrap_step(180.0), 180.0);
        assert_eq!(wrap_step(-180.0), 180.0);
        assert_eq!(wrap_step(10.0), 10.0);
        assert_eq!(wrap_step(-10.0), -10.0);
        assert_eq!(wrap_step(730.0), 10.0);
        assert_eq!(wrap_step(-0.5), -0.5);
    }

    #[test]
    fn mounting_apply() {
        let plain = Mounting::default();
        assert_eq!(plain.apply_deg(10.0), 10.0);
        let mirrored = Mounting {
            mirrored: true,
            angle_offset_deg: 0.0,
        };
        assert_eq!(mirrored.apply_deg(10.0), 350.0);
        assert_eq!(mirrored.apply_deg(0.0), 0.0);
        let both = Mounting {
            mirrored: true,
            angle_offset_deg: 90.0,
        };
        // Mirror first, then offset: −10 + 90 = 80.
        assert_eq!(both.apply_deg(10.0), 80.0);
        let offset = Mounting {
            mirrored: false,
            angle_offset_deg: -370.0,
        };
        assert!((offset.apply_deg(5.0) - 355.0).abs() < 1e-12);
        let bad = Mounting {
            mirrored: false,
            angle_offset_deg: f64::INFINITY,
        };
        assert!(!bad.is_valid());
        assert!(bad.apply_deg(1.0).is_nan());
    }
}
