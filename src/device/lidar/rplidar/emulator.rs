//! A sans-IO RPLIDAR: consumes request bytes, produces response bytes.
//!
//! Behaviour (what a test needs, modelled on protocols.md §3 and the ArduPilot SITL
//! RPLidar simulator):
//!
//! | request | effect |
//! |---|---|
//! | STOP | leave scanning; no answer (bytes already produced stay in the output) |
//! | RESET | leave scanning; writes the reset banner (plain text) |
//! | GET_INFO / GET_HEALTH / GET_SAMPLERATE | descriptor + payload, only while idle (ignored while scanning, counted) |
//! | SCAN / FORCE_SCAN | `A5 5A 05 00 00 40 81`, then nodes for each pushed revolution; refused (no answer) while health is Error |
//! | EXPRESS_SCAN mode 0 | `A5 5A 54 00 00 40 82`, then express capsules |
//! | EXPRESS_SCAN mode = [`dense_mode`](RplidarEmulator::with_dense_mode) | `A5 5A 54 00 00 40 85`, then dense capsules |
//! | SET_MOTOR_PWM / MOTOR_SPEED_RPM | remembered ([`motor_pwm`](RplidarEmulator::motor_pwm), [`motor_rpm`](RplidarEmulator::motor_rpm)) |
//!
//! A request with a bad checksum is ignored and counted. Revolutions are given in **our**
//! convention ([`LidarSample`]) and emitted like a device would: sorted by vendor
//! (clockwise) angle, the first node of each revolution flagged S = 1. Standard nodes
//! carry ranges to 1/4 mm (above 16383.75 mm: sent as 0, invalid) and quality =
//! intensity rounded into 0..=63. Express capsules carry 1 mm ranges and reproduce angles
//! through the offset field (exact for evenly spaced samples); dense capsules carry 1 mm
//! ranges and evenly interpolated angles. Capsules need the next capsule's start angle,
//! so up to one capsule of samples waits for the next push.

use super::super::LidarSample;
use super::FULL_TURN_Q6;
use super::decoder::{
    AnswerType, CAPSULE_LEN, CAPSULE_NEW_SCAN_BIT, CAPSULE_SYNC_1, CAPSULE_SYNC_2, DENSE_SAMPLES,
    Descriptor, DeviceInfo, EXPRESS_SAMPLES, Health, HealthStatus, SampleRate, ScanNode, SendMode,
};
use super::ours_deg_to_vendor_q6;
use super::request::{
    CMD_EXPRESS_SCAN, CMD_FLAG_HAS_PAYLOAD, CMD_FORCE_SCAN, CMD_GET_ACC_BOARD_FLAG, CMD_GET_HEALTH,
    CMD_GET_INFO, CMD_GET_SAMPLERATE, CMD_MOTOR_SPEED_RPM, CMD_RESET, CMD_SCAN, CMD_SET_MOTOR_PWM,
    CMD_STOP, REQUEST_SYNC, Request,
};

/// What the emulator is streaming.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmulatorMode {
    /// Not scanning.
    Idle,
    /// Standard 5-byte nodes.
    Standard,
    /// Express capsules.
    Express,
    /// Dense capsules.
    Dense,
}

/// The emulated device. See the module docs for its behaviour.
#[derive(Debug, Clone)]
pub struct RplidarEmulator {
    info: DeviceInfo,
    health: Health,
    sample_rate: SampleRate,
    reset_banner: Vec<u8>,
    dense_mode: Option<u8>,
    rx: Vec<u8>,
    out: Vec<u8>,
    mode: EmulatorMode,
    capsule_queue: Vec<(u16, f64)>,
    first_capsule: bool,
    pwm: Option<u16>,
    rpm: Option<u16>,
    received: Vec<Request>,
    ignored_requests: u64,
    bad_requests: u64,
}

impl Default for RplidarEmulator {
    fn default() -> Self {
        Self::new()
    }
}

impl RplidarEmulator {
    /// An A2-like device (model 0x28, firmware 1.29, hardware 7), healthy, sample times
    /// 250 µs standard / 125 µs express, banner `"RPLIDAR emulator\r\n"`.
    pub fn new() -> Self {
        let mut serial = [0u8; 16];
        for (i, b) in serial.iter_mut().enumerate() {
            *b = 0x10 + i as u8;
        }
        Self {
            info: DeviceInfo {
                model: 0x28,
                firmware_minor: 29,
                firmware_major: 1,
                hardware: 7,
                serial,
            },
            health: Health {
                status: HealthStatus::Good,
                error_code: 0,
            },
            sample_rate: SampleRate {
                standard_us: 250,
                express_us: 125,
            },
            reset_banner: b"RPLIDAR emulator\r\n".to_vec(),
            dense_mode: None,
            rx: Vec::new(),
            out: Vec::new(),
            mode: EmulatorMode::Idle,
            capsule_queue: Vec::new(),
            first_capsule: false,
            pwm: None,
            rpm: None,
            received: Vec::new(),
            ignored_requests: 0,
            bad_requests: 0,
        }
    }

    /// Device info to answer. Default: see [`new`](Self::new).
    pub fn with_info(mut self, info: DeviceInfo) -> Self {
        self.info = info;
        self
    }

    /// Health to answer. Default: good, code 0.
    pub fn with_health(mut self, health: Health) -> Self {
        self.health = health;
        self
    }

    /// Sample rate to answer.
    pub fn with_sample_rate(mut self, sample_rate: SampleRate) -> Self {
        self.sample_rate = sample_rate;
        self
    }

    /// Text written after RESET. Default: `"RPLIDAR emulator\r\n"`.
    pub fn with_reset_banner(mut self, banner: &[u8]) -> Self {
        self.reset_banner = banner.to_vec();
        self
    }

    /// EXPRESS_SCAN working mode that answers with dense capsules (0x85). Default: none.
    pub fn with_dense_mode(mut self, mode: u8) -> Self {
        self.dense_mode = Some(mode);
        self
    }

    /// Changes the health answered from now on.
    pub fn set_health(&mut self, health: Health) {
        self.health = health;
    }

    /// Current streaming mode.
    pub fn mode(&self) -> EmulatorMode {
        self.mode
    }

    /// Last SET_MOTOR_PWM duty received.
    pub fn motor_pwm(&self) -> Option<u16> {
        self.pwm
    }

    /// Last MOTOR_SPEED_RPM received.
    pub fn motor_rpm(&self) -> Option<u16> {
        self.rpm
    }

    /// Every well-formed request received, in order.
    pub fn received(&self) -> &[Request] {
        &self.received
    }

    /// Requests ignored (status requests while scanning, scans refused on error health).
    pub fn ignored_requests(&self) -> u64 {
        self.ignored_requests
    }

    /// Requests dropped for a bad checksum or an unknown command.
    pub fn bad_requests(&self) -> u64 {
        self.bad_requests
    }

    /// Consumes bytes written by the host.
    pub fn receive(&mut self, bytes: &[u8]) {
        self.rx.extend_from_slice(bytes);
        let mut pos = 0;
        loop {
            let rest = self.rx.get(pos..).unwrap_or(&[]);
            let Some(start) = rest.iter().position(|&b| b == REQUEST_SYNC) else {
                pos = self.rx.len();
                break;
            };
            pos += start;
            match parse_request(self.rx.get(pos..).unwrap_or(&[])) {
                Parsed::Incomplete => break,
                Parsed::Bad => {
                    self.bad_requests += 1;
                    pos += 1;
                }
                Parsed::Ok(req, used) => {
                    pos += used;
                    self.received.push(req);
                    self.apply(req);
                }
            }
        }
        self.rx.drain(..pos.min(self.rx.len()));
    }

    fn answer(&mut self, answer: AnswerType, mode: SendMode, payload: &[u8], length: usize) {
        let d = Descriptor {
            length: length as u32,
            mode,
            answer,
        };
        self.out.extend_from_slice(&d.encode());
        self.out.extend_from_slice(payload);
    }

    fn apply(&mut self, req: Request) {
        let idle = self.mode == EmulatorMode::Idle;
        match req {
            Request::Stop => self.mode = EmulatorMode::Idle,
            Request::Reset => {
                self.mode = EmulatorMode::Idle;
                let banner = self.reset_banner.clone();
                self.out.extend_from_slice(&banner);
            }
            Request::GetInfo if idle => {
                let p = self.info.encode();
                self.answer(AnswerType::DevInfo, SendMode::Single, &p, p.len());
            }
            Request::GetHealth if idle => {
                let p = self.health.encode();
                self.answer(AnswerType::DevHealth, SendMode::Single, &p, p.len());
            }
            Request::GetSampleRate if idle => {
                let p = self.sample_rate.encode();
                self.answer(AnswerType::SampleRate, SendMode::Single, &p, p.len());
            }
            Request::GetInfo | Request::GetHealth | Request::GetSampleRate => {
                self.ignored_requests += 1;
            }
            Request::Scan | Request::ForceScan | Request::ExpressScan { .. }
                if self.health.status == HealthStatus::Error =>
            {
                self.ignored_requests += 1;
            }
            Request::Scan | Request::ForceScan => {
                self.answer(AnswerType::Measurement, SendMode::Multi, &[], 5);
                self.mode = EmulatorMode::Standard;
            }
            Request::ExpressScan { working_mode, .. } => {
                let (answer, mode) = if working_mode == 0 {
                    (AnswerType::Capsuled, EmulatorMode::Express)
                } else if Some(working_mode) == self.dense_mode {
                    (AnswerType::DenseCapsuled, EmulatorMode::Dense)
                } else {
                    self.ignored_requests += 1;
                    return;
                };
                self.answer(answer, SendMode::Multi, &[], CAPSULE_LEN);
                self.mode = mode;
                self.capsule_queue.clear();
                self.first_capsule = true;
            }
            Request::SetMotorPwm { pwm } => self.pwm = Some(pwm),
            Request::MotorSpeedRpm { rpm } => self.rpm = Some(rpm),
            Request::GetAccBoardFlag { .. } => self.ignored_requests += 1,
        }
    }

    /// Streams one revolution (our convention) if scanning; returns whether it was taken.
    pub fn push_revolution(&mut self, samples: &[LidarSample]) -> bool {
        let mut nodes: Vec<(u16, &LidarSample)> = samples
            .iter()
            .map(|s| (ours_deg_to_vendor_q6(s.angle_deg), s))
            .collect();
        nodes.sort_by_key(|&(q6, _)| q6);
        match self.mode {
            EmulatorMode::Idle => return false,
            EmulatorMode::Standard => {
                for (i, (angle_q6, s)) in nodes.iter().enumerate() {
                    let q2 = (s.range_mm * 4.0).round();
                    let distance_q2 = if (0.0..=f64::from(u16::MAX)).contains(&q2) {
                        q2 as u16
                    } else {
                        0
                    };
                    let quality = if s.intensity.is_finite() {
                        s.intensity.round().clamp(0.0, 63.0) as u8
                    } else {
                        0
                    };
                    let node = ScanNode {
                        start: i == 0,
                        quality,
                        angle_q6: *angle_q6,
                        distance_q2,
                    };
                    self.out.extend_from_slice(&node.encode());
                }
            }
            EmulatorMode::Express | EmulatorMode::Dense => {
                self.capsule_queue
                    .extend(nodes.iter().map(|&(q6, s)| (q6, s.range_mm)));
                self.flush_capsules();
            }
        }
        true
    }

    fn flush_capsules(&mut self) {
        let per = if self.mode == EmulatorMode::Dense {
            DENSE_SAMPLES
        } else {
            EXPRESS_SAMPLES
        };
        while self.capsule_queue.len() > per {
            let group: Vec<(u16, f64)> = self.capsule_queue.drain(..per).collect();
            let next_start = self.capsule_queue.first().map_or(0, |&(q6, _)| q6);
            let capsule = self.encode_capsule(&group, next_start);
            self.out.extend_from_slice(&capsule);
            self.first_capsule = false;
        }
    }

    fn encode_capsule(&self, group: &[(u16, f64)], next_start_q6: u16) -> [u8; CAPSULE_LEN] {
        let mut c = [0u8; CAPSULE_LEN];
        let start_q6 = group.first().map_or(0, |&(q6, _)| q6);
        let mut word = start_q6;
        if self.first_capsule {
            word |= CAPSULE_NEW_SCAN_BIT;
        }
        c[2..4].copy_from_slice(&word.to_le_bytes());
        let full = i64::from(FULL_TURN_Q6);
        let span_q6 = (i64::from(next_start_q6) - i64::from(start_q6)).rem_euclid(full);
        let full_q16 = full << 10;
        let mm = |r: f64, max: f64| -> u16 {
            let v = r.round();
            if (0.0..=max).contains(&v) {
                v as u16
            } else {
                0
            }
        };
        if self.mode == EmulatorMode::Dense {
            for (i, &(_, r)) in group.iter().enumerate() {
                let at = 4 + 2 * i;
                if let Some(dst) = c.get_mut(at..at + 2) {
                    dst.copy_from_slice(&mm(r, f64::from(u16::MAX)).to_le_bytes());
                }
            }
        } else {
            let inc_q16 = (span_q6 << 10) / EXPRESS_SAMPLES as i64;
            for (k, &(q6, r)) in group.iter().enumerate() {
                let base_q16 = (i64::from(start_q6) << 10) + k as i64 * inc_q16;
                // base − angle, wrapped into (−180°, 180°], in q16 → q3 offset.
                let mut diff = (base_q16 - (i64::from(q6) << 10)).rem_euclid(full_q16);
                if diff > full_q16 / 2 {
                    diff -= full_q16;
                }
                let offset_q3 = ((diff as f64) / 8192.0).round().clamp(0.0, 63.0) as u16;
                let d = (mm(r, 16383.0) << 2) | ((offset_q3 >> 4) & 3);
                let cabin = 4 + 5 * (k / 2);
                let at = cabin + 2 * (k % 2);
                if let Some(dst) = c.get_mut(at..at + 2) {
                    dst.copy_from_slice(&d.to_le_bytes());
                }
                if let Some(o) = c.get_mut(cabin + 4) {
                    let nibble = (offset_q3 & 0x0F) as u8;
                    *o |= if k % 2 == 0 { nibble } else { nibble << 4 };
                }
            }
        }
        let checksum = c.get(2..).unwrap_or(&[]).iter().fold(0u8, |a, b| a ^ b);
        c[0] = (CAPSULE_SYNC_1 << 4) | (checksum & 0x0F);
        c[1] = (CAPSULE_SYNC_2 << 4) | (checksum >> 4);
        c
    }

    /// Moves the produced bytes to `out`.
    pub fn drain_output(&mut self, out: &mut Vec<u8>) {
        out.append(&mut self.out);
    }

    /// Takes the produced bytes.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }
}

enum Parsed {
    Ok(Request, usize),
    Bad,
    Incomplete,
}

/// Parses one request at the start of `b` (which starts with `A5`).
fn parse_request(b: &[u8]) -> Parsed {
    let Some(&cmd) = b.get(1) else {
        return Parsed::Incomplete;
    };
    if cmd & CMD_FLAG_HAS_PAYLOAD == 0 {
        let req = match cmd {
            CMD_STOP => Request::Stop,
            CMD_RESET => Request::Reset,
            CMD_SCAN => Request::Scan,
            CMD_FORCE_SCAN => Request::ForceScan,
            CMD_GET_INFO => Request::GetInfo,
            CMD_GET_HEALTH => Request::GetHealth,
            CMD_GET_SAMPLERATE => Request::GetSampleRate,
            _ => return Parsed::Bad,
        };
        return Parsed::Ok(req, 2);
    }
    let Some(&size) = b.get(2) else {
        return Parsed::Incomplete;
    };
    let total = 3 + usize::from(size) + 1;
    let Some(frame) = b.get(..total) else {
        return Parsed::Incomplete;
    };
    let (body, checksum) = frame.split_at(total - 1);
    if body.iter().fold(0u8, |a, x| a ^ x) != checksum.first().copied().unwrap_or(0) {
        return Parsed::Bad;
    }
    let payload = body.get(3..).unwrap_or(&[]);
    let u16_at = |i: usize| -> Option<u16> {
        Some(u16::from_le_bytes(payload.get(i..i + 2)?.try_into().ok()?))
    };
    let req = match cmd {
        CMD_EXPRESS_SCAN => match (payload.first(), u16_at(1), u16_at(3)) {
            (Some(&working_mode), Some(flags), Some(param)) => Request::ExpressScan {
                working_mode,
                flags,
                param,
            },
            _ => return Parsed::Bad,
        },
        CMD_SET_MOTOR_PWM => match u16_at(0) {
            Some(pwm) => Request::SetMotorPwm { pwm },
            None => return Parsed::Bad,
        },
        CMD_MOTOR_SPEED_RPM => match u16_at(0) {
            Some(rpm) => Request::MotorSpeedRpm { rpm },
            None => return Parsed::Bad,
        },
        CMD_GET_ACC_BOARD_FLAG => match payload.get(..4).and_then(|p| p.try_into().ok()) {
            Some(f) => Request::GetAccBoardFlag {
                flags: u32::from_le_bytes(f),
            },
            None => return Parsed::Bad,
        },
        _ => return Parsed::Bad,
    };
    Parsed::Ok(req, total)
}
