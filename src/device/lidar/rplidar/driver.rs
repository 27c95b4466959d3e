//! The RPLIDAR start/stop sequence as a sans-IO state machine.
//!
//! The port loop stays thin: it asks [`RplidarDriver::next_action`] what to do, does it,
//! and feeds what it read back with [`RplidarDriver::on_bytes`] (or reports a timeout with
//! [`RplidarDriver::on_timeout`]).
//!
//! ```text
//! start:  STOP → sleep → flush input → GET_HEALTH (error status: fail) → GET_INFO
//!         → [motor Auto, series 2–5: GET_ACC_BOARD_FLAG]
//!         → [mode Best or Named, firmware ≥ 1.24: GET_LIDAR_CONF mode count, then per
//!            mode its answer type, name and µs per sample, then the typical mode]
//!         → choose the mode
//!         → motor on (DTR deasserted on A1 / SET_MOTOR_PWM / MOTOR_SPEED_RPM)
//!         → SCAN | FORCE_SCAN | EXPRESS_SCAN(mode id) → descriptor → stream
//! stop:   STOP → motor off (DTR asserted on A1 / PWM 0) → stopped
//! ```
//!
//! Each request that expects an answer is tried [`ANSWER_ATTEMPTS`] times, each with
//! [`DEFAULT_ANSWER_TIMEOUT_MS`] to answer. Health, info and the scan request then fail
//! with a clear error; the optional queries (accessory board, configuration) fall back
//! instead (DTR motor; no mode table).
//!
//! # Choosing the scan mode ([`ModeChoice`])
//!
//! The SL-SDK (`sl_lidar_driver.cpp` `startScan` with `useTypicalScan`) starts the mode the
//! device calls typical (GET_LIDAR_CONF `SCAN_MODE_TYPICAL`), reading the mode table only
//! on firmware ≥ 1.24 (`checkSupportConfigCommands`); older firmware has no table, and the
//! SDK then uses legacy express (working mode 0, answer 0x82). [`ModeChoice::Best`] does
//! the same, and also keeps to what this crate decodes: the typical mode when its answer
//! type is decoded, otherwise the decoded mode with the fewest µs per sample, otherwise
//! Standard. When the chosen mode's scan request gets no answer at all, Best falls back to
//! Standard (an old A1 may know no express scan). [`ModeChoice::Named`] starts the mode with
//! that name or id and fails, listing the device's modes, when there is none.
//!
//! Modes whose answer type is 0x81 start with SCAN (`A5 20`), the others with EXPRESS_SCAN
//! carrying the mode id as working mode (the SDK's `startScanExpress`).
//!
//! A port loop, in outline (I/O and clocks live there, not here):
//!
//! ```text
//! loop {
//!     match driver.next_action() {
//!         Action::SetDtr { asserted } => port.write_data_terminal_ready(asserted) /* warn on error */,
//!         Action::Send(bytes) => port.write_all(&bytes)?,
//!         Action::Sleep { micros } => sleep(micros),
//!         Action::FlushInput => port.clear(Input)?,
//!         Action::Receive { timeout_ms, wait_id } => {
//!             let deadline = deadline_for(wait_id, timeout_ms); // kept across calls
//!             match read_until(deadline) {
//!                 Some(chunk) => driver.on_bytes(&chunk, &mut samples),
//!                 None => driver.on_timeout(),
//!             }
//!         }
//!         // No timeout here: the loop reports "no data for N s" as a disconnect itself.
//!         Action::Stream => { let chunk = read(..)?; driver.on_bytes(&chunk, &mut samples) }
//!         Action::Failed(e) => return Err(e),
//!         Action::Stopped => break,
//!     }
//! }
//! ```

use super::decoder::{
    AnswerType, DeviceInfo, Event, Health, HealthStatus, LidarConf, Measurement, RplidarDecoder,
    RplidarStats, SampleRate,
};
use super::request::{
    ACC_BOARD_FLAG_MOTOR_CTRL, CONF_SCAN_MODE_ANS_TYPE, CONF_SCAN_MODE_COUNT, CONF_SCAN_MODE_NAME,
    CONF_SCAN_MODE_TYPICAL, CONF_SCAN_MODE_US_PER_SAMPLE, DEFAULT_MOTOR_PWM, Request,
};

/// Wait after STOP before flushing, µs. The protocol asks ≥ 1 ms; this also lets bytes
/// already in flight at 115200–1000000 baud arrive so the flush removes them.
pub const STOP_DRAIN_US: u32 = 20_000;
/// Time allowed for each answer, ms.
pub const DEFAULT_ANSWER_TIMEOUT_MS: u32 = 500;
/// Tries per request that expects an answer.
pub const ANSWER_ATTEMPTS: u32 = 3;
/// Motor speed asked of rpm-controlled models by [`MotorControl::Auto`] (the SL-SDK's
/// fallback when the device reports no desired speed).
pub const DEFAULT_MOTOR_RPM: u16 = 600;
/// First firmware with GET_LIDAR_CONF, as `major << 8 | minor` (1.24; SL-SDK
/// `checkSupportConfigCommands`).
pub const LIDAR_CONF_MIN_FIRMWARE: u16 = (1 << 8) | 24;
/// Most modes read from a device's table (real devices have up to about 10).
pub const MAX_SCAN_MODES: u16 = 32;

/// Which measurement stream to start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScanMode {
    /// SCAN (`A5 20`): standard 5-byte nodes.
    Standard,
    /// FORCE_SCAN (`A5 21`): standard nodes without the speed check.
    ForceStandard,
    /// EXPRESS_SCAN with a working mode (0 = legacy express capsules; a device's dense mode
    /// id gives dense capsules).
    Express {
        /// Working mode id.
        working_mode: u8,
    },
}

impl ScanMode {
    /// The request that starts this mode.
    pub fn request(self) -> Request {
        match self {
            Self::Standard => Request::Scan,
            Self::ForceStandard => Request::ForceScan,
            Self::Express { working_mode } => Request::ExpressScan {
                working_mode,
                flags: 0,
                param: 0,
            },
        }
    }
}

/// Which scan mode to start (module docs, "Choosing the scan mode").
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModeChoice {
    /// This mode, without reading the device's mode table.
    Fixed(ScanMode),
    /// The device's best mode.
    Best,
    /// The device's mode with this name (case-insensitive) or id (a number).
    Named(String),
}

impl From<ScanMode> for ModeChoice {
    fn from(mode: ScanMode) -> Self {
        Self::Fixed(mode)
    }
}

/// One entry of the device's mode table (GET_LIDAR_CONF).
#[derive(Debug, Clone, PartialEq)]
pub struct ScanModeInfo {
    /// Mode id (its index in the table).
    pub id: u16,
    /// The device's name for it, e.g. `"Boost"`.
    pub name: String,
    /// Answer type code of its stream (0x81 standard, 0x82 express, 0x83 HQ, 0x84 ultra,
    /// 0x85 dense, 0x86 ultra-dense).
    pub answer_code: u8,
    /// Time per sample, µs (the wire's q8 value / 256).
    pub us_per_sample: f64,
}

impl ScanModeInfo {
    /// Whether this crate decodes the mode's stream.
    pub fn is_decoded(&self) -> bool {
        AnswerType::from_code(self.answer_code).is_some_and(|a| a.is_decoded_stream())
    }

    /// The scan mode that starts it.
    pub fn scan_mode(&self) -> ScanMode {
        if self.answer_code == AnswerType::Measurement.code() {
            ScanMode::Standard
        } else {
            ScanMode::Express {
                working_mode: self.id.min(u16::from(u8::MAX)) as u8,
            }
        }
    }
}

/// How the motor is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotorControl {
    /// Decided from the device (module docs of [`super`], "Motor").
    Auto,
    /// Not driven by us (always spinning, or controlled elsewhere).
    None,
    /// A1 on the standard USB adapter: DTR asserted = stopped, deasserted = running.
    Dtr,
    /// A2/A3 accessory board: SET_MOTOR_PWM with this duty (0 on stop).
    Pwm(u16),
    /// S1/C1: MOTOR_SPEED_RPM with this speed (0 on stop).
    Rpm(u16),
}

/// What the port loop should do next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Set the DTR line (tolerate failure with a warning: pseudo-terminals refuse it).
    SetDtr {
        /// true = asserted.
        asserted: bool,
    },
    /// Write these bytes.
    Send(Vec<u8>),
    /// Wait this long.
    Sleep {
        /// Microseconds.
        micros: u32,
    },
    /// Discard everything in the port's input buffer.
    FlushInput,
    /// Read; feed bytes to [`RplidarDriver::on_bytes`]. The timeout runs from the first
    /// `Receive` with this `wait_id` (bytes that are not the answer do not restart it);
    /// when it expires, call [`RplidarDriver::on_timeout`].
    Receive {
        /// Milliseconds to wait for the answer.
        timeout_ms: u32,
        /// Changes with every request sent, so the loop knows when to restart its clock.
        wait_id: u32,
    },
    /// Scanning: read continuously and feed [`RplidarDriver::on_bytes`].
    Stream,
    /// The start sequence failed; report this and give up.
    Failed(StartError),
    /// Stopped after [`RplidarDriver::stop`].
    Stopped,
}

/// Why the start sequence failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StartError {
    /// The device reports an error status (protection stop).
    #[error(
        "RPLIDAR reports health ERROR (error code 0x{error_code:04X}); it refuses to scan until reset or power-cycled"
    )]
    HealthError {
        /// Device error code.
        error_code: u16,
    },
    /// No answer after every attempt.
    #[error(
        "RPLIDAR did not answer {request} after {attempts} attempts (wrong port or baud rate, or the device is off?)"
    )]
    NoAnswer {
        /// Request name.
        request: &'static str,
        /// Attempts made.
        attempts: u32,
    },
    /// The scan answer is a stream type this decoder cannot decode.
    #[error("RPLIDAR answered the scan request with unsupported stream type 0x{code:02X}")]
    UnsupportedStream {
        /// Answer type code.
        code: u8,
    },
    /// The scan mode asked for is not one the device offers (or not one decoded here).
    #[error("RPLIDAR has no usable scan mode `{asked}` (it offers: {offered})")]
    UnknownMode {
        /// The name or id asked for.
        asked: String,
        /// The device's modes, `id name (0xTYPE)` comma-separated.
        offered: String,
    },
}

/// Per-mode entries read from the table, in the order asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ModeEntry {
    AnswerType,
    Name,
    UsPerSample,
}

impl ModeEntry {
    fn conf_type(self) -> u32 {
        match self {
            Self::AnswerType => CONF_SCAN_MODE_ANS_TYPE,
            Self::Name => CONF_SCAN_MODE_NAME,
            Self::UsPerSample => CONF_SCAN_MODE_US_PER_SAMPLE,
        }
    }

    fn next(self) -> Option<Self> {
        match self {
            Self::AnswerType => Some(Self::Name),
            Self::Name => Some(Self::UsPerSample),
            Self::UsPerSample => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Await {
    Health,
    Info,
    AccBoard,
    ModeCount,
    Mode { id: u16, entry: ModeEntry },
    Typical,
    Scan,
}

impl Await {
    fn name(self) -> &'static str {
        match self {
            Self::Health => "GET_HEALTH",
            Self::Info => "GET_INFO",
            Self::AccBoard => "GET_ACC_BOARD_FLAG",
            Self::ModeCount | Self::Mode { .. } | Self::Typical => "GET_LIDAR_CONF",
            Self::Scan => "the scan request",
        }
    }

    /// Whether the start can go on without this answer.
    fn optional(self) -> bool {
        matches!(
            self,
            Self::AccBoard | Self::ModeCount | Self::Mode { .. } | Self::Typical
        )
    }

    fn request(self) -> Option<Request> {
        let conf = |conf_type, mode| Request::GetLidarConf { conf_type, mode };
        Some(match self {
            Self::Health => Request::GetHealth,
            Self::Info => Request::GetInfo,
            Self::AccBoard => Request::GetAccBoardFlag { flags: 0 },
            Self::ModeCount => conf(CONF_SCAN_MODE_COUNT, None),
            Self::Mode { id, entry } => conf(entry.conf_type(), Some(id)),
            Self::Typical => conf(CONF_SCAN_MODE_TYPICAL, None),
            Self::Scan => return None,
        })
    }
}

/// The driver's state.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Phase {
    SendStop,
    Drain,
    Flush,
    Ask {
        what: Await,
        attempt: u32,
    },
    Wait {
        what: Await,
        attempt: u32,
        wait_id: u32,
    },
    MotorOn,
    Streaming,
    Failed(StartError),
    StopSend,
    StopMotor,
    Stopped,
}

/// Start sequence, streaming and stop for one RPLIDAR (sans-IO).
#[derive(Debug, Clone)]
pub struct RplidarDriver {
    choice: ModeChoice,
    mode: ScanMode,
    motor: MotorControl,
    modes: Vec<ScanModeInfo>,
    mode_count: u16,
    typical: Option<u16>,
    fell_back: bool,
    timeout_ms: u32,
    phase: Phase,
    decoder: RplidarDecoder,
    info: Option<DeviceInfo>,
    health: Option<Health>,
    sample_rate: Option<SampleRate>,
    stream: Option<AnswerType>,
    requests_sent: u32,
}

impl RplidarDriver {
    /// A driver that will start `mode` (a [`ScanMode`] or a [`ModeChoice`]) with `motor`
    /// control.
    pub fn new(mode: impl Into<ModeChoice>, motor: MotorControl) -> Self {
        let choice = mode.into();
        Self {
            mode: match &choice {
                ModeChoice::Fixed(m) => *m,
                _ => ScanMode::Standard,
            },
            choice,
            motor,
            modes: Vec::new(),
            mode_count: 0,
            typical: None,
            fell_back: false,
            timeout_ms: DEFAULT_ANSWER_TIMEOUT_MS,
            phase: Phase::SendStop,
            decoder: RplidarDecoder::new(),
            info: None,
            health: None,
            sample_rate: None,
            stream: None,
            requests_sent: 0,
        }
    }

    /// Time allowed for each answer. Default: [`DEFAULT_ANSWER_TIMEOUT_MS`].
    pub fn with_answer_timeout_ms(mut self, ms: u32) -> Self {
        self.timeout_ms = ms;
        self
    }

    /// Device info, once received.
    pub fn info(&self) -> Option<&DeviceInfo> {
        self.info.as_ref()
    }

    /// Health, once received (a warning status is kept here; the start goes on).
    pub fn health(&self) -> Option<&Health> {
        self.health.as_ref()
    }

    /// Sample rate, if one was received.
    pub fn sample_rate(&self) -> Option<&SampleRate> {
        self.sample_rate.as_ref()
    }

    /// The stream type being decoded, once the scan descriptor arrived.
    pub fn stream(&self) -> Option<AnswerType> {
        self.stream
    }

    /// The device's mode table, as far as it was read (empty without GET_LIDAR_CONF).
    pub fn scan_modes(&self) -> &[ScanModeInfo] {
        &self.modes
    }

    /// The device's typical mode id, if it told.
    pub fn typical_mode(&self) -> Option<u16> {
        self.typical
    }

    /// The scan mode started (final once streaming).
    pub fn scan_mode(&self) -> ScanMode {
        self.mode
    }

    /// The started mode's name: the device's, or `Standard` / `Express` / `Force` for modes
    /// outside a table.
    pub fn scan_mode_name(&self) -> String {
        if let ScanMode::Express { working_mode } = self.mode
            && let Some(m) = self.modes.iter().find(|m| m.id == u16::from(working_mode))
        {
            return m.name.clone();
        }
        match self.mode {
            ScanMode::Standard => self
                .modes
                .iter()
                .find(|m| m.answer_code == AnswerType::Measurement.code())
                .map_or_else(|| "Standard".to_owned(), |m| m.name.clone()),
            ScanMode::ForceStandard => "Force".to_owned(),
            ScanMode::Express { working_mode } => format!("Express (working mode {working_mode})"),
        }
    }

    /// Whether [`ModeChoice::Best`] fell back to Standard because the chosen mode's scan
    /// request went unanswered.
    pub fn fell_back_to_standard(&self) -> bool {
        self.fell_back
    }

    /// The motor control in use (after [`MotorControl::Auto`] was resolved).
    pub fn motor(&self) -> MotorControl {
        self.motor
    }

    /// Whether measurements are flowing.
    pub fn is_streaming(&self) -> bool {
        self.phase == Phase::Streaming
    }

    /// Decoder counters.
    pub fn stats(&self) -> RplidarStats {
        self.decoder.stats()
    }

    /// Begins the stop sequence (from any state).
    pub fn stop(&mut self) {
        self.phase = Phase::StopSend;
    }

    /// What to do next. Idempotent while waiting (`Receive`, `Stream`, `Failed`, `Stopped`).
    pub fn next_action(&mut self) -> Action {
        loop {
            match self.phase.clone() {
                Phase::SendStop => {
                    self.phase = Phase::Drain;
                    return Action::Send(Request::Stop.to_bytes());
                }
                Phase::Drain => {
                    self.phase = Phase::Flush;
                    return Action::Sleep {
                        micros: STOP_DRAIN_US,
                    };
                }
                Phase::Flush => {
                    self.decoder.reset();
                    self.phase = Phase::Ask {
                        what: Await::Health,
                        attempt: 1,
                    };
                    return Action::FlushInput;
                }
                Phase::Ask { what, attempt } => {
                    let req = what.request().unwrap_or_else(|| self.mode.request());
                    self.decoder.reset();
                    self.requests_sent = self.requests_sent.wrapping_add(1);
                    self.phase = Phase::Wait {
                        what,
                        attempt,
                        wait_id: self.requests_sent,
                    };
                    return Action::Send(req.to_bytes());
                }
                Phase::Wait { wait_id, .. } => {
                    return Action::Receive {
                        timeout_ms: self.timeout_ms,
                        wait_id,
                    };
                }
                Phase::MotorOn => {
                    self.phase = Phase::Ask {
                        what: Await::Scan,
                        attempt: 1,
                    };
                    match self.motor {
                        MotorControl::None | MotorControl::Auto => {}
                        MotorControl::Dtr => return Action::SetDtr { asserted: false },
                        MotorControl::Pwm(pwm) => {
                            return Action::Send(Request::SetMotorPwm { pwm }.to_bytes());
                        }
                        MotorControl::Rpm(rpm) => {
                            return Action::Send(Request::MotorSpeedRpm { rpm }.to_bytes());
                        }
                    }
                }
                Phase::Streaming => return Action::Stream,
                Phase::Failed(e) => return Action::Failed(e),
                Phase::StopSend => {
                    self.phase = Phase::StopMotor;
                    return Action::Send(Request::Stop.to_bytes());
                }
                Phase::StopMotor => {
                    self.phase = Phase::Stopped;
                    match self.motor {
                        MotorControl::None | MotorControl::Auto => {}
                        MotorControl::Dtr => return Action::SetDtr { asserted: true },
                        MotorControl::Pwm(_) => {
                            return Action::Send(Request::SetMotorPwm { pwm: 0 }.to_bytes());
                        }
                        MotorControl::Rpm(_) => {
                            return Action::Send(Request::MotorSpeedRpm { rpm: 0 }.to_bytes());
                        }
                    }
                }
                Phase::Stopped => return Action::Stopped,
            }
        }
    }

    /// The answer did not arrive in time: retry, fall back or fail.
    pub fn on_timeout(&mut self) {
        let Phase::Wait { what, attempt, .. } = self.phase else {
            return;
        };
        self.phase = if attempt < ANSWER_ATTEMPTS {
            Phase::Ask {
                what,
                attempt: attempt + 1,
            }
        } else if what.optional() {
            match what {
                Await::AccBoard => {
                    self.motor = MotorControl::Dtr;
                    self.probe_modes()
                }
                // No (complete) mode table: choose as for old firmware.
                Await::ModeCount | Await::Mode { .. } => {
                    self.modes.clear();
                    self.choose_mode()
                }
                _ => self.choose_mode(),
            }
        } else if what == Await::Scan
            && self.choice == ModeChoice::Best
            && self.mode != ScanMode::Standard
        {
            self.fell_back = true;
            self.mode = ScanMode::Standard;
            Phase::Ask {
                what: Await::Scan,
                attempt: 1,
            }
        } else {
            Phase::Failed(StartError::NoAnswer {
                request: what.name(),
                attempts: attempt,
            })
        };
    }

    /// After GET_INFO: resolve [`MotorControl::Auto`] (maybe asking the accessory board).
    fn probe_motor(&mut self) -> Phase {
        if self.motor == MotorControl::Auto {
            let series = self.info.map_or(0, |i| i.model >> 4);
            match series {
                6.. => self.motor = MotorControl::Rpm(DEFAULT_MOTOR_RPM),
                2..=5 => {
                    return Phase::Ask {
                        what: Await::AccBoard,
                        attempt: 1,
                    };
                }
                _ => self.motor = MotorControl::Dtr,
            }
        }
        self.probe_modes()
    }

    /// After the motor is known: read the mode table when the choice needs it.
    fn probe_modes(&mut self) -> Phase {
        if let ModeChoice::Fixed(m) = self.choice {
            self.mode = m;
            return Phase::MotorOn;
        }
        let firmware = self.info.map_or(0, |i| {
            (u16::from(i.firmware_major) << 8) | u16::from(i.firmware_minor)
        });
        if firmware >= LIDAR_CONF_MIN_FIRMWARE {
            Phase::Ask {
                what: Await::ModeCount,
                attempt: 1,
            }
        } else {
            self.choose_mode()
        }
    }

    /// The next mode-table query after `id`'s `entry`, or the typical mode at the end.
    fn next_mode_query(&self, id: u16, entry: ModeEntry) -> Phase {
        let what = match entry.next() {
            Some(entry) => Await::Mode { id, entry },
            None if id + 1 < self.mode_count => Await::Mode {
                id: id + 1,
                entry: ModeEntry::AnswerType,
            },
            None => Await::Typical,
        };
        Phase::Ask { what, attempt: 1 }
    }

    /// Picks the mode (module docs) and goes on to the motor, or fails.
    fn choose_mode(&mut self) -> Phase {
        match pick_mode(&self.choice, &self.modes, self.typical) {
            Ok(mode) => {
                self.mode = mode;
                Phase::MotorOn
            }
            Err(e) => Phase::Failed(e),
        }
    }

    /// Stores one mode-table answer.
    fn on_mode_entry(&mut self, id: u16, entry: ModeEntry, conf: &LidarConf) {
        if self.modes.last().is_none_or(|m| m.id != id) {
            self.modes.push(ScanModeInfo {
                id,
                name: String::new(),
                answer_code: 0,
                us_per_sample: 0.0,
            });
        }
        let Some(m) = self.modes.last_mut() else {
            return;
        };
        match entry {
            ModeEntry::AnswerType => m.answer_code = conf.value().first().copied().unwrap_or(0),
            ModeEntry::Name => m.name = conf.as_text(),
            ModeEntry::UsPerSample => {
                m.us_per_sample = conf.as_u32().map_or(0.0, |q8| f64::from(q8) / 256.0);
            }
        }
    }

    /// Feeds received bytes; while streaming, appends measurements to `out`.
    pub fn on_bytes(&mut self, bytes: &[u8], out: &mut Vec<Measurement>) {
        self.decoder.push_bytes(bytes);
        while let Some(result) = self.decoder.next_event() {
            // Decode errors are counted in the decoder's stats; nothing else to do here.
            let Ok(event) = result else { continue };
            self.on_event(event, out);
        }
    }

    fn on_event(&mut self, event: Event, out: &mut Vec<Measurement>) {
        let Phase::Wait { what, .. } = self.phase else {
            if self.phase == Phase::Streaming
                && let Event::Measurement(m) = event
            {
                out.push(m);
            }
            return;
        };
        match (what, event) {
            (Await::Health, Event::Health(h)) => {
                self.health = Some(h);
                self.phase = if h.status == HealthStatus::Error {
                    Phase::Failed(StartError::HealthError {
                        error_code: h.error_code,
                    })
                } else {
                    Phase::Ask {
                        what: Await::Info,
                        attempt: 1,
                    }
                };
            }
            (Await::Info, Event::Info(i)) => {
                self.info = Some(i);
                self.phase = self.probe_motor();
            }
            (Await::AccBoard, Event::AccBoardFlag(flags)) => {
                self.motor = if flags & ACC_BOARD_FLAG_MOTOR_CTRL != 0 {
                    MotorControl::Pwm(DEFAULT_MOTOR_PWM)
                } else {
                    MotorControl::Dtr
                };
                self.phase = self.probe_modes();
            }
            (Await::ModeCount, Event::LidarConf(c)) if c.conf_type == CONF_SCAN_MODE_COUNT => {
                self.mode_count = c.as_u16().unwrap_or(0).min(MAX_SCAN_MODES);
                self.modes.clear();
                self.phase = if self.mode_count == 0 {
                    self.choose_mode()
                } else {
                    Phase::Ask {
                        what: Await::Mode {
                            id: 0,
                            entry: ModeEntry::AnswerType,
                        },
                        attempt: 1,
                    }
                };
            }
            (Await::Mode { id, entry }, Event::LidarConf(c))
                if c.conf_type == entry.conf_type() =>
            {
                self.on_mode_entry(id, entry, &c);
                self.phase = self.next_mode_query(id, entry);
            }
            (Await::Typical, Event::LidarConf(c)) if c.conf_type == CONF_SCAN_MODE_TYPICAL => {
                self.typical = c.as_u16();
                self.phase = self.choose_mode();
            }
            (Await::Scan, Event::Descriptor(d)) if d.answer.is_stream() => {
                self.phase = if d.answer.is_decoded_stream() {
                    self.stream = Some(d.answer);
                    Phase::Streaming
                } else {
                    Phase::Failed(StartError::UnsupportedStream {
                        code: d.answer.code(),
                    })
                };
            }
            (_, Event::SampleRate(s)) => self.sample_rate = Some(s),
            // Anything else (stale answers, descriptors) is not what we wait for.
            _ => {}
        }
    }
}

/// The mode to start for `choice`, given the device's table (empty: none, or old firmware)
/// and its typical mode (module docs, "Choosing the scan mode").
///
/// # Errors
/// [`StartError::UnknownMode`] when a named mode is not in the table (or not decoded).
pub fn pick_mode(
    choice: &ModeChoice,
    modes: &[ScanModeInfo],
    typical: Option<u16>,
) -> Result<ScanMode, StartError> {
    let legacy_express = ScanMode::Express { working_mode: 0 };
    match choice {
        ModeChoice::Fixed(m) => Ok(*m),
        ModeChoice::Best if modes.is_empty() => Ok(legacy_express),
        ModeChoice::Best => {
            let typical = typical
                .and_then(|t| modes.iter().find(|m| m.id == t))
                .filter(|m| m.is_decoded());
            let fastest = modes
                .iter()
                .filter(|m| m.is_decoded() && m.us_per_sample > 0.0)
                .min_by(|a, b| a.us_per_sample.total_cmp(&b.us_per_sample));
            Ok(typical
                .or(fastest)
                .map_or(ScanMode::Standard, ScanModeInfo::scan_mode))
        }
        ModeChoice::Named(asked) => {
            let wanted = asked.trim();
            let by_id = wanted.parse::<u16>().ok();
            let found = modes
                .iter()
                .find(|m| Some(m.id) == by_id || m.name.eq_ignore_ascii_case(wanted));
            match found {
                Some(m) if m.is_decoded() => Ok(m.scan_mode()),
                None if modes.is_empty() && wanted.eq_ignore_ascii_case("standard") => {
                    Ok(ScanMode::Standard)
                }
                None if modes.is_empty() && wanted.eq_ignore_ascii_case("express") => {
                    Ok(legacy_express)
                }
                _ => Err(StartError::UnknownMode {
                    asked: wanted.to_owned(),
                    offered: offered_modes(modes),
                }),
            }
        }
    }
}

/// `0 Standard (0x81), 1 Express (0x82)` for messages; the legacy pair without a table.
fn offered_modes(modes: &[ScanModeInfo]) -> String {
    if modes.is_empty() {
        return "Standard, Express (no mode table: firmware before 1.24)".to_owned();
    }
    modes
        .iter()
        .map(|m| {
            let note = if m.is_decoded() { "" } else { ", not decoded" };
            format!("{} {} (0x{:02X}{note})", m.id, m.name, m.answer_code)
        })
        .collect::<Vec<_>>()
        .join(", ")
}
