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
//! | EXPRESS_SCAN mode m ≥ 1 of the [scan-mode table](RplidarEmulator::with_scan_modes) | that mode's stream: express (0x82), dense (0x85), ultra (0x84, `A5 5A 84 00 00 40 84`) or HQ (0x83) |
//! | GET_LIDAR_CONF | the table's entries (count, µs per sample, max distance, answer type, name, typical), only while idle and when the table is on (firmware ≥ 1.24); unknown entries and modes get no answer |
//! | GET_ACC_BOARD_FLAG | `A5 5A 04 00 00 00 FF` + u32 flags ([`with_acc_board_flags`](RplidarEmulator::with_acc_board_flags); default 0, no PWM board) |
//! | SET_MOTOR_PWM / MOTOR_SPEED_RPM | remembered ([`motor_pwm`](RplidarEmulator::motor_pwm), [`motor_rpm`](RplidarEmulator::motor_rpm)) |
//!
//! A request with a bad checksum is ignored and counted. Revolutions are given in **our**
//! convention ([`LidarSample`]) and emitted like a device would: sorted by vendor
//! (clockwise) angle, the first node of each revolution flagged S = 1. Standard nodes
//! carry ranges to 1/4 mm (above 16383.75 mm: sent as 0, invalid) and quality =
//! intensity rounded into 0..=63. Express capsules carry 1 mm ranges and reproduce angles
//! through the offset field (exact for evenly spaced samples); dense capsules carry 1 mm
//! ranges and evenly interpolated angles. Ultra capsules carry ranges to the variable bit
//! scale's step (1 mm below 512 mm, 2 mm to 2048 mm, 4 mm to 4096 mm, then 8 and 16 mm),
//! with each sample's base angle set to its angle plus the SDK's distance-dependent offset
//! at the capsule's first sample (exact when a capsule's ranges are equal). HQ capsules
//! carry ranges to 1/4 mm and angles to 90°/16384. Capsules need the next capsule's start
//! angle (HQ: a full capsule of 96 samples), so up to one capsule of samples waits for the
//! next push.

use super::super::LidarSample;
use super::FULL_TURN_Q6;
use super::decoder::{
    AnswerType, CAPSULE_LEN, CAPSULE_NEW_SCAN_BIT, CAPSULE_SYNC_1, CAPSULE_SYNC_2, DENSE_SAMPLES,
    Descriptor, DeviceInfo, EXPRESS_SAMPLES, HQ_CAPSULE_LEN, HQ_FLAG_SYNC, HQ_NODES, HQ_SYNC,
    Health, HealthStatus, SampleRate, ScanNode, SendMode, ULTRA_CABINS, ULTRA_CAPSULE_LEN,
    ULTRA_SAMPLES, hq_crc32, ultra_angle_offset_q16, varbitscale_decode,
};
use super::ours_deg_to_vendor_q6;
use super::request::{
    CMD_EXPRESS_SCAN, CMD_FLAG_HAS_PAYLOAD, CMD_FORCE_SCAN, CMD_GET_ACC_BOARD_FLAG, CMD_GET_HEALTH,
    CMD_GET_INFO, CMD_GET_LIDAR_CONF, CMD_GET_SAMPLERATE, CMD_MOTOR_SPEED_RPM, CMD_RESET, CMD_SCAN,
    CMD_SET_MOTOR_PWM, CMD_STOP, CONF_SCAN_MODE_ANS_TYPE, CONF_SCAN_MODE_COUNT,
    CONF_SCAN_MODE_MAX_DISTANCE, CONF_SCAN_MODE_NAME, CONF_SCAN_MODE_TYPICAL,
    CONF_SCAN_MODE_US_PER_SAMPLE, REQUEST_SYNC, Request,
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
    /// Ultra capsules.
    Ultra,
    /// HQ capsules.
    Hq,
}

/// One scan mode the emulator offers through GET_LIDAR_CONF (its id is its index).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EmulatedScanMode {
    /// The mode's name, e.g. `"Boost"`.
    pub name: String,
    /// The stream it answers with.
    pub answer: AnswerType,
    /// Time per sample, µs, in q8 (the wire's unit).
    pub us_per_sample_q8: u32,
    /// Maximum distance, m, in q8.
    pub max_distance_q8: u32,
}

impl EmulatedScanMode {
    /// A mode called `name` answering `answer`, `us_per_sample` µs per sample, 12 m range.
    pub fn new(name: &str, answer: AnswerType, us_per_sample: u32) -> Self {
        Self {
            name: name.to_owned(),
            answer,
            us_per_sample_q8: us_per_sample << 8,
            max_distance_q8: 12 << 8,
        }
    }
}

/// The emulated device. See the module docs for its behaviour.
#[derive(Debug, Clone)]
pub struct RplidarEmulator {
    info: DeviceInfo,
    health: Health,
    sample_rate: SampleRate,
    reset_banner: Vec<u8>,
    dense_mode: Option<u8>,
    scan_modes: Vec<EmulatedScanMode>,
    typical_mode: u16,
    lidar_conf: bool,
    acc_board_flags: u32,
    rx: Vec<u8>,
    out: Vec<u8>,
    mode: EmulatorMode,
    capsule_queue: Vec<(u16, f64)>,
    first_capsule: bool,
    /// Vendor angle of the last HQ node sent (a smaller one starts a revolution).
    hq_last_q6: Option<u16>,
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
    /// 250 µs standard / 125 µs express, banner `"RPLIDAR emulator\r\n"`, scan modes
    /// Standard (0, 0x81, typical), Express (1, 0x82) and Boost (2, ultra 0x84).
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
            scan_modes: vec![
                EmulatedScanMode::new("Standard", AnswerType::Measurement, 500),
                EmulatedScanMode::new("Express", AnswerType::Capsuled, 250),
                EmulatedScanMode::new("Boost", AnswerType::UltraCapsuled, 125),
            ],
            typical_mode: 0,
            lidar_conf: true,
            acc_board_flags: 0,
            rx: Vec::new(),
            out: Vec::new(),
            mode: EmulatorMode::Idle,
            capsule_queue: Vec::new(),
            first_capsule: false,
            hq_last_q6: None,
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

    /// The scan-mode table GET_LIDAR_CONF serves (ids = indices) and the typical mode.
    /// Default: see [`new`](Self::new).
    pub fn with_scan_modes(mut self, modes: Vec<EmulatedScanMode>, typical: u16) -> Self {
        self.scan_modes = modes;
        self.typical_mode = typical;
        self
    }

    /// A device without GET_LIDAR_CONF (firmware before 1.24): the info answer says
    /// firmware 1.20 and configuration requests get no answer.
    pub fn without_lidar_conf(mut self) -> Self {
        self.lidar_conf = false;
        self.info.firmware_major = 1;
        self.info.firmware_minor = 20;
        self
    }

    /// The GET_ACC_BOARD_FLAG answer (bit 0: motor PWM control). Default: 0.
    pub fn with_acc_board_flags(mut self, flags: u32) -> Self {
        self.acc_board_flags = flags;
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
                let table = self
                    .scan_modes
                    .get(usize::from(working_mode))
                    .filter(|_| self.lidar_conf && working_mode > 0)
                    .map(|m| m.answer);
                let answer = if working_mode == 0 {
                    AnswerType::Capsuled
                } else if Some(working_mode) == self.dense_mode {
                    AnswerType::DenseCapsuled
                } else if let Some(a) = table {
                    a
                } else {
                    self.ignored_requests += 1;
                    return;
                };
                let (mode, unit) = match answer {
                    AnswerType::Capsuled => (EmulatorMode::Express, CAPSULE_LEN),
                    AnswerType::DenseCapsuled => (EmulatorMode::Dense, CAPSULE_LEN),
                    AnswerType::UltraCapsuled => (EmulatorMode::Ultra, ULTRA_CAPSULE_LEN),
                    AnswerType::Hq => (EmulatorMode::Hq, HQ_CAPSULE_LEN),
                    _ => {
                        self.ignored_requests += 1;
                        return;
                    }
                };
                self.answer(answer, SendMode::Multi, &[], unit);
                self.mode = mode;
                self.capsule_queue.clear();
                self.first_capsule = true;
                self.hq_last_q6 = None;
            }
            Request::SetMotorPwm { pwm } => self.pwm = Some(pwm),
            Request::MotorSpeedRpm { rpm } => self.rpm = Some(rpm),
            Request::GetAccBoardFlag { .. } if idle => {
                let p = self.acc_board_flags.to_le_bytes();
                self.answer(AnswerType::AccBoardFlag, SendMode::Single, &p, p.len());
            }
            Request::GetLidarConf { conf_type, mode } if idle && self.lidar_conf => {
                match self.conf_value(conf_type, mode) {
                    Some(value) => {
                        let mut p = conf_type.to_le_bytes().to_vec();
                        p.extend_from_slice(&value);
                        self.answer(AnswerType::LidarConf, SendMode::Single, &p, p.len());
                    }
                    None => self.ignored_requests += 1,
                }
            }
            Request::GetAccBoardFlag { .. } | Request::GetLidarConf { .. } => {
                self.ignored_requests += 1;
            }
        }
    }

    /// The value bytes of a GET_LIDAR_CONF entry, `None` for an unknown entry or mode.
    fn conf_value(&self, conf_type: u32, mode: Option<u16>) -> Option<Vec<u8>> {
        let m = mode.and_then(|id| self.scan_modes.get(usize::from(id)));
        Some(match conf_type {
            CONF_SCAN_MODE_COUNT => (self.scan_modes.len() as u16).to_le_bytes().to_vec(),
            CONF_SCAN_MODE_TYPICAL => self.typical_mode.to_le_bytes().to_vec(),
            CONF_SCAN_MODE_US_PER_SAMPLE => m?.us_per_sample_q8.to_le_bytes().to_vec(),
            CONF_SCAN_MODE_MAX_DISTANCE => m?.max_distance_q8.to_le_bytes().to_vec(),
            CONF_SCAN_MODE_ANS_TYPE => vec![m?.answer.code()],
            CONF_SCAN_MODE_NAME => {
                let mut name = m?.name.as_bytes().to_vec();
                name.push(0);
                name
            }
            _ => return None,
        })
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
            EmulatorMode::Express
            | EmulatorMode::Dense
            | EmulatorMode::Ultra
            | EmulatorMode::Hq => {
                self.capsule_queue
                    .extend(nodes.iter().map(|&(q6, s)| (q6, s.range_mm)));
                self.flush_capsules();
            }
        }
        true
    }

    fn flush_capsules(&mut self) {
        let per = match self.mode {
            EmulatorMode::Dense => DENSE_SAMPLES,
            EmulatorMode::Ultra => ULTRA_SAMPLES,
            EmulatorMode::Hq => HQ_NODES,
            _ => EXPRESS_SAMPLES,
        };
        // HQ nodes carry their own angles: a full capsule is enough.
        let keep = usize::from(self.mode != EmulatorMode::Hq);
        while self.capsule_queue.len() >= per + keep {
            let group: Vec<(u16, f64)> = self.capsule_queue.drain(..per).collect();
            let next = self.capsule_queue.first().copied().unwrap_or((0, 0.0));
            match self.mode {
                EmulatorMode::Ultra => {
                    let capsule = self.encode_ultra_capsule(&group, next);
                    self.out.extend_from_slice(&capsule);
                }
                EmulatorMode::Hq => {
                    let capsule = self.encode_hq_capsule(&group);
                    self.out.extend_from_slice(&capsule);
                }
                _ => {
                    let capsule = self.encode_capsule(&group, next.0);
                    self.out.extend_from_slice(&capsule);
                }
            }
            self.first_capsule = false;
        }
    }

    /// The start word of a capsule beginning at `start_q6`.
    fn capsule_start_word(&self, start_q6: u16) -> u16 {
        let word = start_q6 % FULL_TURN_Q6 as u16;
        if self.first_capsule {
            word | CAPSULE_NEW_SCAN_BIT
        } else {
            word
        }
    }

    /// An ultra capsule for 96 samples; `next` is the first sample of the next capsule.
    fn encode_ultra_capsule(
        &self,
        group: &[(u16, f64)],
        next: (u16, f64),
    ) -> [u8; ULTRA_CAPSULE_LEN] {
        let mut c = [0u8; ULTRA_CAPSULE_LEN];
        // Base angle = angle + the SDK's offset at that distance (module docs).
        let base_q6 = |&(q6, r): &(u16, f64)| -> u16 {
            let offset_q6 = ultra_angle_offset_q16(ultra_q2(r)) >> 10;
            (i64::from(q6) + offset_q6).rem_euclid(i64::from(FULL_TURN_Q6)) as u16
        };
        let start = group.first().map_or(0, base_q6);
        c[2..4].copy_from_slice(&self.capsule_start_word(start).to_le_bytes());
        let mm = |i: usize| group.get(i).map_or(0.0, |&(_, r)| r);
        for cabin in 0..ULTRA_CABINS {
            let next_major = if cabin + 1 < ULTRA_CABINS {
                mm(3 * cabin + 3)
            } else {
                next.1
            };
            let word = ultra_encode_cabin(
                [mm(3 * cabin), mm(3 * cabin + 1), mm(3 * cabin + 2)],
                next_major,
            );
            let at = 4 + 4 * cabin;
            c[at..at + 4].copy_from_slice(&word.to_le_bytes());
        }
        let checksum = c.get(2..).unwrap_or(&[]).iter().fold(0u8, |a, b| a ^ b);
        c[0] = (CAPSULE_SYNC_1 << 4) | (checksum & 0x0F);
        c[1] = (CAPSULE_SYNC_2 << 4) | (checksum >> 4);
        c
    }

    /// An HQ capsule for 96 samples (the first one of each revolution flagged: the first
    /// node sent, and every node whose vendor angle is below its predecessor's).
    fn encode_hq_capsule(&mut self, group: &[(u16, f64)]) -> [u8; HQ_CAPSULE_LEN] {
        let mut c = [0u8; HQ_CAPSULE_LEN];
        c[0] = HQ_SYNC;
        for (k, &(q6, r)) in group.iter().enumerate() {
            let at = 9 + 8 * k;
            // q6 → q14 of 90°: · 256 / 90, rounded up so that (q14 · 90) >> 8 gives q6 back.
            let q14 = (u32::from(q6) * 256).div_ceil(90).min(u32::from(u16::MAX)) as u16;
            let q2 = (r * 4.0).round();
            let q2 = if (0.0..=f64::from(u32::MAX)).contains(&q2) {
                q2 as u32
            } else {
                0
            };
            let starts = self.hq_last_q6.is_none_or(|last| q6 < last);
            self.hq_last_q6 = Some(q6);
            let flag = if starts { HQ_FLAG_SYNC } else { 0 };
            c[at..at + 2].copy_from_slice(&q14.to_le_bytes());
            c[at + 2..at + 6].copy_from_slice(&q2.to_le_bytes());
            c[at + 6] = if q2 > 0 { 47 << 2 } else { 0 };
            c[at + 7] = flag;
        }
        let crc = hq_crc32(&c[..HQ_CAPSULE_LEN - 4]);
        c[HQ_CAPSULE_LEN - 4..].copy_from_slice(&crc.to_le_bytes());
        c
    }

    fn encode_capsule(&self, group: &[(u16, f64)], next_start_q6: u16) -> [u8; CAPSULE_LEN] {
        let mut c = [0u8; CAPSULE_LEN];
        let start_q6 = group.first().map_or(0, |&(q6, _)| q6);
        let word = self.capsule_start_word(start_q6);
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

/// A range in mm as the ultra major carries it, in q2 units (0 for invalid ones).
fn ultra_q2(range_mm: f64) -> u32 {
    varbitscale_decode(u32::from(ultra_encode_major(range_mm))).0 << 2
}

/// The 12-bit variable-bit-scale code for a distance in mm (the inverse of
/// [`varbitscale_decode`], rounding down to the scale's step); 0 for no return.
pub fn ultra_encode_major(range_mm: f64) -> u16 {
    if !(range_mm.is_finite() && range_mm >= 1.0) {
        return 0;
    }
    let mm = range_mm.round().min(28_656.0) as u32;
    let code = match mm {
        16_384.. => 3328 + ((mm - 16_384) >> 4),
        4096.. => 1792 + ((mm - 4096) >> 3),
        2048.. => 1280 + ((mm - 2048) >> 2),
        512.. => 512 + ((mm - 512) >> 1),
        _ => mm,
    };
    code.min(0xFFF) as u16
}

/// One ultra cabin word for three ranges in mm, given the next cabin's first range.
fn ultra_encode_cabin(ranges_mm: [f64; 3], next_major_mm: f64) -> u32 {
    let major_code = ultra_encode_major(ranges_mm[0]);
    let (major, level1) = varbitscale_decode(u32::from(major_code));
    let (major2, level2) = varbitscale_decode(u32::from(ultra_encode_major(next_major_mm)));
    let (base1, level1) = if major == 0 && major2 != 0 {
        (major2, level2)
    } else {
        (major, level1)
    };
    let predict = |r: f64, base: u32, level: u32| -> u32 {
        if !(r.is_finite() && r >= 1.0) {
            return 0x200; // −512: no return.
        }
        let steps = ((r - f64::from(base)) / f64::from(1u32 << level)).round();
        // 511 is reserved for "no return" too: keep within −511..=510.
        (steps.clamp(-511.0, 510.0) as i32 as u32) & 0x3FF
    };
    u32::from(major_code)
        | (predict(ranges_mm[1], base1, level1) << 12)
        | (predict(ranges_mm[2], major2, level2) << 22)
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
        CMD_GET_LIDAR_CONF => {
            let conf_type = payload.first_chunk::<4>().map(|b| u32::from_le_bytes(*b));
            match conf_type {
                Some(conf_type) => Request::GetLidarConf {
                    conf_type,
                    mode: u16_at(4),
                },
                None => return Parsed::Bad,
            }
        }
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
