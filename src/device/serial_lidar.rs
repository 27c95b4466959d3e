//! Lidars on a serial port: the thin loop between a port and a sans-IO decoder.
//!
//! [`SerialLidar`] owns the port, the protocol's decoder (or the RPLIDAR start-sequence
//! driver) and a [`RevolutionAssembler`] with the unit's [`Mounting`]. Each call of
//! [`SerialLidar::read_revolution`] reads 512-byte chunks with a short timeout, stamps
//! each chunk with `Instant::now()` and the configured [`Clock`], feeds the decoder and the
//! assembler, and returns the first complete revolution (the partial first one is dropped
//! by the assembler). A
//! read timeout is "no data yet"; any other read error is a disconnect; no valid frame
//! for [`SerialLidarConfig::silence`] is reported as [`PortError::Silent`].
//!
//! Opening ([`SerialLidar::open`]):
//! - Delta-2 and LDROBOT stream unprompted. The baud is found by trying each candidate
//!   (Delta: 230400 then 115200) for up to [`SerialLidarConfig::detect_window`] and
//!   scoring the decoder: at least [`MIN_DETECT_FRAMES`] frames, and the bytes in
//!   accepted frames outnumbering the bytes skipped. Nothing at any rate:
//!   [`PortError::NoData`]; bytes but no frames: [`PortError::NoValidFrames`]
//!   ("no valid Delta-2 frames at 230400/115200 baud on PORT").
//! - YDLIDAR: the motor is switched on (DTR asserted, as the YDLIDAR SDK's `startMotor`),
//!   the device info asked for (`A5 90`, waiting at most [`YD_INFO_WAIT`] for it or for
//!   packets: an X2 streams and does not answer) and `A5 60` sent, at each baud rate tried
//!   (X4 128000, X2 115200, T-mini 230400); then as Delta-2. Dropping the lidar sends
//!   `A5 65` and clears DTR.
//! - RPLIDAR runs the `rplidar` branch's [`RplidarDriver`] start sequence (STOP, flush,
//!   GET_HEALTH, GET_INFO, the mode table, motor on, the chosen mode's scan request). DTR
//!   motor control (A1) is applied with
//!   [`set_dtr_tolerant`]: a refusal (pseudo-terminals) becomes a warning in
//!   [`SerialLidar::warnings`]. Dropping the lidar sends STOP and stops the motor.
//!
//! Every return is timed (`Scan::t_s`, seconds of [`SerialLidarConfig::clock`]) by a
//! [`FrameStamper`] (see [`super::lidar::timing`]): each chunk is fed to the decoder byte by
//! byte so that every frame's last byte is located in the chunk, and that byte's arrival
//! (the chunk's stamp minus the transfer time of the bytes after it) times the frame.
//! (YDLIDAR chunks are fed whole, as its decoder's width detection expects: the chunk's
//! last frame is located exactly, the earlier ones get its arrival, an upper bound.)
//! LDROBOT frames are then mapped by their own millisecond timestamps once that clock is
//! locked; the other protocols are timed along the rotation.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::clock::Clock;
use super::lidar::delta2::Delta2Decoder;
use super::lidar::ldrobot::{self, LdDecoder, LdFrame, LdMessage};
use super::lidar::revolution::{Mounting, RevolutionAssembler};
use super::lidar::rplidar::{
    Action, Measurement, ModeChoice, MotorControl, RplidarDriver, StartError,
};
use super::lidar::timing::{
    DeviceStamp, FrameStamper, ReceiptConfig, StamperStats, byte_arrival_s, byte_time_s,
    feed_located, feed_whole_located,
};
use super::lidar::ydlidar::{self, YdDecoder, YdDeviceInfo, YdMessage};
use super::lidar::{Decoder, DecoderStats, LidarSample, ScanFrame};
use super::port::{PortError, Protocol, SerialLink, bauds_text, set_dtr_tolerant};
use super::source::{LidarSource, Revolution, SourceCounters, SourceError};
use crate::model::{LidarInfo, Scan};

/// Bytes read per chunk.
pub const CHUNK_BYTES: usize = 512;
/// How long a YDLIDAR is given to answer `A5 90` (device info) before the scan is started
/// anyway: the SDK's answer arrives within a few milliseconds; this bounds what a device
/// that does not answer (an X2 that streams, a wrong baud rate) costs.
pub const YD_INFO_WAIT: Duration = Duration::from_millis(200);
/// Frames needed at a baud rate before it is accepted.
pub const MIN_DETECT_FRAMES: u64 = 3;
/// Longest single read wait, so callers' deadlines are kept.
const MAX_READ_WAIT: Duration = Duration::from_millis(50);

/// How to open a serial lidar.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialLidarConfig {
    /// Protocol: [`Protocol::Delta`], [`Protocol::Ld06`] or [`Protocol::Rplidar`].
    pub protocol: Protocol,
    /// Port path (a USB adapter, or any pseudo-terminal).
    pub port: String,
    /// Baud rates to try, in order (one entry: no auto-detection).
    pub bauds: Vec<u32>,
    /// Applied to every angle before it is stored. Default: none.
    pub mounting: Mounting,
    /// Time allowed per baud rate to find frames (and for the RPLIDAR start sequence).
    /// Default: 1.5 s.
    pub detect_window: Duration,
    /// No valid frame for this long is an error. Default: 2 s.
    pub silence: Duration,
    /// RPLIDAR motor control. Default: [`MotorControl::Auto`] (DTR, PWM or rpm by model).
    pub rplidar_motor: MotorControl,
    /// RPLIDAR scan mode. Default: [`ModeChoice::Best`].
    pub rplidar_mode: ModeChoice,
    /// The clock every return is timed on (`Scan::t_s`, seconds of [`Clock::now_s`]); pass
    /// the rig's. Default: [`Clock::real`] made with the config.
    pub clock: Clock,
}

impl SerialLidarConfig {
    /// Defaults for `protocol` on `port` (the protocol's baud candidates).
    #[must_use]
    pub fn new(protocol: Protocol, port: &str) -> Self {
        Self {
            protocol,
            port: port.to_owned(),
            bauds: protocol.default_bauds().to_vec(),
            mounting: Mounting::default(),
            detect_window: Duration::from_millis(1500),
            silence: Duration::from_secs(2),
            rplidar_motor: MotorControl::Auto,
            rplidar_mode: ModeChoice::Best,
            clock: Clock::real(),
        }
    }
}

/// Counters of a serial lidar (cumulative since it was opened, detection included).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SerialLidarStats {
    /// The decoder's counters.
    pub decoder: DecoderStats,
    /// Bytes read from the port.
    pub bytes_received: u64,
    /// Complete revolutions produced.
    pub revolutions: u64,
    /// Samples of the partial first revolution, dropped.
    pub partial_samples_dropped: u64,
    /// How the frames were timed (since the baud rate was found).
    pub timing: StamperStats,
}

/// The protocol engine behind the port.
enum Engine {
    Delta(Delta2Decoder),
    Ld(LdDecoder),
    Rplidar(Box<RplidarDriver>),
    Yd(YdDecoder),
}

impl Engine {
    fn fresh(cfg: &SerialLidarConfig) -> Option<Self> {
        match cfg.protocol {
            Protocol::Delta => Some(Self::Delta(Delta2Decoder::new())),
            Protocol::Ld06 => Some(Self::Ld(LdDecoder::new())),
            Protocol::Rplidar => Some(Self::Rplidar(Box::new(RplidarDriver::new(
                cfg.rplidar_mode.clone(),
                cfg.rplidar_motor,
            )))),
            Protocol::Ydlidar => Some(Self::Yd(YdDecoder::new())),
            Protocol::Sim | Protocol::Grbl => None,
        }
    }

    fn stats(&self) -> DecoderStats {
        match self {
            Self::Delta(d) => d.stats(),
            Self::Ld(d) => d.stats(),
            Self::Rplidar(d) => d.stats().common,
            Self::Yd(d) => d.stats(),
        }
    }

    fn buffered(&self) -> usize {
        match self {
            Self::Delta(d) => d.buffered_len(),
            Self::Ld(d) => d.buffered_len(),
            Self::Rplidar(_) => 0,
            Self::Yd(d) => d.buffered_len(),
        }
    }

    /// Feeds one chunk received at `chunk.received_s`; times every return and sends
    /// completed revolutions to `out`. Returns the last YDLIDAR device info in the chunk
    /// (the RPLIDAR driver keeps its own).
    fn feed(&mut self, bytes: &[u8], chunk: Chunk, sink: &mut Sink<'_>) -> Option<YdDeviceInfo> {
        match self {
            Self::Delta(d) => {
                feed_frames(d, bytes, chunk, Locate::Bytewise, |_| None, sink);
                None
            }
            Self::Ld(d) => {
                feed_frames(d, bytes, chunk, Locate::Bytewise, ld_device_stamp, sink);
                None
            }
            // Its width detection looks past a packet: fed whole, as it expects.
            Self::Yd(d) => feed_frames(d, bytes, chunk, Locate::Whole, |_| None, sink)
                .into_iter()
                .rev()
                .find_map(|f| match f.message {
                    YdMessage::Info(info) => Some(info),
                    _ => None,
                }),
            Self::Rplidar(d) => {
                feed_rplidar(d, bytes, chunk, sink);
                None
            }
        }
    }
}

/// A chunk as received: when, how long, and the transfer time of one byte (host seconds).
#[derive(Debug, Clone, Copy)]
struct Chunk {
    received_s: f64,
    len: usize,
    byte_time_s: f64,
}

impl Chunk {
    /// When the chunk's byte `index` arrived.
    fn arrival_s(&self, index: usize) -> f64 {
        byte_arrival_s(self.received_s, self.len, index, self.byte_time_s)
    }
}

/// Where timed samples go: the stamper, the assembler and the completed revolutions.
struct Sink<'a> {
    stamper: &'a mut FrameStamper,
    assembler: &'a mut RevolutionAssembler,
    out: &'a mut Vec<Scan>,
}

/// An LDROBOT measurement's timestamp and speed.
fn ld_device_stamp(frame: &LdFrame) -> Option<DeviceStamp> {
    match &frame.message {
        LdMessage::Measurement(m) => Some(DeviceStamp {
            timestamp_ms: m.timestamp_ms,
            speed_deg_per_s: m.speed_deg_per_s,
        }),
        _ => None,
    }
}

/// How a chunk's frames are located in it.
#[derive(Debug, Clone, Copy)]
enum Locate {
    /// Exactly, feeding one byte at a time ([`feed_located`]).
    Bytewise,
    /// Fed whole; the chunk's last frame exactly, the others bounded ([`feed_whole_located`]).
    Whole,
}

/// Decodes a chunk with a frame decoder, locating each frame's end, and times its returns;
/// returns the frames (for the messages that are not returns).
fn feed_frames<D: Decoder>(
    decoder: &mut D,
    bytes: &[u8],
    chunk: Chunk,
    locate: Locate,
    device: impl Fn(&D::Frame) -> Option<DeviceStamp>,
    sink: &mut Sink<'_>,
) -> Vec<D::Frame>
where
    D::Frame: ScanFrame,
{
    let mut frames = Vec::new();
    match locate {
        Locate::Bytewise => feed_located(bytes, |b, out| decoder.feed(b, out), &mut frames),
        Locate::Whole => feed_whole_located(decoder, bytes, &mut frames),
    }
    let mut times = Vec::new();
    for (end, frame) in &frames {
        times.clear();
        sink.stamper.stamp_frame(
            frame.samples(),
            device(frame),
            chunk.arrival_s(*end),
            &mut times,
        );
        sink.assembler.push_frame_timed(frame, &times, sink.out);
    }
    frames.into_iter().map(|(_, frame)| frame).collect()
}

/// Decodes a chunk with the RPLIDAR driver; the measurements completed by one byte are
/// timed as one frame.
fn feed_rplidar(driver: &mut RplidarDriver, bytes: &[u8], chunk: Chunk, sink: &mut Sink<'_>) {
    let mut located: Vec<(usize, Measurement)> = Vec::new();
    feed_located(bytes, |b, out| driver.on_bytes(b, out), &mut located);
    let mut samples: Vec<LidarSample> = Vec::new();
    let mut times = Vec::new();
    for group in located.chunk_by(|a, b| a.0 == b.0) {
        let Some(&(end, _)) = group.first() else {
            continue;
        };
        samples.clear();
        samples.extend(group.iter().map(|(_, m)| m.to_sample()));
        times.clear();
        sink.stamper
            .stamp_frame(&samples, None, chunk.arrival_s(end), &mut times);
        for ((_, m), (s, t)) in group.iter().zip(samples.iter().zip(&times)) {
            if let Some(scan) = sink.assembler.push_timed(*s, Some(*t), m.new_revolution) {
                sink.out.push(scan);
            }
        }
    }
}

/// The stamper for a protocol: LDROBOT frames carry a millisecond clock; the others are
/// timed by receipt along the rotation.
fn fresh_stamper(protocol: Protocol, clock: &Clock) -> FrameStamper {
    match protocol {
        Protocol::Ld06 => FrameStamper::device_clock(
            ldrobot::TIMESTAMP_WRAP_MS,
            ReceiptConfig::default(),
            clock.speed(),
        ),
        _ => FrameStamper::receipt(ReceiptConfig::default(), clock.speed()),
    }
}

/// A lidar on a serial port. See the module docs.
pub struct SerialLidar {
    link: SerialLink,
    protocol: Protocol,
    baud: u32,
    engine: Engine,
    assembler: RevolutionAssembler,
    clock: Clock,
    stamper: FrameStamper,
    ready: VecDeque<(Scan, Instant)>,
    buf: Vec<u8>,
    bytes_received: u64,
    last_frame: Instant,
    last_frames_ok: u64,
    silence: Duration,
    info: LidarInfo,
    /// The YDLIDAR's answer to `A5 90`, when it gave one.
    yd_info: Option<YdDeviceInfo>,
    warnings: Vec<String>,
    /// Revolutions handed out through [`LidarSource`].
    seq: u64,
}

impl std::fmt::Debug for SerialLidar {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialLidar")
            .field("port", &self.link.name())
            .field("protocol", &self.protocol)
            .field("baud", &self.baud)
            .finish_non_exhaustive()
    }
}

impl SerialLidar {
    /// Opens the port, finds the baud rate (or starts the RPLIDAR) and returns a lidar
    /// whose frames are flowing.
    ///
    /// # Errors
    /// Port errors ([`PortError::NotFound`], [`PortError::PermissionDenied`],
    /// [`PortError::Busy`]), [`PortError::NoData`], [`PortError::NoValidFrames`],
    /// [`PortError::Start`], [`PortError::Disconnected`]; all name the port.
    pub fn open(cfg: &SerialLidarConfig) -> Result<Self, PortError> {
        let Some(&first_baud) = cfg.bauds.first() else {
            return Err(PortError::Start {
                port: cfg.port.clone(),
                reason: "no baud rate to try".to_owned(),
            });
        };
        let Some(engine) = Engine::fresh(cfg) else {
            return Err(PortError::Start {
                port: cfg.port.clone(),
                reason: format!("{} is not a serial lidar protocol", cfg.protocol.as_str()),
            });
        };
        let link = SerialLink::open(&cfg.port, first_baud)?;
        let mut lidar = SerialLidar {
            link,
            protocol: cfg.protocol,
            baud: first_baud,
            engine,
            assembler: RevolutionAssembler::new(cfg.mounting),
            clock: cfg.clock,
            stamper: fresh_stamper(cfg.protocol, &cfg.clock),
            ready: VecDeque::new(),
            buf: vec![0; CHUNK_BYTES],
            bytes_received: 0,
            last_frame: Instant::now(),
            last_frames_ok: 0,
            silence: cfg.silence,
            info: LidarInfo::default(),
            yd_info: None,
            warnings: Vec::new(),
            seq: 0,
        };
        match cfg.protocol {
            Protocol::Rplidar => lidar.start_rplidar(cfg)?,
            _ => lidar.detect_baud(cfg)?,
        }
        lidar.last_frame = Instant::now();
        lidar.last_frames_ok = lidar.engine.stats().frames_ok;
        lidar.info = lidar.make_info(cfg);
        Ok(lidar)
    }

    /// Tries each baud rate until frames decode.
    fn detect_baud(&mut self, cfg: &SerialLidarConfig) -> Result<(), PortError> {
        let mut total_bytes = 0u64;
        let mut total_skipped = 0u64;
        let started = Instant::now();
        for (i, &baud) in cfg.bauds.iter().enumerate() {
            if i > 0 {
                self.link.set_baud(baud)?;
                self.link.clear_input()?;
            }
            self.baud = baud;
            self.engine = Engine::fresh(cfg).ok_or_else(|| PortError::Start {
                port: cfg.port.clone(),
                reason: "not a lidar protocol".to_owned(),
            })?;
            self.assembler = RevolutionAssembler::new(cfg.mounting);
            self.stamper = fresh_stamper(cfg.protocol, &self.clock);
            self.ready.clear();
            let mut bytes_here = 0u64;
            if cfg.protocol == Protocol::Ydlidar {
                bytes_here += self.start_ydlidar(i == 0)?;
            }
            let deadline = Instant::now() + cfg.detect_window;
            while Instant::now() < deadline {
                let wait = deadline
                    .saturating_duration_since(Instant::now())
                    .min(MAX_READ_WAIT);
                let n = self.read_chunk(wait)?;
                bytes_here += n as u64;
                if self.baud_is_right(bytes_here) {
                    return Ok(());
                }
            }
            total_bytes += bytes_here;
            total_skipped += self.engine.stats().bytes_skipped;
        }
        let bauds = bauds_text(&cfg.bauds);
        if total_bytes == 0 {
            Err(PortError::NoData {
                port: cfg.port.clone(),
                bauds,
                after_s: started.elapsed().as_secs_f64(),
            })
        } else {
            Err(PortError::NoValidFrames {
                port: cfg.port.clone(),
                protocol: protocol_title(cfg.protocol),
                bauds,
                bytes: total_bytes,
                skipped: total_skipped,
            })
        }
    }

    /// YDLIDAR: motor on (DTR asserted; a refusal is warned about once), `A5 90` and a wait
    /// of at most [`YD_INFO_WAIT`] for the first frame (the device info of an idle unit, or
    /// packets of one that already streams), then `A5 60` (an X4 waits for it; an X2
    /// streams anyway). Returns the bytes read meanwhile.
    fn start_ydlidar(&mut self, first: bool) -> Result<u64, PortError> {
        if let Some(w) = set_dtr_tolerant(self.link.port_mut(), true)
            && first
        {
            self.warnings.push(w);
        }
        self.link.write_bytes(&ydlidar::info_command())?;
        let deadline = Instant::now() + YD_INFO_WAIT;
        let mut bytes = 0u64;
        while self.engine.stats().frames_ok == 0 && Instant::now() < deadline {
            let wait = deadline
                .saturating_duration_since(Instant::now())
                .min(MAX_READ_WAIT);
            bytes += self.read_chunk(wait)? as u64;
        }
        self.link.write_bytes(&ydlidar::start_command())?;
        Ok(bytes)
    }

    /// The detection score: enough frames, and more bytes in frames than skipped.
    fn baud_is_right(&self, bytes_here: u64) -> bool {
        let s = self.engine.stats();
        let unframed = s.bytes_skipped + self.engine.buffered() as u64;
        let framed = bytes_here.saturating_sub(unframed);
        s.frames_ok >= MIN_DETECT_FRAMES && framed > s.bytes_skipped
    }

    /// Runs the RPLIDAR start sequence until measurements stream.
    fn start_rplidar(&mut self, cfg: &SerialLidarConfig) -> Result<(), PortError> {
        let port = cfg.port.clone();
        let started = Instant::now();
        let Engine::Rplidar(driver) = &mut self.engine else {
            return Ok(());
        };
        let mut pending: Option<Action> = None;
        let mut got_bytes = false;
        let mut scans = Vec::new();
        loop {
            if started.elapsed() > cfg.detect_window * 4 {
                return Err(PortError::Start {
                    port,
                    reason: "RPLIDAR start sequence took too long".to_owned(),
                });
            }
            let action = pending.take().unwrap_or_else(|| driver.next_action());
            match action {
                Action::SetDtr { asserted } => {
                    if let Some(w) = set_dtr_tolerant(self.link.port_mut(), asserted) {
                        self.warnings.push(w);
                    }
                }
                Action::Send(bytes) => self.link.write_bytes(&bytes)?,
                Action::Sleep { micros } => {
                    std::thread::sleep(Duration::from_micros(u64::from(micros)));
                }
                Action::FlushInput => self.link.clear_input()?,
                Action::Receive {
                    timeout_ms,
                    wait_id,
                } => {
                    let deadline = Instant::now() + Duration::from_millis(u64::from(timeout_ms));
                    loop {
                        let wait = deadline
                            .saturating_duration_since(Instant::now())
                            .min(MAX_READ_WAIT);
                        let n = self.link.read_timeout(&mut self.buf, wait)?;
                        if n > 0 {
                            got_bytes = true;
                            self.bytes_received += n as u64;
                            let chunk = Chunk {
                                received_s: self.clock.now_s(),
                                len: n,
                                byte_time_s: byte_time_s(self.baud, self.clock.speed()),
                            };
                            let mut sink = Sink {
                                stamper: &mut self.stamper,
                                assembler: &mut self.assembler,
                                out: &mut scans,
                            };
                            let bytes = self.buf.get(..n).unwrap_or_default();
                            feed_rplidar(driver, bytes, chunk, &mut sink);
                        }
                        let next = driver.next_action();
                        // Still the same wait: keep its deadline (stray bytes do not restart it).
                        if !matches!(next, Action::Receive { wait_id: w, .. } if w == wait_id) {
                            pending = Some(next);
                            break;
                        }
                        if Instant::now() >= deadline {
                            driver.on_timeout();
                            break;
                        }
                    }
                }
                Action::Stream => {
                    if driver.fell_back_to_standard() {
                        self.warnings.push(format!(
                            "RPLIDAR on {port} did not answer the scan request of its best mode; using the Standard scan"
                        ));
                    }
                    break;
                }
                Action::Failed(e) => {
                    return Err(match e {
                        StartError::NoAnswer { .. } if !got_bytes => PortError::NoData {
                            port,
                            bauds: bauds_text(&[self.baud]),
                            after_s: started.elapsed().as_secs_f64(),
                        },
                        StartError::NoAnswer { .. } => PortError::NoValidFrames {
                            port,
                            protocol: protocol_title(Protocol::Rplidar),
                            bauds: bauds_text(&[self.baud]),
                            bytes: self.bytes_received,
                            skipped: driver.stats().common.bytes_skipped,
                        },
                        other => PortError::Start {
                            port,
                            reason: other.to_string(),
                        },
                    });
                }
                Action::Stopped => {
                    return Err(PortError::Start {
                        port,
                        reason: "RPLIDAR stopped during start".to_owned(),
                    });
                }
            }
        }
        let now = Instant::now();
        self.ready.extend(scans.into_iter().map(|s| (s, now)));
        Ok(())
    }

    /// Reads one chunk (waiting at most `wait`) and feeds it; returns the bytes read.
    fn read_chunk(&mut self, wait: Duration) -> Result<usize, PortError> {
        let n = self.link.read_timeout(&mut self.buf, wait)?;
        if n > 0 {
            let stamp = Instant::now();
            let chunk = Chunk {
                received_s: self.clock.now_s(),
                len: n,
                byte_time_s: byte_time_s(self.baud, self.clock.speed()),
            };
            self.bytes_received += n as u64;
            let mut scans = Vec::new();
            let bytes = self.buf.get(..n).unwrap_or_default();
            let mut sink = Sink {
                stamper: &mut self.stamper,
                assembler: &mut self.assembler,
                out: &mut scans,
            };
            if let Some(info) = self.engine.feed(bytes, chunk, &mut sink) {
                self.yd_info = Some(info);
            }
            self.ready.extend(scans.into_iter().map(|s| (s, stamp)));
            let ok = self.engine.stats().frames_ok;
            if ok > self.last_frames_ok {
                self.last_frames_ok = ok;
                self.last_frame = stamp;
            }
        }
        Ok(n)
    }

    /// Waits at most about `max_wait` for the next complete revolution; returns it with
    /// the receive time of its last chunk.
    ///
    /// # Errors
    /// [`PortError::Disconnected`] (unplugged, closed), [`PortError::Silent`] (no valid
    /// frame for the configured silence).
    pub fn read_revolution(
        &mut self,
        max_wait: Duration,
    ) -> Result<Option<(Scan, Instant)>, PortError> {
        let deadline = Instant::now() + max_wait;
        loop {
            if let Some(r) = self.ready.pop_front() {
                return Ok(Some(r));
            }
            if self.last_frame.elapsed() > self.silence {
                return Err(PortError::Silent {
                    port: self.link.name().to_owned(),
                    after_s: self.last_frame.elapsed().as_secs_f64(),
                });
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let wait = deadline.saturating_duration_since(now).min(MAX_READ_WAIT);
            self.read_chunk(wait)?;
        }
    }

    /// The counters so far.
    #[must_use]
    pub fn stats(&self) -> SerialLidarStats {
        let a = self.assembler.stats();
        SerialLidarStats {
            decoder: self.engine.stats(),
            bytes_received: self.bytes_received,
            revolutions: a.revolutions,
            partial_samples_dropped: a.partial_samples_dropped,
            timing: self.stamper.stats(),
        }
    }

    /// The baud rate in use.
    #[must_use]
    pub fn baud(&self) -> u32 {
        self.baud
    }

    /// The port path.
    #[must_use]
    pub fn port(&self) -> &str {
        self.link.name()
    }

    /// Warnings raised while opening (e.g. DTR refused by a pseudo-terminal).
    #[must_use]
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Metadata for the session's `lidar` field: model, range resolution, and in `extra`
    /// the mounting, protocol, port and baud.
    #[must_use]
    pub fn info(&self) -> LidarInfo {
        self.info.clone()
    }

    fn make_info(&self, cfg: &SerialLidarConfig) -> LidarInfo {
        let (model, resolution) = match &self.engine {
            Engine::Delta(_) => ("Delta-2".to_owned(), 0.25),
            Engine::Ld(_) => ("LDROBOT LD06/LD19".to_owned(), 1.0),
            Engine::Yd(d) => match d.sample_width() {
                ydlidar::SampleWidth::Plain => ("YDLIDAR X2/X4".to_owned(), 0.25),
                ydlidar::SampleWidth::Intensity => ("YDLIDAR T-mini".to_owned(), 1.0),
            },
            Engine::Rplidar(d) => {
                let model = d
                    .info()
                    .and_then(|i| i.series())
                    .map_or_else(|| "RPLIDAR".to_owned(), |s| format!("RPLIDAR {s}"));
                (model, 0.25)
            }
        };
        let mut info = LidarInfo {
            model: Some(model),
            range_resolution_mm: Some(resolution),
            angle_step_deg: None,
            extra: serde_json::Map::new(),
        };
        cfg.mounting.record(&mut info);
        info.extra.insert(
            "protocol".to_owned(),
            serde_json::Value::from(cfg.protocol.as_str()),
        );
        info.extra
            .insert("port".to_owned(), serde_json::Value::from(cfg.port.clone()));
        if let Some(by_id) = super::ports::stable_name(&cfg.port) {
            info.extra
                .insert("port_by_id".to_owned(), serde_json::Value::from(by_id));
        }
        info.extra
            .insert("baud".to_owned(), serde_json::Value::from(self.baud));
        // The identity the device reports (RPLIDAR GET_INFO, YDLIDAR A5 90), in the
        // vendor SDK's own notation.
        let identity = match &self.engine {
            Engine::Rplidar(d) => d.info().map(|i| (i, i.firmware_text(), i.serial_hex())),
            Engine::Yd(_) => self
                .yd_info
                .as_ref()
                .map(|i| (i, ydlidar::firmware_text(i), ydlidar::serial_text(i))),
            Engine::Delta(_) | Engine::Ld(_) => None,
        };
        if let Some((i, firmware, serial)) = identity {
            for (key, value) in [
                ("model_code", serde_json::Value::from(i.model)),
                ("firmware", serde_json::Value::from(firmware)),
                ("hardware", serde_json::Value::from(i.hardware)),
                ("serial_number", serde_json::Value::from(serial)),
            ] {
                info.extra.insert(key.to_owned(), value);
            }
        }
        if let Engine::Rplidar(d) = &self.engine {
            info.extra.insert(
                "scan_mode".to_owned(),
                serde_json::Value::from(d.scan_mode_name()),
            );
        }
        info
    }
}

/// The runtime's pull-style source: run it on the `lidar-rx` thread with
/// [`super::source::LidarHandle::spawn`]. A disconnect (or
/// [`PortError::Silent`]) ends it with the port named in the message.
impl LidarSource for SerialLidar {
    fn info(&self) -> LidarInfo {
        self.info.clone()
    }

    fn next_revolution(&mut self, max_wait: Duration) -> Result<Option<Revolution>, SourceError> {
        match self.read_revolution(max_wait) {
            Ok(Some((scan, received))) => {
                let seq = self.seq;
                self.seq += 1;
                Ok(Some(Revolution {
                    scan,
                    received,
                    seq,
                }))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(SourceError::Disconnected(e.to_string())),
        }
    }

    fn counters(&self) -> SourceCounters {
        let s = self.stats();
        SourceCounters {
            frames_ok: s.decoder.frames_ok,
            checksum_failures: s.decoder.checksum_failures,
            malformed_frames: s.decoder.malformed_frames,
            bytes_skipped: s.decoder.bytes_skipped,
            revolutions: s.revolutions,
        }
    }
}

impl Drop for SerialLidar {
    /// RPLIDAR: STOP and motor off; YDLIDAR: `A5 65` and DTR cleared. Best effort (the port
    /// may already be gone).
    fn drop(&mut self) {
        if let Engine::Yd(_) = self.engine {
            if self.link.write_bytes(&ydlidar::stop_command()).is_ok() {
                // A refusal here (pseudo-terminal) was already warned about at start.
                set_dtr_tolerant(self.link.port_mut(), false);
            }
            return;
        }
        let Engine::Rplidar(driver) = &mut self.engine else {
            return;
        };
        driver.stop();
        for _ in 0..4 {
            match driver.next_action() {
                Action::Send(bytes) => {
                    if self.link.write_bytes(&bytes).is_err() {
                        return;
                    }
                }
                Action::SetDtr { asserted } => {
                    // A refusal here (pseudo-terminal) was already warned about at start.
                    set_dtr_tolerant(self.link.port_mut(), asserted);
                }
                _ => return,
            }
        }
    }
}

/// The protocol's name in messages.
#[must_use]
pub fn protocol_title(p: Protocol) -> &'static str {
    match p {
        Protocol::Delta => "Delta-2",
        Protocol::Ld06 => "LDROBOT",
        Protocol::Rplidar => "RPLIDAR",
        Protocol::Ydlidar => "YDLIDAR",
        Protocol::Sim => "simulated",
        Protocol::Grbl => "GRBL",
    }
}
