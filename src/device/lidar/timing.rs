//! Return timing: when each lidar return was measured, in seconds of the host's clock.
//!
//! Sans-IO like the decoders: the caller reads a chunk, stamps it with the host clock and
//! says where in the chunk each frame ended ([`feed_located`], or [`feed_whole_located`]
//! for a decoder that must see a chunk whole); nothing here reads a clock.
//! A continuous capture places every return on the rail track at its own time, so
//! *jitter* and *drift* of these times matter; a constant latency does not (the solver
//! estimates one constant lidar–rail time offset).
//!
//! # Receipt: when a frame's last byte arrived
//!
//! A chunk of n bytes stamped h on receipt ends with the byte that arrived last. Bytes go
//! over the wire one after the other, τ_b = 10 bits / baud each (8N1), so byte i of the
//! chunk arrived at about h − (n − 1 − i)·τ_b ([`byte_arrival_s`]). The frame that byte i
//! completes arrived then. That estimate is never early: the adapter and the OS only add
//! delay (a USB-serial adapter holds bytes up to its latency timer, 1–16 ms, and delivers
//! them in bursts), and idle line time between frames inside the chunk makes the earlier
//! frames of a burst look later still.
//!
//! # One model for both kinds of time: a line under the points
//!
//! Each timed frame gives a pair (x, h): h its receipt estimate above, x a clock of the
//! *device* that advances steadily — the device's own timestamp where the protocol has
//! one (LDROBOT), else the rotation itself (the unwrapped angle in turns; the motor turns
//! at a steady rate). Then
//!
//! > h_k = a + b·x_k + d_k,  d_k ≥ 0,
//!
//! with a a constant latency, b the host seconds per device second (1 ± 10⁻⁴ for two
//! crystals) or per turn (the rotation period), and d_k the delivery delay, which is
//! never negative. Least squares would put the line through the *middle* of the delays
//! (biased by their mean, which changes with bursts); the right estimate is a line
//! *under* all points that hugs the earliest ones. Over a sliding window of points, solve
//! the linear programme
//!
//! > minimise Σ_k (h_k − a − b·x_k)  subject to  h_k ≥ a + b·x_k for every k
//!
//! (Moon, Skelly & Towsley 1999, "Estimation and removal of clock skew from network
//! delay measurements", the LP skew estimator). The objective is N·(h̄ − a − b·x̄), so it
//! maximises the line's height at x̄, the mean x of the window, among lines below every
//! point: the answer is the edge of the lower convex hull of the points above x̄
//! ([`LowerEnvelope::line`]; Andrew's monotone chain, O(N) since the points arrive in x
//! order, redone once 1/[`LP_REFIT_FRACTION`] of the window is new, so the cost per frame
//! is flat). Only the points with the least delay touch the hull, so bursts and late
//! outliers do not move it; the slope b follows clock drift (±100 ppm is 18 ms over a
//! 3-minute sweep, and it is absorbed) because the window slides.
//!
//! For the rotation the slope (the period) comes from this LP over
//! [`ReceiptConfig::window_turns`], but the line is then shifted to touch the lowest of
//! the newest [`ReceiptConfig::anchor_turns`] only ([`LowerEnvelope::new`]'s anchor), so
//! that a slowly changing motor speed is followed.
//!
//! The return's time is then the line at the return's own x: a + b·x. What remains:
//! - the least delay in the window (the adapter's minimum latency, a constant);
//! - with a device clock: its quantisation (LDROBOT: 1 ms steps; the envelope hugs the
//!   low edge of the step, so [`DeviceClockMapper`] maps the step's middle, leaving a
//!   uniform ±0.5 ms, σ ≈ 0.29 ms). Over a few dozen frames the motor's speed is
//!   constant, so the ticks are first smoothed by a least-squares line against the
//!   rotation ([`DeviceClockMapper::observe_frame`], [`TICK_SMOOTH_FRAMES`]), which takes
//!   most of that out. On synthetic streams over 3 minutes at ±100 ppm behind adapters
//!   flushing every 3–16 ms: 0.06–0.21 ms RMS, at most 1.0 ms (raw ticks: 0.29–0.38 ms
//!   RMS, at most 1.3 ms; continuous device times, i.e. the envelope itself: 0.04–0.11 ms
//!   RMS, at most 0.7 ms);
//! - with the rotation as the clock: how far the motor's speed wanders from constant
//!   within the window, and how rarely a bursty adapter delivers a frame with almost no
//!   delay. On synthetic streams (tests/suite/lidar_timing.rs) a steady 10 Hz Delta-2
//!   behind adapters flushing every 1–16 ms is timed to 0.3–1.0 ms RMS (max 1–4 ms),
//!   where stamping each return with its chunk's receipt is 8–12 ms RMS; a ±1 % speed
//!   wander over a 2 s cycle costs about 2 ms RMS (max 6 ms). A device clock has
//!   neither problem, which is why it is preferred where the protocol has one.
//!
//! # A frame's returns
//!
//! A frame's returns were measured before it was sent, one after the other as the head
//! turned. With the rotation as the clock each return is simply at the line at its own
//! angle. With a device clock the frame's timestamp is mapped and the returns before the
//! frame's last one are spread back by their angle at the frame's reported rotation speed
//! (in host seconds: times the fitted slope); were the timestamp another return's than the
//! last, that would only be a constant. The time of the frame's transfer itself
//! (e.g. 47 bytes, 2 ms at 230400 baud) is a constant and left in the latency.
//!
//! # Locking, gaps and resets
//!
//! [`TrackedLine`] gates each new pair against the current line: a pair more than
//! [`TrackConfig::max_early_s`] below it or more than the late bound above it is not used
//! for the line ([`Verdict`]). A late frame is still timed by the rotation line (its angle
//! is the device's word, only its delivery was late); an early one, and any frame the
//! device clock rejects, falls back to the next kind of time. While the line is not
//! locked yet, an early pair only means the earlier ones were late, and learning starts
//! over from it. Once locked, rejections that persist (at least
//! [`TrackConfig::relock_after`] pairs over [`TrackConfig::relock_after_s`] of host time)
//! mean the device clock was reset, the gap was longer than the counter's wrap (LDROBOT:
//! 30 s), or turns were lost: the line starts over from the rejected pairs (a *re-lock*).
//! A burst of late pairs (a descheduled reader catching up) spans little host time and
//! does not re-lock.
//!
//! [`FrameStamper`] takes the first that applies: the device clock (locked, pair
//! consistent), the rotation line (locked; consistent or late), the frame's raw receipt
//! estimate (before anything is locked, about the first turn, or for an early frame). It
//! makes every time it hands out non-decreasing (a later
//! return never gets an earlier time), so a scan cut anywhere keeps non-decreasing
//! times.
//!
//! ```
//! use railcal::device::lidar::timing::{DeviceClockMapper, TrackConfig};
//! // A device 50 ppm fast whose timestamps (ms, wrapping at 30000) start at 29 990 ms,
//! // received with 0–3 ms of delay.
//! let mut m = DeviceClockMapper::new(30000, TrackConfig::device_clock(1.0));
//! let mut worst: f64 = 0.0;
//! for k in 0..3000u32 {
//!     let true_host_s = 0.1 + 0.002 * f64::from(k);
//!     let device_ms = 29_990.0 + true_host_s * 1000.0 * (1.0 + 50e-6);
//!     let timestamp = (device_ms.floor() as u32 % 30000) as u16;
//!     let delay_s = 0.003 * f64::from((k * 7919) % 13) / 12.0;
//!     if let Some(mapped_s) = m.observe_timestamp(timestamp, true_host_s + delay_s) {
//!         if k > 1500 {
//!             worst = worst.max((mapped_s - true_host_s).abs());
//!         }
//!     }
//! }
//! assert!(worst < 0.6e-3, "{worst}");
//! ```

use std::collections::VecDeque;

use super::revolution::{DIRECTION_SWEEP_DEG, wrap_step};
use super::{LidarSample, normalize_deg};

/// Bits on the wire per byte: start, 8 data bits, stop (8N1).
pub const BITS_PER_BYTE: f64 = 10.0;
/// Most points one [`LowerEnvelope`] keeps (bounds the cost of a fit).
pub const MAX_ENVELOPE_POINTS: usize = 4096;
/// A [`LowerEnvelope`] refits its LP line once this fraction (1/n) of its points is new.
pub const LP_REFIT_FRACTION: usize = 16;
/// LDROBOT timestamps count milliseconds.
pub const DEVICE_TICK_S: f64 = 1.0e-3;

/// Transfer time of one byte in host seconds: 10 bits at `baud`, times the host clock's
/// speed (clock seconds per wall second; 1 for the real clock). 0 for baud 0.
#[must_use]
pub fn byte_time_s(baud: u32, clock_speed: f64) -> f64 {
    if baud == 0 {
        return 0.0;
    }
    BITS_PER_BYTE / f64::from(baud) * clock_speed
}

/// When byte `index` of a chunk of `chunk_len` bytes stamped `chunk_received_s` on receipt
/// arrived: the stamp minus the transfer time of the bytes after it (see the module docs).
/// An index past the chunk counts as its last byte.
///
/// ```
/// use railcal::device::lidar::timing::byte_arrival_s;
/// // 100 bytes at 1 ms each: byte 89 arrived 10 ms before the stamp.
/// assert!((byte_arrival_s(5.0, 100, 89, 1e-3) - 4.990).abs() < 1e-12);
/// assert_eq!(byte_arrival_s(5.0, 100, 99, 1e-3), 5.0);
/// ```
#[must_use]
pub fn byte_arrival_s(
    chunk_received_s: f64,
    chunk_len: usize,
    index: usize,
    byte_time_s: f64,
) -> f64 {
    let after = chunk_len.saturating_sub(index.saturating_add(1));
    chunk_received_s - after as f64 * byte_time_s
}

/// Feeds `bytes` to a sans-IO decoder one byte at a time (`feed` is the decoder's feed)
/// and appends what each byte completes to `out`, tagged with that byte's index in
/// `bytes`. The decoders' output does not depend on how their input is split, so this
/// yields exactly the frames one `feed(bytes)` would, and says where each one ended.
pub fn feed_located<T>(
    bytes: &[u8],
    mut feed: impl FnMut(&[u8], &mut Vec<T>),
    out: &mut Vec<(usize, T)>,
) {
    let mut completed = Vec::new();
    for (i, b) in bytes.iter().enumerate() {
        feed(std::slice::from_ref(b), &mut completed);
        out.extend(completed.drain(..).map(|t| (i, t)));
    }
}

/// For a decoder that may pick a different frame depending on how much it is given at once
/// (the YDLIDAR decoder tells its two sample widths apart by looking past a packet): feeds
/// `bytes` whole, and tags every frame it completes with the index of the last byte it
/// consumed (the chunk's length less what it holds back). Exact for the chunk's last
/// frame (skipped bytes after it aside); later than the truth for the ones before, which
/// is an upper bound like every receipt, and the envelope keeps to the tight ones.
pub fn feed_whole_located<D: super::Decoder>(
    decoder: &mut D,
    bytes: &[u8],
    out: &mut Vec<(usize, D::Frame)>,
) {
    let mut frames = Vec::new();
    decoder.feed(bytes, &mut frames);
    let end = bytes
        .len()
        .saturating_sub(decoder.buffered_len())
        .saturating_sub(1);
    out.extend(frames.into_iter().map(|f| (end, f)));
}

/// A line h = h0 + slope·(x − x0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// Where the line is anchored, x units.
    pub x0: f64,
    /// The line's height at `x0`, host seconds.
    pub h0: f64,
    /// Host seconds per x unit.
    pub slope: f64,
}

impl Line {
    /// The line at `x`.
    #[must_use]
    pub fn at(&self, x: f64) -> f64 {
        self.h0 + self.slope * (x - self.x0)
    }
}

/// The LP line under a sliding window of points (see the module docs): points (x, h) with
/// x strictly increasing, at most `span` apart in x. With an anchor span, the line keeps
/// the LP slope but is lowered or raised to touch the newest points only (those within the
/// anchor span of the last): a clock whose rate wanders (a motor) is followed more
/// closely than one straight line over the whole window can.
#[derive(Debug, Clone)]
pub struct LowerEnvelope {
    span: f64,
    anchor_span: Option<f64>,
    points: VecDeque<(f64, f64)>,
    /// The LP line and the points added since it was fitted.
    lp: Option<Line>,
    added_since_lp: usize,
    /// The line of the current points, when it is up to date.
    fitted: Option<Option<Line>>,
    hull: Vec<(f64, f64)>,
}

impl LowerEnvelope {
    /// An empty window keeping points at most `span` apart in x, the line anchored on the
    /// last `anchor_span` of them (`None`: the LP line itself).
    #[must_use]
    pub fn new(span: f64, anchor_span: Option<f64>) -> Self {
        Self {
            span,
            anchor_span,
            points: VecDeque::new(),
            lp: None,
            added_since_lp: 0,
            fitted: None,
            hull: Vec::new(),
        }
    }

    /// Forgets every point.
    pub fn clear(&mut self) {
        self.points.clear();
        self.lp = None;
        self.fitted = None;
    }

    /// Adds a point; `false` (and nothing added) when a coordinate is not finite or x
    /// does not exceed the last point's. Points more than the span before it leave.
    pub fn push(&mut self, x: f64, h: f64) -> bool {
        if !x.is_finite() || !h.is_finite() || self.last().is_some_and(|(lx, _)| x <= lx) {
            return false;
        }
        self.points.push_back((x, h));
        while self.points.len() > MAX_ENVELOPE_POINTS
            || self
                .points
                .front()
                .is_some_and(|&(fx, _)| x - fx > self.span)
        {
            self.points.pop_front();
        }
        self.added_since_lp += 1;
        self.fitted = None;
        true
    }

    /// The newest point.
    #[must_use]
    pub fn last(&self) -> Option<(f64, f64)> {
        self.points.back().copied()
    }

    /// How many points the window holds.
    #[must_use]
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the window is empty.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The x distance from the oldest point to the newest (0 with fewer than two).
    #[must_use]
    pub fn x_span(&self) -> f64 {
        match (self.points.front(), self.points.back()) {
            (Some(a), Some(b)) => b.0 - a.0,
            _ => 0.0,
        }
    }

    /// The line: the lower-hull edge over the window's mean x (anchored, with an anchor
    /// span). `None` with fewer than two points. The hull is O(N), so the LP line is
    /// refitted once 1/[`LP_REFIT_FRACTION`] of the window is new (the line changes slowly
    /// over a window); the anchor follows every point.
    pub fn line(&mut self) -> Option<Line> {
        if let Some(fit) = self.fitted {
            return fit;
        }
        if self.lp.is_none() || self.added_since_lp * LP_REFIT_FRACTION >= self.points.len() {
            self.lp = self.fit_lp();
            self.added_since_lp = 0;
        }
        let fit = self.lp.map(|lp| self.anchored(lp));
        self.fitted = Some(fit);
        fit
    }

    /// The LP line lowered or raised (same slope) to the lowest of the newest points.
    fn anchored(&self, lp: Line) -> Line {
        let (Some(anchor_span), Some((x_last, _))) = (self.anchor_span, self.last()) else {
            return lp;
        };
        let (x0, h0) = self
            .points
            .iter()
            .rev()
            .take_while(|p| x_last - p.0 <= anchor_span)
            .fold((lp.x0, f64::INFINITY), |best, &(x, h)| {
                if h - lp.at(x) < best.1 - lp.at(best.0) {
                    (x, h)
                } else {
                    best
                }
            });
        if h0.is_finite() {
            Line {
                x0,
                h0,
                slope: lp.slope,
            }
        } else {
            lp
        }
    }

    fn fit_lp(&mut self) -> Option<Line> {
        let &(x_ref, h_ref) = self.points.front()?;
        if self.points.len() < 2 {
            return None;
        }
        // Relative coordinates keep the cross products well conditioned.
        self.hull.clear();
        let mut x_sum = 0.0;
        for &(x, h) in &self.points {
            let p = (x - x_ref, h - h_ref);
            x_sum += p.0;
            while let [.., o, a] = self.hull[..] {
                // Keep only counter-clockwise turns: the lower hull.
                if (a.0 - o.0) * (p.1 - o.1) - (a.1 - o.1) * (p.0 - o.0) > 0.0 {
                    break;
                }
                self.hull.pop();
            }
            self.hull.push(p);
        }
        let x_mean = x_sum / self.points.len() as f64;
        let edge = self
            .hull
            .windows(2)
            .find(|w| matches!(w, [_, b] if b.0 >= x_mean))
            .or_else(|| self.hull.windows(2).last())?;
        let [(xa, ha), (xb, hb)] = edge else {
            return None;
        };
        let slope = (hb - ha) / (xb - xa);
        slope.is_finite().then_some(Line {
            x0: xa + x_ref,
            h0: ha + h_ref,
            slope,
        })
    }
}

/// Settings of a [`TrackedLine`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackConfig {
    /// Window of the envelope, x units.
    pub window: f64,
    /// Span of the newest points the line is anchored on, x units (`None`: the LP line).
    pub anchor: Option<f64>,
    /// The line is used once its window spans this much, x units.
    pub lock_span: f64,
    /// Host seconds per x unit expected before two points give a slope (`None`: unknown,
    /// the second point is taken as it comes).
    pub nominal_slope: Option<f64>,
    /// A pair this far below the line (host seconds) is inconsistent.
    pub max_early_s: f64,
    /// A pair this far above the line (host seconds) is inconsistent.
    pub max_late_s: f64,
    /// … or this far above it in x units (times the slope), whichever is less.
    pub max_late_x: f64,
    /// Consecutive inconsistent pairs that re-lock the line …
    pub relock_after: usize,
    /// … when they also span this much host time, s.
    pub relock_after_s: f64,
}

impl TrackConfig {
    /// For a device clock counting device seconds, on a host clock running `clock_speed`
    /// host seconds per wall second: a 4 s window, locked after 1 s.
    #[must_use]
    pub fn device_clock(clock_speed: f64) -> Self {
        Self {
            window: 4.0,
            anchor: None,
            lock_span: 1.0,
            nominal_slope: Some(clock_speed),
            max_early_s: 0.05 * clock_speed,
            max_late_s: 0.5 * clock_speed,
            max_late_x: f64::INFINITY,
            relock_after: 5,
            relock_after_s: 0.25 * clock_speed,
        }
    }

    /// For the rotation as the clock (x in turns); see [`ReceiptConfig`].
    #[must_use]
    pub fn rotation(cfg: ReceiptConfig, clock_speed: f64) -> Self {
        Self {
            window: cfg.window_turns,
            anchor: Some(cfg.anchor_turns),
            lock_span: cfg.lock_turns,
            nominal_slope: None,
            max_early_s: 0.05 * clock_speed,
            max_late_s: 0.5 * clock_speed,
            // A lost turn must not pass for a late frame.
            max_late_x: 0.3,
            relock_after: 5,
            relock_after_s: 0.25 * clock_speed,
        }
    }
}

/// Counters of a [`TrackedLine`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TrackStats {
    /// Pairs used for the line.
    pub accepted: u64,
    /// Pairs found inconsistent with the line and not used.
    pub rejected: u64,
    /// Times the line started over after persistent inconsistency.
    pub relocks: u64,
}

/// What [`TrackedLine::observe`] made of a pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Not locked yet (or the pair is not finite): no line to time it by.
    Learning,
    /// Locked and consistent: time the pair by this line.
    Consistent(Line),
    /// Locked, and the pair is later than the late bound above this line: delivered late,
    /// or (device clock) the clock went back. Not used for the line.
    Late(Line),
    /// Locked, and the pair is earlier than the line allows. Not used for the line.
    Early(Line),
}

impl Verdict {
    /// The line when the pair was consistent with it.
    #[must_use]
    pub fn consistent(self) -> Option<Line> {
        match self {
            Verdict::Consistent(line) => Some(line),
            _ => None,
        }
    }
}

/// A [`LowerEnvelope`] with gating and re-locking (see the module docs).
#[derive(Debug, Clone)]
pub struct TrackedLine {
    cfg: TrackConfig,
    envelope: LowerEnvelope,
    locked: bool,
    /// Consecutive inconsistent pairs, oldest first.
    rejected: Vec<(f64, f64)>,
    stats: TrackStats,
}

impl TrackedLine {
    /// An empty track.
    #[must_use]
    pub fn new(cfg: TrackConfig) -> Self {
        Self {
            cfg,
            envelope: LowerEnvelope::new(cfg.window, cfg.anchor),
            locked: false,
            rejected: Vec::new(),
            stats: TrackStats::default(),
        }
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> TrackStats {
        self.stats
    }

    /// Whether the line is locked (its window spanned [`TrackConfig::lock_span`]).
    #[must_use]
    pub fn locked(&self) -> bool {
        self.locked
    }

    /// The current line once locked.
    pub fn line(&mut self) -> Option<Line> {
        if self.locked {
            self.envelope.line()
        } else {
            None
        }
    }

    /// Offers the pair (x, h) and says whether it fits the line (see [`Verdict`]).
    pub fn observe(&mut self, x: f64, h: f64) -> Verdict {
        if !x.is_finite() || !h.is_finite() {
            return Verdict::Learning;
        }
        if let Some((p, slope)) = self.predict(x) {
            let e = h - p;
            let late_bound = self.cfg.max_late_s.min(self.cfg.max_late_x * slope.abs());
            if e < -self.cfg.max_early_s && !self.locked {
                // Still learning: the earlier pairs were late. Start over from this one.
                self.envelope.clear();
            } else if e < -self.cfg.max_early_s || e > late_bound {
                let line = self.line();
                self.reject(x, h);
                return match line {
                    Some(line) if e > 0.0 => Verdict::Late(line),
                    Some(line) => Verdict::Early(line),
                    None => Verdict::Learning,
                };
            }
        }
        self.rejected.clear();
        if self.envelope.push(x, h) {
            self.stats.accepted += 1;
        }
        if self.envelope.x_span() >= self.cfg.lock_span {
            self.locked = true;
        }
        self.line().map_or(Verdict::Learning, Verdict::Consistent)
    }

    /// The line's height at x and its slope: the fit, or the nominal slope through the
    /// only point; `None` when nothing can be predicted.
    fn predict(&mut self, x: f64) -> Option<(f64, f64)> {
        if let Some(line) = self.envelope.line() {
            return Some((line.at(x), line.slope));
        }
        let (lx, lh) = self.envelope.last()?;
        let slope = self.cfg.nominal_slope?;
        Some((lh + slope * (x - lx), slope))
    }

    fn reject(&mut self, x: f64, h: f64) {
        self.stats.rejected += 1;
        self.rejected.push((x, h));
        let persisted = match (self.rejected.first(), self.rejected.last()) {
            (Some(a), Some(b)) => b.1 - a.1 >= self.cfg.relock_after_s,
            _ => false,
        };
        if self.rejected.len() >= self.cfg.relock_after && persisted {
            self.stats.relocks += 1;
            self.envelope.clear();
            self.locked = false;
            for (x, h) in std::mem::take(&mut self.rejected) {
                if self.envelope.push(x, h) {
                    self.stats.accepted += 1;
                }
            }
        } else if self.rejected.len() > MAX_ENVELOPE_POINTS {
            self.rejected.remove(0);
        }
    }
}

/// Maps a wrapping millisecond device counter (LDROBOT timestamps) onto the host clock:
/// unwraps it and tracks the line under (device s, receipt s) (see the module docs).
#[derive(Debug, Clone)]
pub struct DeviceClockMapper {
    wrap_ms: u16,
    last_ms: Option<u16>,
    device_s: f64,
    track: TrackedLine,
    smoother: TickSmoother,
    /// Timestamps at or past the wrap, ignored.
    invalid: u64,
}

/// Frames in the least-squares line of device time against rotation.
pub const TICK_SMOOTH_FRAMES: usize = 32;
/// Frames needed before that line is used.
const TICK_SMOOTH_MIN_FRAMES: usize = 8;
/// A frame this far (device s) off that line starts it over (a reset, a speed step).
const TICK_SMOOTH_MAX_RESIDUAL_S: f64 = 3e-3;

/// Smooths a millisecond device clock: over the last [`TICK_SMOOTH_FRAMES`] frames the
/// device time is a straight line in the rotation (the motor's speed hardly changes in
/// tens of milliseconds), so a least-squares line of the unwrapped ticks against the
/// frames' progress (turns) averages the ±0.5 ms quantisation down (for 32 frames, to
/// about a third at the newest frame).
#[derive(Debug, Clone, Default)]
struct TickSmoother {
    /// (progress, turns; ticks' device time, s), oldest first.
    pairs: VecDeque<(f64, f64)>,
}

impl TickSmoother {
    /// The smoothed device time of the newest frame (half a tick early, like the floored
    /// ticks on average), or `None` while there are too few frames.
    fn smooth(&mut self, x: f64, d: f64) -> Option<f64> {
        if let Some(&(lx, ld)) = self.pairs.back()
            && !(x > lx && x - lx < 2.0 && d >= ld && d - ld < 1.0)
        {
            self.pairs.clear();
        }
        self.pairs.push_back((x, d));
        if self.pairs.len() > TICK_SMOOTH_FRAMES {
            self.pairs.pop_front();
        }
        let n = self.pairs.len();
        if n < TICK_SMOOTH_MIN_FRAMES {
            return None;
        }
        // Relative to the newest pair, which is then at (0, 0).
        let (mut sx, mut sy) = (0.0, 0.0);
        for &(px, pd) in &self.pairs {
            sx += px - x;
            sy += pd - d;
        }
        let (mx, my) = (sx / n as f64, sy / n as f64);
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for &(px, pd) in &self.pairs {
            let (u, v) = (px - x - mx, pd - d - my);
            sxx += u * u;
            sxy += u * v;
        }
        if sxx <= 0.0 {
            return None;
        }
        let fitted = d + my - sxy / sxx * mx;
        if !fitted.is_finite() || (fitted - d).abs() > TICK_SMOOTH_MAX_RESIDUAL_S {
            self.pairs.clear();
            self.pairs.push_back((x, d));
            return None;
        }
        Some(fitted)
    }
}

impl DeviceClockMapper {
    /// A mapper for a counter wrapping at `wrap_ms` (LDROBOT: 30000).
    #[must_use]
    pub fn new(wrap_ms: u16, cfg: TrackConfig) -> Self {
        Self {
            wrap_ms,
            last_ms: None,
            device_s: 0.0,
            track: TrackedLine::new(cfg),
            smoother: TickSmoother::default(),
            invalid: 0,
        }
    }

    /// The gating counters.
    #[must_use]
    pub fn stats(&self) -> TrackStats {
        self.track.stats()
    }

    /// Timestamps seen at or past the wrap (impossible values), ignored.
    #[must_use]
    pub fn invalid_timestamps(&self) -> u64 {
        self.invalid
    }

    /// Host seconds per device second, once locked.
    pub fn slope(&mut self) -> Option<f64> {
        self.track.line().map(|l| l.slope)
    }

    /// Offers a frame's timestamp and its receipt estimate, host seconds. Returns the host
    /// time of the timestamp (the middle of its millisecond) once locked and consistent.
    pub fn observe_timestamp(&mut self, timestamp_ms: u16, host_s: f64) -> Option<f64> {
        self.observe_frame(timestamp_ms, None, host_s)
    }

    /// As [`DeviceClockMapper::observe_timestamp`], with the frame's progress (turns of
    /// rotation at the stamped return) when known: the ticks are then smoothed along the
    /// rotation ([`TICK_SMOOTH_FRAMES`]) before they are mapped, which takes most of the
    /// millisecond quantisation out.
    pub fn observe_frame(
        &mut self,
        timestamp_ms: u16,
        progress_turns: Option<f64>,
        host_s: f64,
    ) -> Option<f64> {
        let tick_s = self.unwrap_tick(timestamp_ms)?;
        // A tick is the low edge of its millisecond: its receipt is an upper bound of the
        // line there, and the tick's middle is the unbiased time to map. A smoothed tick
        // is biased by the same half tick (the least-squares line runs through the middle
        // of the floored values), so with the half tick added it is both.
        let half = 0.5 * DEVICE_TICK_S;
        let (envelope_s, map_s) = match progress_turns.and_then(|x| self.smoother.smooth(x, tick_s))
        {
            Some(smoothed) => (smoothed + half, smoothed + half),
            None => (tick_s, tick_s + half),
        };
        self.observe_device_s(envelope_s, host_s)
            .map(|line| line.at(map_s))
    }

    /// The unwrapped device time of a timestamp, s (`None`, counted, for one at or past
    /// the wrap).
    fn unwrap_tick(&mut self, timestamp_ms: u16) -> Option<f64> {
        if timestamp_ms >= self.wrap_ms {
            self.invalid += 1;
            return None;
        }
        let step_ms = match self.last_ms {
            Some(last) => {
                (u32::from(timestamp_ms) + u32::from(self.wrap_ms) - u32::from(last))
                    % u32::from(self.wrap_ms)
            }
            None => 0,
        };
        self.last_ms = Some(timestamp_ms);
        self.device_s += f64::from(step_ms) * DEVICE_TICK_S;
        Some(self.device_s)
    }

    /// Offers an unwrapped device time (s) and its receipt (host s): the line to map it
    /// by, when locked and consistent.
    pub fn observe_device_s(&mut self, device_s: f64, host_s: f64) -> Option<Line> {
        self.track.observe(device_s, host_s).consistent()
    }
}

/// Settings of receipt timing with the rotation as the clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceiptConfig {
    /// The envelope's window (its slope, the rotation period, is fitted over it), turns.
    /// Default: 16.
    pub window_turns: f64,
    /// The line is anchored on the newest this many turns. Default: 4.
    pub anchor_turns: f64,
    /// Turns in the window before its line is used. Default: 1.
    pub lock_turns: f64,
}

impl Default for ReceiptConfig {
    fn default() -> Self {
        Self {
            window_turns: 16.0,
            anchor_turns: 4.0,
            lock_turns: 1.0,
        }
    }
}

/// The rotation as a clock: the device angle unwrapped into turns of progress in the
/// sweep direction (read, as the revolution assembler does, once the angle has moved
/// [`DIRECTION_SWEEP_DEG`]).
#[derive(Debug, Clone, Default)]
struct Progress {
    /// Last device angle and the unwrapped angle there, degrees.
    last: Option<(f64, f64)>,
    first_u: f64,
    sign: Option<f64>,
}

impl Progress {
    /// Turns of progress at this device angle; `None` before the direction is known or
    /// for a non-finite angle.
    fn push(&mut self, angle_deg: f64) -> Option<f64> {
        if !angle_deg.is_finite() {
            return None;
        }
        let a = normalize_deg(angle_deg);
        let u = match self.last {
            Some((la, lu)) => lu + wrap_step(a - la),
            None => {
                self.first_u = a;
                a
            }
        };
        self.last = Some((a, u));
        if self.sign.is_none() && (u - self.first_u).abs() >= DIRECTION_SWEEP_DEG {
            self.sign = Some(if u > self.first_u { 1.0 } else { -1.0 });
        }
        self.sign.map(|s| s * u / 360.0)
    }
}

/// A device timestamp carried by a frame (LDROBOT).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceStamp {
    /// The frame's timestamp, ms (wrapping).
    pub timestamp_ms: u16,
    /// The rotation speed the frame reports, degrees per second (0: unknown).
    pub speed_deg_per_s: u16,
}

/// How the frames so far were timed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StamperStats {
    /// Frames timed by the device's clock.
    pub device_clock_frames: u64,
    /// Frames timed by the line of the rotation.
    pub rotation_frames: u64,
    /// Frames given their raw receipt estimate (nothing locked, or inconsistent).
    pub receipt_frames: u64,
    /// Re-locks of the device clock.
    pub device_relocks: u64,
    /// Re-locks of the rotation line.
    pub rotation_relocks: u64,
}

/// Times every return of a frame stream (see the module docs): by the device clock where
/// frames carry one and it is locked, else by the rotation line, else by receipt; every
/// time it hands out is at least the one before.
#[derive(Debug, Clone)]
pub struct FrameStamper {
    progress: Progress,
    rotation: TrackedLine,
    device: Option<DeviceClockMapper>,
    last_t: f64,
    stats: StamperStats,
    x: Vec<Option<f64>>,
}

impl FrameStamper {
    /// Receipt timing only (Delta-2, RPLIDAR, YDLIDAR), host clock at `clock_speed`.
    #[must_use]
    pub fn receipt(cfg: ReceiptConfig, clock_speed: f64) -> Self {
        Self {
            progress: Progress::default(),
            rotation: TrackedLine::new(TrackConfig::rotation(cfg, clock_speed)),
            device: None,
            last_t: f64::NEG_INFINITY,
            stats: StamperStats::default(),
            x: Vec::new(),
        }
    }

    /// Device-clock timing with receipt timing as the fallback (LDROBOT: `wrap_ms` 30000).
    #[must_use]
    pub fn device_clock(wrap_ms: u16, cfg: ReceiptConfig, clock_speed: f64) -> Self {
        Self {
            device: Some(DeviceClockMapper::new(
                wrap_ms,
                TrackConfig::device_clock(clock_speed),
            )),
            ..Self::receipt(cfg, clock_speed)
        }
    }

    /// How the frames so far were timed.
    #[must_use]
    pub fn stats(&self) -> StamperStats {
        let mut s = self.stats;
        s.rotation_relocks = self.rotation.stats().relocks;
        s.device_relocks = self.device.as_ref().map_or(0, |d| d.stats().relocks);
        s
    }

    /// Appends one time per sample of a frame to `out` (host seconds, non-decreasing over
    /// all calls). `received_s` is when the frame's last byte arrived
    /// ([`byte_arrival_s`]); `device` the frame's own timestamp, if it has one.
    pub fn stamp_frame(
        &mut self,
        samples: &[LidarSample],
        device: Option<DeviceStamp>,
        received_s: f64,
        out: &mut Vec<f64>,
    ) {
        // A stamp that is not a time (a caller's bug) must not become one.
        let received_s = if received_s.is_finite() {
            received_s
        } else if self.last_t.is_finite() {
            self.last_t
        } else {
            0.0
        };
        self.x.clear();
        self.x
            .extend(samples.iter().map(|s| self.progress.push(s.angle_deg)));
        let x_last = self.x.iter().rev().find_map(|x| *x);
        // A late frame is still on the rotation line (its angle is the device's word); an
        // early one says the line is off, and its raw receipt is the better time.
        let rotation = match x_last.map(|x| self.rotation.observe(x, received_s)) {
            Some(Verdict::Consistent(line) | Verdict::Late(line)) => Some(line),
            _ => None,
        };
        let mapped = match (&mut self.device, device) {
            (Some(mapper), Some(stamp)) => mapper
                .observe_frame(stamp.timestamp_ms, x_last, received_s)
                .map(|t| {
                    let host_per_device = mapper.slope().unwrap_or(1.0);
                    let turn_s = if stamp.speed_deg_per_s > 0 {
                        360.0 / f64::from(stamp.speed_deg_per_s) * host_per_device
                    } else {
                        rotation.map_or(0.0, |l| l.slope)
                    };
                    (t, turn_s)
                }),
            _ => None,
        };
        let time_of = |x: Option<f64>| -> f64 {
            match (mapped, rotation, x, x_last) {
                (Some((t, turn_s)), _, Some(x), Some(xl)) => t - (xl - x) * turn_s,
                (Some((t, _)), _, _, _) => t,
                (None, Some(line), Some(x), _) => line.at(x).min(received_s),
                _ => received_s,
            }
        };
        if mapped.is_some() {
            self.stats.device_clock_frames += 1;
        } else if rotation.is_some() {
            self.stats.rotation_frames += 1;
        } else {
            self.stats.receipt_frames += 1;
        }
        for &x in &self.x {
            let t = time_of(x);
            let t = if t.is_finite() { t } else { received_s };
            self.last_t = self.last_t.max(t);
            out.push(self.last_t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_of_a_line_with_positive_noise_is_the_line() {
        let mut e = LowerEnvelope::new(100.0, None);
        for k in 0..200 {
            let x = f64::from(k) * 0.1;
            // Every third point exactly on h = 2 + 0.5x, the others above it.
            let d = if k % 3 == 0 {
                0.0
            } else {
                0.01 * f64::from(k % 7)
            };
            assert!(e.push(x, 2.0 + 0.5 * x + d));
        }
        let line = e.line().unwrap();
        assert!((line.slope - 0.5).abs() < 1e-12, "{line:?}");
        assert!((line.at(0.0) - 2.0).abs() < 1e-12, "{line:?}");
        // Not increasing or not finite: refused.
        assert!(!e.push(5.0, 1.0));
        assert!(!e.push(f64::NAN, 1.0));
        assert!(!e.push(30.0, f64::INFINITY));
    }

    #[test]
    fn envelope_window_slides() {
        let mut e = LowerEnvelope::new(1.0, None);
        for k in 0..100 {
            e.push(f64::from(k) * 0.1, f64::from(k));
        }
        assert!(e.x_span() <= 1.0 + 1e-12);
        assert!(e.len() <= 11);
        let mut one = LowerEnvelope::new(1.0, None);
        one.push(0.0, 0.0);
        assert!(one.line().is_none());
    }

    #[test]
    fn progress_unwraps_both_directions() {
        let mut p = Progress::default();
        let xs: Vec<Option<f64>> = (0..100)
            .map(|k| p.push(350.0 + 2.0 * f64::from(k)))
            .collect();
        assert!(xs[10].is_none());
        let last = xs[99].unwrap();
        // 350° + 198° = 548° → 548/360 turns.
        assert!((last - 548.0 / 360.0).abs() < 1e-12, "{last}");
        let mut q = Progress::default();
        let ys: Vec<f64> = (0..100)
            .filter_map(|k| q.push(10.0 - 2.0 * f64::from(k)))
            .collect();
        assert!(ys.windows(2).all(|w| w[1] > w[0]));
        assert!(q.push(f64::NAN).is_none());
    }
}
