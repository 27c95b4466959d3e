//! [`ReplaySource`]: a [`LidarSource`] that plays the scans of a recorded session, for UI
//! and pipeline work without hardware.
//!
//! Scans are played in file order (stop by stop, scan by scan), one per
//! 1/[`ReplayOptions::revolution_hz`] clock seconds, each stamped with its receive time and
//! the stop it came from ([`ReplaySource::stop_of`]). At the end the source either starts
//! again ([`ReplayOptions::looping`]) or ends with [`SourceError::EndOfRecording`] (the
//! handle then reports [`LidarEvent::Disconnected`](super::source::LidarEvent)).

use std::path::Path;
use std::time::{Duration, Instant};

use super::clock::Clock;
use super::source::{LidarSource, Revolution, SourceCounters, SourceError};
use crate::files::{self, FileError};
use crate::model::{LidarInfo, Session};

/// How to play a recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    /// Revolutions per clock second. Default: 10.
    pub revolution_hz: f64,
    /// Start again at the end instead of ending. Default: false.
    pub looping: bool,
    /// The time base. Default: the real clock.
    pub clock: Clock,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            revolution_hz: 10.0,
            looping: false,
            clock: Clock::real(),
        }
    }
}

/// Plays a session's scans as revolutions.
#[derive(Debug, Clone)]
pub struct ReplaySource {
    session: Session,
    /// (stop index, scan index) of every scan, in play order.
    order: Vec<(usize, usize)>,
    next: usize,
    opts: ReplayOptions,
    period_s: f64,
    next_due_s: Option<f64>,
    counters: SourceCounters,
    source_name: String,
}

impl ReplaySource {
    /// Plays `session` (`source_name` is recorded in the metadata).
    ///
    /// # Errors
    /// [`SourceError::EndOfRecording`] when the session holds no scan, or the rate is not
    /// a positive number.
    pub fn new(
        session: Session,
        source_name: &str,
        opts: ReplayOptions,
    ) -> Result<Self, SourceError> {
        let order: Vec<(usize, usize)> = session
            .stops
            .iter()
            .enumerate()
            .flat_map(|(i, s)| (0..s.scans.len()).map(move |j| (i, j)))
            .collect();
        if order.is_empty() || !(opts.revolution_hz.is_finite() && opts.revolution_hz > 0.0) {
            return Err(SourceError::EndOfRecording);
        }
        Ok(Self {
            session,
            order,
            next: 0,
            period_s: 1.0 / opts.revolution_hz,
            opts,
            next_due_s: None,
            counters: SourceCounters::default(),
            source_name: source_name.to_owned(),
        })
    }

    /// Reads and plays the session file at `path`.
    ///
    /// # Errors
    /// The file cannot be read or breaks the contract ([`FileError`]).
    pub fn open(path: &Path, opts: ReplayOptions) -> Result<Self, FileError> {
        let loaded = files::read_session(path)?;
        let name = loaded.source.clone();
        // A valid session has at least one stop, but a stop may hold no scans: say so.
        Self::new(loaded.session, &name, opts).map_err(|_| FileError::Invalid {
            file: name.clone(),
            path: "stops".to_owned(),
            message: "no scans to replay (or a replay rate that is not positive)".to_owned(),
            position: None,
        })
    }

    /// The stop index and `rail_mm` of revolution number `seq` (as yielded).
    #[must_use]
    pub fn stop_of(&self, seq: u64) -> Option<(usize, f64)> {
        let i = usize::try_from(seq % self.order.len() as u64).ok()?;
        let (stop, _) = *self.order.get(i)?;
        Some((stop, self.session.stops.get(stop)?.rail_mm))
    }
}

impl LidarSource for ReplaySource {
    fn info(&self) -> LidarInfo {
        let mut info = self.session.lidar.clone().unwrap_or_default();
        info.extra.insert(
            "replay_of".to_owned(),
            serde_json::Value::String(self.source_name.clone()),
        );
        info
    }

    fn next_revolution(&mut self, max_wait: Duration) -> Result<Option<Revolution>, SourceError> {
        if self.next >= self.order.len() {
            if !self.opts.looping {
                return Err(SourceError::EndOfRecording);
            }
            self.next = 0;
        }
        let clock = self.opts.clock;
        let now = clock.now_s();
        let due = *self.next_due_s.get_or_insert(now);
        if now < due {
            std::thread::sleep(clock.wall(due - now).min(max_wait));
            if clock.now_s() < due {
                return Ok(None);
            }
        }
        self.next_due_s = Some(due.max(clock.now_s() - self.period_s) + self.period_s);
        let Some(&(stop, scan)) = self.order.get(self.next) else {
            return Err(SourceError::EndOfRecording);
        };
        self.next += 1;
        let Some(scan) = self.session.stops.get(stop).and_then(|s| s.scans.get(scan)) else {
            return Err(SourceError::EndOfRecording);
        };
        let seq = self.counters.revolutions;
        self.counters.revolutions += 1;
        self.counters.frames_ok += 1;
        Ok(Some(Revolution {
            scan: scan.clone(),
            received: Instant::now(),
            seq,
        }))
    }

    fn counters(&self) -> SourceCounters {
        self.counters
    }
}
