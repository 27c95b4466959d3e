//! Rail devices and the threaded [`RailHandle`].
//!
//! The rail logic ([`RailLogic`]: GRBL, manual, simulated) is sans-IO; a [`RailDevice`]
//! adds the plumbing that moves bytes and time ([`RailDevice::pump`]) and the session
//! metadata. [`RailHandle::spawn`] runs any `RailDevice` on a thread named `rail`:
//! commands ([`RailCommand`]) go in over a small bounded channel, [`RailHandleEvent`]s
//! come out over a bounded channel, and the waker is called after every send.
//!
//! - A command the logic refuses (out of travel, busy, alarm…) is answered with
//!   [`RailHandleEvent::Refused`]; nothing was sent to the controller.
//! - Position reports are droppable (try_send, counted in [`RailStatus::dropped_events`]);
//!   every other event is delivered (the thread waits for room, or for the handle to be
//!   dropped).
//! - The handle is a [`Worker`]: [`RailHandle::send`] never blocks (a full queue is an
//!   error), and dropping the handle stops the thread without waiting for it
//!   ([`RailHandle::shutdown`] waits). A [`RailCommand::StopNow`] still queued is applied
//!   first (other queued commands are not started). A move already under way is not
//!   stopped by the drop itself: send `StopNow` first for that.
//! - When the link is lost ([`RailDevice::pump`] fails, or the logic falls to
//!   [`RailState::Disconnected`] after having been connecting or connected, e.g. no GRBL
//!   banner or a silent controller) the thread sends one
//!   [`RailHandleEvent::Disconnected`] (with the logic's last error as the reason) and
//!   ends.
//!
//! [`GrblLink`] is the GRBL `RailDevice` over any [`ByteLink`] (a serial port, a pseudo
//! terminal, an in-process emulator); [`ManualRail`] is a `RailDevice` as it is.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::clock::Clock;
use super::rail::{GrblRail, ManualRail, RailError, RailEvent, RailLogic, RailState};
use super::source::{Waker, send_until_delivered};
use super::worker::{SendError, Worker, WorkerEnds};
use crate::model::RailInfo;

/// A byte transport: a serial port, a pseudo terminal, an in-process emulator.
pub trait ByteLink: Send + 'static {
    /// Reads what is available into `buf`, waiting at most about `max_wait` for the first
    /// byte. `Ok(0)` means nothing arrived in time (not an error).
    ///
    /// # Errors
    /// The link is gone (port closed, unplugged): the text says why.
    fn read(&mut self, buf: &mut [u8], max_wait: Duration) -> Result<usize, String>;

    /// Writes all of `bytes`.
    ///
    /// # Errors
    /// The link is gone: the text says why.
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), String>;
}

/// A rail the `rail` thread can run: the logic plus the plumbing.
pub trait RailDevice: RailLogic + Send + 'static {
    /// Metadata recorded in the session's `rail` field.
    fn info(&self) -> RailInfo;

    /// Moves bytes and time: waits at most about `max_wait` for input, feeds it and the
    /// current time to the logic, writes what the logic wants sent. Called in a loop by
    /// the handle's thread, between commands.
    ///
    /// # Errors
    /// The link is gone for good (the text says why).
    fn pump(&mut self, max_wait: Duration) -> Result<(), String>;

    /// The operator confirms where the rail is (`None`: at the requested target). Only a
    /// manual rail needs this.
    ///
    /// # Errors
    /// [`RailError::Unsupported`] by default; a manual rail refuses positions outside its
    /// limits.
    fn confirm(&mut self, position_mm: Option<f64>) -> Result<(), RailError> {
        let _ = position_mm;
        Err(RailError::Unsupported("operator confirmation"))
    }
}

impl RailDevice for ManualRail {
    fn info(&self) -> RailInfo {
        RailInfo {
            model: Some("manual".to_owned()),
            ..RailInfo::default()
        }
    }

    fn pump(&mut self, max_wait: Duration) -> Result<(), String> {
        // Nothing to move: the operator's confirmation arrives as a command.
        std::thread::sleep(max_wait.min(Duration::from_millis(20)));
        Ok(())
    }

    fn confirm(&mut self, position_mm: Option<f64>) -> Result<(), RailError> {
        match position_mm {
            Some(p) => ManualRail::confirm(self, p),
            None => self.confirm_at_target(),
        }
    }
}

/// A [`GrblRail`] over a [`ByteLink`], timed by a [`Clock`].
pub struct GrblLink<L> {
    rail: GrblRail,
    link: L,
    clock: Clock,
    buf: Vec<u8>,
}

impl<L: ByteLink> GrblLink<L> {
    /// Wraps `rail` and `link` and starts connecting ([`GrblRail::connect`]).
    pub fn new(mut rail: GrblRail, link: L, clock: Clock) -> Self {
        rail.connect();
        Self {
            rail,
            link,
            clock,
            buf: vec![0; 512],
        }
    }

    /// The GRBL logic (settings, machine state…).
    #[must_use]
    pub fn rail(&self) -> &GrblRail {
        &self.rail
    }
}

impl<L: ByteLink> super::rail::RailLogicVia for GrblLink<L> {
    type Logic = GrblRail;
    fn logic(&self) -> &GrblRail {
        &self.rail
    }
    fn logic_mut(&mut self) -> &mut GrblRail {
        &mut self.rail
    }
}

impl<L: ByteLink> RailDevice for GrblLink<L> {
    fn info(&self) -> RailInfo {
        RailInfo {
            model: Some("GRBL".to_owned()),
            axis: Some(self.rail.config().axis.letter().to_string()),
            ..RailInfo::default()
        }
    }

    fn pump(&mut self, max_wait: Duration) -> Result<(), String> {
        let out = self.rail.poll(self.clock.now_s());
        if !out.is_empty()
            && let Err(e) = self.link.write_all(&out)
        {
            self.rail.disconnect();
            return Err(e);
        }
        match self.link.read(&mut self.buf, max_wait) {
            Ok(n) => {
                let bytes = self.buf.get(..n).unwrap_or_default();
                self.rail.on_bytes(bytes, self.clock.now_s());
                Ok(())
            }
            Err(e) => {
                self.rail.disconnect();
                Err(e)
            }
        }
    }
}

/// Commands to a [`RailHandle`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RailCommand {
    /// Move to this position, mm (refused before anything is sent when out of travel).
    MoveTo(f64),
    /// Sweep to a position at a feed ([`RailLogic::sweep_to`]).
    SweepTo {
        /// The target, mm.
        target_mm: f64,
        /// The feed, mm/min.
        feed_mm_per_min: f64,
    },
    /// Run the homing cycle.
    Home,
    /// Stop now (feed hold).
    StopNow,
    /// Resume after a stop.
    Resume,
    /// Manual rail: the operator confirms the position (`None`: at the target).
    Confirm(Option<f64>),
}

/// What a [`RailHandle`] reports.
#[derive(Debug, Clone, PartialEq)]
pub enum RailHandleEvent {
    /// An event of the rail logic (state, position, move done/failed, alarm…).
    Rail(RailEvent),
    /// A command was refused before anything was sent.
    Refused {
        /// The command.
        command: RailCommand,
        /// Why.
        error: RailError,
    },
    /// The link is gone; the thread has ended. The text says why.
    Disconnected(String),
}

/// The latest rail state and position (shared snapshot, updated by the thread).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RailStatus {
    /// The state.
    pub state: RailState,
    /// The last known position, mm.
    pub position_mm: Option<f64>,
    /// Position events dropped because the consumer was behind.
    pub dropped_events: u64,
}

/// Options of a [`RailHandle`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RailHandleOptions {
    /// Capacity of the event channel. Default: 64.
    pub event_capacity: usize,
    /// Longest wait in one [`RailDevice::pump`] call. Default: 10 ms.
    pub pump_wait: Duration,
}

impl Default for RailHandleOptions {
    fn default() -> Self {
        Self {
            event_capacity: 64,
            pump_wait: Duration::from_millis(10),
        }
    }
}

/// A rail device running on its own thread (`rail`).
pub struct RailHandle {
    worker: Worker<RailCommand, RailHandleEvent>,
    info: RailInfo,
    limits: super::rail::TravelLimits,
    status: Arc<Mutex<RailStatus>>,
}

impl std::fmt::Debug for RailHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RailHandle")
            .field("info", &self.info)
            .field("status", &self.status())
            .finish_non_exhaustive()
    }
}

impl RailHandle {
    /// Starts `device` on a thread named `rail` with default options.
    ///
    /// # Errors
    /// The OS refused to start a thread.
    pub fn spawn<D: RailDevice>(device: D, waker: Waker) -> std::io::Result<Self> {
        Self::spawn_with(device, waker, RailHandleOptions::default())
    }

    /// Starts `device` on a thread named `rail`.
    ///
    /// # Errors
    /// The OS refused to start a thread.
    pub fn spawn_with<D: RailDevice>(
        device: D,
        waker: Waker,
        opts: RailHandleOptions,
    ) -> std::io::Result<Self> {
        let info = device.info();
        let limits = device.limits();
        let status = Arc::new(Mutex::new(RailStatus {
            state: device.state(),
            position_mm: device.position_mm(),
            dropped_events: 0,
        }));
        let shared = Arc::clone(&status);
        let worker = Worker::spawn(
            "rail",
            8,
            opts.event_capacity,
            move |ends: WorkerEnds<RailCommand, RailHandleEvent>| {
                RailWorker {
                    device,
                    cmd_rx: ends.commands,
                    event_tx: ends.events,
                    cancel: ends.cancel,
                    waker,
                    opts,
                    status: shared,
                    dropped: 0,
                    was_connected: false,
                    last_error: None,
                }
                .run();
            },
        )?;
        Ok(Self {
            worker,
            info,
            limits,
            status,
        })
    }

    /// The device's metadata.
    #[must_use]
    pub fn info(&self) -> &RailInfo {
        &self.info
    }

    /// The device's travel limits.
    #[must_use]
    pub fn limits(&self) -> super::rail::TravelLimits {
        self.limits
    }

    /// The latest state and position.
    #[must_use]
    pub fn status(&self) -> RailStatus {
        self.status.lock().map(|s| *s).unwrap_or(RailStatus {
            state: RailState::Disconnected,
            position_mm: None,
            dropped_events: 0,
        })
    }

    /// Sends a command without waiting (for the UI).
    ///
    /// # Errors
    /// The (small) queue is full or the thread has ended.
    pub fn send(&self, cmd: RailCommand) -> Result<(), SendError> {
        self.worker.send(cmd)
    }

    /// Sends a command, waiting for room in the queue while the thread runs (for worker
    /// threads such as the sequencer).
    ///
    /// # Errors
    /// The thread has ended.
    pub fn send_waiting(&self, cmd: RailCommand) -> Result<(), SendError> {
        self.worker.send_waiting(cmd)
    }

    /// The next event if one is waiting.
    ///
    /// # Errors
    /// [`TryRecvError::Empty`] or [`TryRecvError::Disconnected`] (thread ended, all read).
    pub fn try_recv(&self) -> Result<RailHandleEvent, TryRecvError> {
        self.worker.try_recv()
    }

    /// The next event, waiting at most `timeout`.
    ///
    /// # Errors
    /// As [`Receiver::recv_timeout`].
    pub fn recv_timeout(
        &self,
        timeout: Duration,
    ) -> Result<RailHandleEvent, std::sync::mpsc::RecvTimeoutError> {
        self.worker.recv_timeout(timeout)
    }

    /// Whether the thread is still running.
    #[must_use]
    pub fn is_running(&self) -> bool {
        self.worker.is_running()
    }

    /// Stops the thread (applying a queued [`RailCommand::StopNow`] first) and waits for
    /// it to end; `false` if it had panicked. Not for the UI thread, where dropping the
    /// handle is the way.
    pub fn shutdown(self) -> bool {
        self.worker.shutdown().is_some()
    }
}

struct RailWorker<D> {
    device: D,
    cmd_rx: Receiver<RailCommand>,
    event_tx: SyncSender<RailHandleEvent>,
    cancel: Arc<AtomicBool>,
    waker: Waker,
    opts: RailHandleOptions,
    status: Arc<Mutex<RailStatus>>,
    dropped: u64,
    /// Whether the logic was ever out of `Disconnected` (connecting counts).
    was_connected: bool,
    /// The last [`RailEvent::Error`], for the disconnect message.
    last_error: Option<RailError>,
}

impl<D: RailDevice> RailWorker<D> {
    fn run(mut self) {
        if self.run_loop() {
            self.shutdown();
        }
    }

    /// At shutdown (handle dropped), commands still queued are not started, except a
    /// stop-now: it is applied and pumped out, so "stop now, then drop" really stops.
    fn shutdown(&mut self) {
        let mut stop = false;
        while let Ok(cmd) = self.cmd_rx.try_recv() {
            stop |= cmd == RailCommand::StopNow;
        }
        if stop {
            self.device.stop_now();
            // Best effort: the link may be gone already.
            self.device.pump(Duration::ZERO).ok();
            self.update_status();
        }
    }

    /// The main loop; `true` when it ended because the handle was dropped (rather than a
    /// lost link or receiver).
    fn run_loop(&mut self) -> bool {
        while !self.cancel.load(Ordering::SeqCst) {
            loop {
                match self.cmd_rx.try_recv() {
                    Ok(cmd) => self.apply(cmd),
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => return true,
                }
            }
            let pumped = self.device.pump(self.opts.pump_wait);
            if !self.forward_events() {
                return true;
            }
            let state = self.device.state();
            if state != RailState::Disconnected {
                self.was_connected = true;
            }
            let reason = match pumped {
                Err(e) => Some(e),
                Ok(()) if self.was_connected && state == RailState::Disconnected => {
                    Some(self.last_error.take().map_or_else(
                        || "the controller stopped answering".to_owned(),
                        |e| e.to_string(),
                    ))
                }
                Ok(()) => None,
            };
            if let Some(reason) = reason {
                self.update_status();
                send_until_delivered(
                    &self.event_tx,
                    RailHandleEvent::Disconnected(reason),
                    &self.cancel,
                    &self.waker,
                );
                return false;
            }
        }
        true
    }

    fn apply(&mut self, cmd: RailCommand) {
        let result = match cmd {
            RailCommand::MoveTo(mm) => self.device.move_to(mm),
            RailCommand::SweepTo {
                target_mm,
                feed_mm_per_min,
            } => self.device.sweep_to(target_mm, feed_mm_per_min),
            RailCommand::Home => self.device.home(),
            RailCommand::StopNow => {
                self.device.stop_now();
                Ok(())
            }
            RailCommand::Resume => self.device.resume(),
            RailCommand::Confirm(p) => self.device.confirm(p),
        };
        if let Err(error) = result {
            send_until_delivered(
                &self.event_tx,
                RailHandleEvent::Refused {
                    command: cmd,
                    error,
                },
                &self.cancel,
                &self.waker,
            );
        }
        self.forward_events();
    }

    /// Forwards the logic's events; `false` when the receiver is gone.
    fn forward_events(&mut self) -> bool {
        self.update_status();
        while let Some(ev) = self.device.next_event() {
            if let RailEvent::Error(e) = &ev {
                self.last_error = Some(e.clone());
            }
            if matches!(ev, RailEvent::Position { .. }) {
                match self.event_tx.try_send(RailHandleEvent::Rail(ev)) {
                    Ok(()) => (self.waker)(),
                    Err(TrySendError::Full(_)) => self.dropped += 1,
                    Err(TrySendError::Disconnected(_)) => return false,
                }
            } else if !send_until_delivered(
                &self.event_tx,
                RailHandleEvent::Rail(ev),
                &self.cancel,
                &self.waker,
            ) {
                return false;
            }
        }
        self.update_status();
        true
    }

    fn update_status(&self) {
        if let Ok(mut s) = self.status.lock() {
            *s = RailStatus {
                state: self.device.state(),
                position_mm: self.device.position_mm(),
                dropped_events: self.dropped,
            };
        }
    }
}

/// A [`ByteLink`] to an in-process [`GrblEmulator`](super::rail::GrblEmulator) running
/// on a [`Clock`]: the whole GRBL path (protocol, controller logic, rail thread) without a
/// port. [`EmulatorLink::unplug_flag`] makes the next read fail, as a pulled cable does.
pub struct EmulatorLink {
    emu: super::rail::GrblEmulator,
    clock: Clock,
    last_s: f64,
    pending: std::collections::VecDeque<u8>,
    unplugged: Arc<AtomicBool>,
}

impl EmulatorLink {
    /// Powers up `emu` at the clock's current time.
    #[must_use]
    pub fn new(emu: super::rail::GrblEmulator, clock: Clock) -> Self {
        Self {
            emu,
            last_s: clock.now_s(),
            clock,
            pending: std::collections::VecDeque::new(),
            unplugged: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Set it to unplug the link.
    #[must_use]
    pub fn unplug_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.unplugged)
    }

    fn advance(&mut self) {
        let now = self.clock.now_s();
        let dt = now - self.last_s;
        if dt > 0.0 {
            self.emu.advance(dt);
            self.last_s = now;
        }
        self.pending.extend(self.emu.take_output());
    }
}

impl ByteLink for EmulatorLink {
    fn read(&mut self, buf: &mut [u8], max_wait: Duration) -> Result<usize, String> {
        let deadline = std::time::Instant::now() + max_wait;
        loop {
            if self.unplugged.load(Ordering::SeqCst) {
                return Err("emulated GRBL unplugged".to_owned());
            }
            self.advance();
            if !self.pending.is_empty() {
                let n = buf.len().min(self.pending.len());
                for (dst, src) in buf.iter_mut().zip(self.pending.drain(..n)) {
                    *dst = src;
                }
                return Ok(n);
            }
            if std::time::Instant::now() >= deadline {
                return Ok(0);
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), String> {
        if self.unplugged.load(Ordering::SeqCst) {
            return Err("emulated GRBL unplugged".to_owned());
        }
        self.advance();
        self.emu.receive(bytes);
        Ok(())
    }
}
