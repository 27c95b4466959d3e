//! The RPLIDAR start/stop sequence as a sans-IO state machine.
//!
//! The port loop stays thin: it asks [`RplidarDriver::next_action`] what to do, does it,
//! and feeds what it read back with [`RplidarDriver::on_bytes`] (or reports a timeout with
//! [`RplidarDriver::on_timeout`]).
//!
//! ```text
//! start:  STOP → sleep → flush input → GET_HEALTH (error status: fail) → GET_INFO
//!         → motor on (DTR deasserted on A1 / SET_MOTOR_PWM / MOTOR_SPEED_RPM)
//!         → SCAN | FORCE_SCAN | EXPRESS_SCAN → descriptor → stream
//! stop:   STOP → motor off (DTR asserted on A1 / PWM 0) → stopped
//! ```
//!
//! Each request that expects an answer is tried [`ANSWER_ATTEMPTS`] times, each with
//! [`DEFAULT_ANSWER_TIMEOUT_MS`] to answer, before the sequence fails with a clear error.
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
    AnswerType, DeviceInfo, Event, Health, HealthStatus, Measurement, RplidarDecoder, RplidarStats,
    SampleRate,
};
use super::request::Request;

/// Wait after STOP before flushing, µs. The protocol asks ≥ 1 ms; this also lets bytes
/// already in flight at 115200–1000000 baud arrive so the flush removes them.
pub const STOP_DRAIN_US: u32 = 20_000;
/// Time allowed for each answer, ms.
pub const DEFAULT_ANSWER_TIMEOUT_MS: u32 = 500;
/// Tries per request that expects an answer.
pub const ANSWER_ATTEMPTS: u32 = 3;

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
    fn request(self) -> Request {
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

/// How the motor is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotorControl {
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
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Await {
    Health,
    Info,
    Scan,
}

impl Await {
    fn name(self) -> &'static str {
        match self {
            Self::Health => "GET_HEALTH",
            Self::Info => "GET_INFO",
            Self::Scan => "the scan request",
        }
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
    mode: ScanMode,
    motor: MotorControl,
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
    /// A driver that will start `mode` with `motor` control.
    pub fn new(mode: ScanMode, motor: MotorControl) -> Self {
        Self {
            mode,
            motor,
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
                    let req = match what {
                        Await::Health => Request::GetHealth,
                        Await::Info => Request::GetInfo,
                        Await::Scan => self.mode.request(),
                    };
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
                        MotorControl::None => {}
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
                        MotorControl::None => {}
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

    /// The answer did not arrive in time: retry or fail.
    pub fn on_timeout(&mut self) {
        if let Phase::Wait { what, attempt, .. } = self.phase {
            self.phase = if attempt < ANSWER_ATTEMPTS {
                Phase::Ask {
                    what,
                    attempt: attempt + 1,
                }
            } else {
                Phase::Failed(StartError::NoAnswer {
                    request: what.name(),
                    attempts: attempt,
                })
            };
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
                self.phase = Phase::MotorOn;
            }
            (Await::Scan, Event::Descriptor(d)) if d.answer.is_stream() => {
                self.phase = match d.answer {
                    AnswerType::Measurement | AnswerType::Capsuled | AnswerType::DenseCapsuled => {
                        self.stream = Some(d.answer);
                        Phase::Streaming
                    }
                    other => Phase::Failed(StartError::UnsupportedStream { code: other.code() }),
                };
            }
            (_, Event::SampleRate(s)) => self.sample_rate = Some(s),
            // Anything else (stale answers, descriptors) is not what we wait for.
            _ => {}
        }
    }
}
