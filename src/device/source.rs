//! Lidar sources and the threaded [`LidarHandle`].
//!
//! A [`LidarSource`] is anything that yields complete revolutions in our convention (a
//! serial-port decoder loop, the [simulated lidar](super::sim_rig::SimLidar), a
//! [replay](super::replay::ReplaySource)). It is a blocking, pull-style trait: the handle's
//! thread calls [`LidarSource::next_revolution`] with a short wait, so the thread can
//! notice a cancel within that wait. The source owns its port (or simulator) and nothing
//! else; it never sees channels.
//!
//! [`LidarHandle::spawn`] runs a source on a thread named `lidar-rx` and turns what it
//! yields into [`LidarEvent`]s over a bounded channel:
//! - revolutions are sent with `try_send`; when the consumer is behind they are dropped
//!   and counted ([`LidarHealth::dropped_revolutions`]), never queued without bound;
//! - a [`LidarEvent::Health`] snapshot goes out periodically (and on request);
//! - when the source fails ([`SourceError`]) one [`LidarEvent::Disconnected`] is sent
//!   (this one is not dropped: the thread retries until it is delivered, the handle is
//!   dropped or the receiver is gone) and the thread ends.
//!
//! After every successful send the thread calls the [`Waker`]. The handle is a
//! [`Worker`](super::worker::Worker): dropping it sets the cancel flag, drops the command
//! sender and detaches the thread (which ends within one poll wait);
//! [`LidarHandle::shutdown`] also waits for it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::model::{LidarInfo, Scan};

/// Called after every event a worker sends (e.g. to request a UI repaint). Must be cheap
/// and must not block.
pub type Waker = Arc<dyn Fn() + Send + Sync>;

/// A waker that does nothing.
#[must_use]
pub fn no_waker() -> Waker {
    Arc::new(|| {})
}

/// One complete revolution as received.
#[derive(Debug, Clone, PartialEq)]
pub struct Revolution {
    /// The returns: angles in degrees counter-clockwise seen from +z (mounting applied),
    /// ranges in mm (0 = invalid), intensities when the device reports them, and each
    /// return's time `t_s` in seconds of the runtime's [`Clock`](super::clock::Clock) where
    /// the source times them (every serial lidar does: see
    /// [`timing`](crate::device::lidar::timing)).
    pub scan: Scan,
    /// When the last byte of the revolution was received (wall time).
    pub received: Instant,
    /// Running number of the revolution since the source started (0 first), counted by
    /// the source; gaps mean revolutions the source itself lost.
    pub seq: u64,
}

/// Counters a source keeps (cumulative since it started).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SourceCounters {
    /// Frames that passed every check (for a simulated or replayed source: revolutions).
    pub frames_ok: u64,
    /// Frames dropped for a bad checksum or CRC.
    pub checksum_failures: u64,
    /// Frames dropped for an impossible length or field.
    pub malformed_frames: u64,
    /// Bytes skipped while looking for a frame header.
    pub bytes_skipped: u64,
    /// Complete revolutions yielded.
    pub revolutions: u64,
}

impl SourceCounters {
    /// The counters of a decoder-based source: the decoder's frame counters plus the
    /// revolutions assembled.
    #[must_use]
    pub fn from_decoder(stats: crate::device::lidar::DecoderStats, revolutions: u64) -> Self {
        Self {
            frames_ok: stats.frames_ok,
            checksum_failures: stats.checksum_failures,
            malformed_frames: stats.malformed_frames,
            bytes_skipped: stats.bytes_skipped,
            revolutions,
        }
    }
}

/// A health snapshot of a running lidar, as the handle reports it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LidarHealth {
    /// The source's own counters.
    pub counters: SourceCounters,
    /// Revolutions per wall second over the last reporting interval (0 before two
    /// revolutions arrived).
    pub revolutions_per_s: f64,
    /// Points (returns, valid or not) in the last revolution.
    pub points_per_revolution: usize,
    /// Valid returns in the last revolution.
    pub valid_points_per_revolution: usize,
    /// Revolutions the handle dropped because the consumer was behind (channel full).
    pub dropped_revolutions: u64,
}

/// Why a source stopped for good.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// The device went away (port closed, unplugged, read error).
    #[error("lidar disconnected: {0}")]
    Disconnected(String),
    /// No data for too long.
    #[error("no data from the lidar for {after_s:.1} s")]
    Silent {
        /// How long it was silent, s.
        after_s: f64,
    },
    /// A recorded source has nothing more to play.
    #[error("end of the recording")]
    EndOfRecording,
}

/// Something that yields revolutions: a decoder loop over a port, the simulator, a replay.
///
/// Implementations must never panic and must return from
/// [`next_revolution`](LidarSource::next_revolution) within about `max_wait` (a little
/// more is fine, seconds are not): that bounds how long dropping a handle takes.
pub trait LidarSource: Send + 'static {
    /// Metadata recorded in the session's `lidar` field (model, resolution, mounting).
    fn info(&self) -> LidarInfo;

    /// Waits at most about `max_wait` for the next complete revolution.
    ///
    /// # Errors
    /// A [`SourceError`] when the source is gone for good; the handle then reports
    /// [`LidarEvent::Disconnected`] and stops calling.
    fn next_revolution(&mut self, max_wait: Duration) -> Result<Option<Revolution>, SourceError>;

    /// The counters so far.
    fn counters(&self) -> SourceCounters;
}

impl<S: LidarSource + ?Sized> LidarSource for Box<S> {
    fn info(&self) -> LidarInfo {
        (**self).info()
    }
    fn next_revolution(&mut self, max_wait: Duration) -> Result<Option<Revolution>, SourceError> {
        (**self).next_revolution(max_wait)
    }
    fn counters(&self) -> SourceCounters {
        (**self).counters()
    }
}

/// Commands to a [`LidarHandle`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarCommand {
    /// Send a [`LidarEvent::Health`] now.
    ReportHealth,
}

/// What a [`LidarHandle`] reports.
#[derive(Debug, Clone, PartialEq)]
pub enum LidarEvent {
    /// A complete revolution (shared, immutable).
    Revolution(Arc<Revolution>),
    /// A periodic (or requested) health snapshot.
    Health(LidarHealth),
    /// The source stopped for good; the thread has ended. The text says why.
    Disconnected(String),
}

/// Options of a [`LidarHandle`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarHandleOptions {
    /// Capacity of the event channel. Default: 64 (6 s of a 10 Hz lidar).
    pub event_capacity: usize,
    /// Wall time between health events. Default: 1 s.
    pub health_interval: Duration,
    /// Longest wait in one `next_revolution` call (bounds the shutdown time).
    /// Default: 50 ms.
    pub poll_wait: Duration,
}

impl Default for LidarHandleOptions {
    fn default() -> Self {
        Self {
            event_capacity: 64,
            health_interval: Duration::from_secs(1),
            poll_wait: Duration::from_millis(50),
        }
    }
}

/// A lidar source running on its own thread (`lidar-rx`).
pub struct LidarHandle {
    worker: super::worker::Worker<LidarCommand, LidarEvent>,
    info: LidarInfo,
    health: Arc<Mutex<LidarHealth>>,
}

impl std::fmt::Debug for LidarHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LidarHandle")
            .field("info", &self.info)
            .field("running", &self.is_running())
            .finish_non_exhaustive()
    }
}

impl LidarHandle {
    /// Starts `source` on a thread named `lidar-rx` with default options.
    ///
    /// # Errors
    /// The OS refused to start a thread.
    pub fn spawn<S: LidarSource>(source: S, waker: Waker) -> std::io::Result<Self> {
        Self::spawn_with(source, waker, LidarHandleOptions::default())
    }

    /// Starts `source` on a thread named `lidar-rx`.
    ///
    /// # Errors
    /// The OS refused to start a thread.
    pub fn spawn_with<S: LidarSource>(
        source: S,
        waker: Waker,
        opts: LidarHandleOptions,
    ) -> std::io::Result<Self> {
        let info = source.info();
        let health = Arc::new(Mutex::new(LidarHealth::default()));
        let shared = Arc::clone(&health);
        let worker = super::worker::Worker::spawn(
            "lidar-rx",
            8,
            opts.event_capacity,
            move |ends: super::worker::WorkerEnds<LidarCommand, LidarEvent>| {
                Worker {
                    source,
                    cmd_rx: ends.commands,
                    event_tx: ends.events,
                    cancel: ends.cancel,
                    waker,
                    opts,
                    health: shared,
                }
                .run();
            },
        )?;
        Ok(Self {
            worker,
            info,
            health,
        })
    }

    /// The source's metadata (as it was when started).
    #[must_use]
    pub fn info(&self) -> &LidarInfo {
        &self.info
    }

    /// The latest health snapshot (updated by the thread with every revolution).
    #[must_use]
    pub fn health(&self) -> LidarHealth {
        self.health.lock().map(|h| *h).unwrap_or_default()
    }

    /// Sends a command without waiting.
    ///
    /// # Errors
    /// The queue is full or the thread has ended.
    pub fn send(&self, cmd: LidarCommand) -> Result<(), super::worker::SendError> {
        self.worker.send(cmd)
    }

    /// The next event if one is waiting.
    ///
    /// # Errors
    /// [`TryRecvError::Empty`] when none is waiting, [`TryRecvError::Disconnected`] when
    /// the thread has ended and every event was read.
    pub fn try_recv(&self) -> Result<LidarEvent, TryRecvError> {
        self.worker.try_recv()
    }

    /// The next event, waiting at most `timeout`.
    ///
    /// # Errors
    /// As [`Receiver::recv_timeout`].
    pub fn recv_timeout(
        &self,
        timeout: Duration,
    ) -> Result<LidarEvent, std::sync::mpsc::RecvTimeoutError> {
        self.worker.recv_timeout(timeout)
    }

    /// Whether the thread is still running.
    #[must_use]
    pub fn is_running(&self) -> bool {
        self.worker.is_running()
    }

    /// Stops the thread and waits for it to end (releasing its port); `false` if it had
    /// panicked. Blocks for up to one poll wait: not for the UI thread, where dropping the
    /// handle is the way.
    pub fn shutdown(self) -> bool {
        self.worker.shutdown().is_some()
    }
}

struct Worker<S> {
    source: S,
    cmd_rx: Receiver<LidarCommand>,
    event_tx: SyncSender<LidarEvent>,
    cancel: Arc<AtomicBool>,
    waker: Waker,
    opts: LidarHandleOptions,
    health: Arc<Mutex<LidarHealth>>,
}

impl<S: LidarSource> Worker<S> {
    fn run(mut self) {
        let mut dropped = 0u64;
        let mut last_health = Instant::now();
        let mut revs_at_last_health = 0u64;
        let mut rate = 0.0;
        let mut last_points = (0usize, 0usize);
        while !self.cancel.load(Ordering::SeqCst) {
            let mut health_now = false;
            loop {
                match self.cmd_rx.try_recv() {
                    Ok(LidarCommand::ReportHealth) => health_now = true,
                    Err(TryRecvError::Empty) => break,
                    // The handle is gone (dropped): stop.
                    Err(TryRecvError::Disconnected) => return,
                }
            }
            match self.source.next_revolution(self.opts.poll_wait) {
                Ok(Some(rev)) => {
                    last_points = (rev.scan.range_mm.len(), rev.scan.valid_count());
                    match self
                        .event_tx
                        .try_send(LidarEvent::Revolution(Arc::new(rev)))
                    {
                        Ok(()) => (self.waker)(),
                        Err(TrySendError::Full(_)) => dropped += 1,
                        Err(TrySendError::Disconnected(_)) => return,
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    self.publish(dropped, rate, last_points);
                    send_until_delivered(
                        &self.event_tx,
                        LidarEvent::Disconnected(e.to_string()),
                        &self.cancel,
                        &self.waker,
                    );
                    return;
                }
            }
            let elapsed = last_health.elapsed();
            if elapsed >= self.opts.health_interval {
                let revs = self.source.counters().revolutions;
                rate = revs.saturating_sub(revs_at_last_health) as f64 / elapsed.as_secs_f64();
                revs_at_last_health = revs;
                last_health = Instant::now();
                health_now = true;
            }
            let h = self.publish(dropped, rate, last_points);
            if health_now {
                match self.event_tx.try_send(LidarEvent::Health(h)) {
                    Ok(()) => (self.waker)(),
                    // Health is periodic: a missed one is replaced by the next.
                    Err(TrySendError::Full(_)) => {}
                    Err(TrySendError::Disconnected(_)) => return,
                }
            }
        }
    }

    fn publish(&self, dropped: u64, rate: f64, points: (usize, usize)) -> LidarHealth {
        let h = LidarHealth {
            counters: self.source.counters(),
            revolutions_per_s: rate,
            points_per_revolution: points.0,
            valid_points_per_revolution: points.1,
            dropped_revolutions: dropped,
        };
        if let Ok(mut g) = self.health.lock() {
            *g = h;
        }
        h
    }
}

/// Sends an event that must not be dropped (a disconnect, a final result): retries while
/// the channel is full, until delivered, `cancel` is set or the receiver is gone. Calls
/// the waker once delivered.
pub(crate) fn send_until_delivered<T>(
    tx: &SyncSender<T>,
    mut event: T,
    cancel: &AtomicBool,
    waker: &Waker,
) -> bool {
    loop {
        match tx.try_send(event) {
            Ok(()) => {
                waker();
                return true;
            }
            Err(TrySendError::Full(e)) => {
                if cancel.load(Ordering::SeqCst) {
                    return false;
                }
                event = e;
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(TrySendError::Disconnected(_)) => return false,
        }
    }
}

/// A [`LidarSource`] over any byte transport and sans-IO decoder: the thin port loop of
/// every serial lidar. Reads a chunk (waiting at most the caller's `max_wait`), stamps it,
/// feeds the decoder, cuts the frames into revolutions with a
/// [`RevolutionAssembler`](crate::device::lidar::revolution::RevolutionAssembler) (which
/// applies the mounting and drops the partial first revolution), and yields them one by
/// one. A read error is a disconnect; no bytes for [`DecoderSource::silence_timeout`] is
/// [`SourceError::Silent`].
pub struct DecoderSource<L, D: crate::device::lidar::Decoder> {
    link: L,
    decoder: D,
    assembler: crate::device::lidar::revolution::RevolutionAssembler,
    info: LidarInfo,
    buf: Vec<u8>,
    frames: Vec<D::Frame>,
    ready: std::collections::VecDeque<(Scan, Instant)>,
    yielded: u64,
    last_data: Instant,
    silence_timeout: Duration,
}

impl<L, D> DecoderSource<L, D>
where
    L: crate::device::rail_driver::ByteLink,
    D: crate::device::lidar::Decoder + Send + 'static,
    D::Frame: crate::device::lidar::ScanFrame + Send,
{
    /// A source reading `link` with `decoder`, applying `mounting`; `info` is the session
    /// metadata (the mounting is recorded in it here).
    pub fn new(
        link: L,
        decoder: D,
        mounting: crate::device::lidar::revolution::Mounting,
        mut info: LidarInfo,
    ) -> Self {
        mounting.record(&mut info);
        Self {
            link,
            decoder,
            assembler: crate::device::lidar::revolution::RevolutionAssembler::new(mounting),
            info,
            buf: vec![0; 4096],
            frames: Vec::new(),
            ready: std::collections::VecDeque::new(),
            yielded: 0,
            last_data: Instant::now(),
            silence_timeout: Duration::from_secs(2),
        }
    }

    /// How long without a byte counts as a lost lidar. Default: 2 s.
    #[must_use]
    pub fn silence_timeout(mut self, timeout: Duration) -> Self {
        self.silence_timeout = timeout;
        self
    }

    fn pop(&mut self) -> Option<Revolution> {
        let (scan, received) = self.ready.pop_front()?;
        let seq = self.yielded;
        self.yielded += 1;
        Some(Revolution {
            scan,
            received,
            seq,
        })
    }
}

impl<L, D> LidarSource for DecoderSource<L, D>
where
    L: crate::device::rail_driver::ByteLink,
    D: crate::device::lidar::Decoder + Send + 'static,
    D::Frame: crate::device::lidar::ScanFrame + Send,
{
    fn info(&self) -> LidarInfo {
        self.info.clone()
    }

    fn next_revolution(&mut self, max_wait: Duration) -> Result<Option<Revolution>, SourceError> {
        if let Some(r) = self.pop() {
            return Ok(Some(r));
        }
        let n = self
            .link
            .read(&mut self.buf, max_wait)
            .map_err(SourceError::Disconnected)?;
        let now = Instant::now();
        if n == 0 {
            let silent = now.duration_since(self.last_data);
            if silent > self.silence_timeout {
                return Err(SourceError::Silent {
                    after_s: silent.as_secs_f64(),
                });
            }
            return Ok(None);
        }
        self.last_data = now;
        let bytes = self.buf.get(..n).unwrap_or_default();
        self.decoder.feed(bytes, &mut self.frames);
        let mut scans = Vec::new();
        for f in self.frames.drain(..) {
            self.assembler.push_frame(&f, &mut scans);
        }
        self.ready.extend(scans.into_iter().map(|s| (s, now)));
        Ok(self.pop())
    }

    fn counters(&self) -> SourceCounters {
        SourceCounters::from_decoder(self.decoder.stats(), self.yielded)
    }
}
