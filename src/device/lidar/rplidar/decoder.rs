//! Device → host: response descriptors, single answers and measurement streams (sans-IO).
//!
//! # Response descriptor (7 bytes, little-endian)
//!
//! | byte | meaning |
//! |---|---|
//! | 0–1 | `A5 5A` |
//! | 2–5 | u32: bits 0–29 = data length, bits 30–31 = send mode (0 single, 1 multi) |
//! | 6 | answer (data) type |
//!
//! In single mode `length` bytes follow once; in multi mode `length`-byte units follow
//! forever with no further headers.
//!
//! # Single answers
//!
//! | type | length | layout |
//! |---|---|---|
//! | 0x04 info | 20 | model u8, firmware minor u8, firmware major u8, hardware u8, serial\[16\] |
//! | 0x06 health | 3 | status u8 (0 good, 1 warning, 2 error), error code u16 |
//! | 0x15 sample rate | 4 | t_standard u16 µs, t_express u16 µs |
//!
//! Longer single answers (up to [`MAX_SINGLE_LEN`]) are accepted and their extra bytes
//! ignored (lenient, for firmware that might extend them).
//!
//! # Standard scan node (type 0x81, 5 bytes)
//!
//! | byte | bits | meaning |
//! |---|---|---|
//! | 0 | 0 = S (new revolution), 1 = !S, 2–7 = quality | valid iff S ≠ !S |
//! | 1 | 0 = C (always 1), 1–7 = angle_q6\[6:0\] | |
//! | 2 | angle_q6\[14:7\] | vendor angle = angle_q6 / 64 °, clockwise |
//! | 3–4 | distance_q2 u16 | mm = distance_q2 / 4; 0 = invalid |
//!
//! A node also fails when `angle_q6 ≥ 360 · 64` (no device sends that).
//!
//! ## Resynchronisation of the standard stream
//!
//! A node carries only two check bits, so a misaligned stream passes them about a quarter
//! of the time. The decoder therefore:
//!
//! 1. **Locked**: takes 5 bytes at a time. A node that passes its checks is emitted unless
//!    its angle is implausible after the last emitted node (forward step above
//!    `max_step`, or backward more than [`MAX_BACKWARD_STEP_Q6`]). An implausible node is
//!    still emitted when the *next* node is plausible after it (the reference was the bad
//!    one, or there was a real gap); otherwise it is dropped and counted.
//! 2. On a node that fails its checks: count it, and **hunt**. Score each of the five
//!    byte phases over the next [`HUNT_NODES`] nodes (valid nodes + plausible successive
//!    pairs) and lock on the best; ties keep the old phase, so a corrupted byte costs only
//!    its own node. No phase good enough: skip 5 bytes and hunt again.
//!
//! 3. Start flags: a corrupted byte 0 can pass its check with S flipped. Real starts come
//!    once a turn at the encoder index, so a start *confirms* its predecessor when it
//!    comes at least [`MIN_REVOLUTION_Q6`] of travelled angle later and within
//!    [`START_ANGLE_TOLERANCE_Q6`] of its angle. Once a start is confirmed, starts that
//!    break either rule are cleared (counted in `spurious_starts`); when a full turn plus
//!    [`MISSED_START_SLACK_Q6`] passes without one, the node there gets one (counted in
//!    `synthesized_starts`). Before any confirmation every start passes and replaces the
//!    last, so a stream that opens with a start mid-turn (as in the Ferdinand14 capture)
//!    keeps its next start.
//!
//! All decisions depend only on the bytes, never on how they were split into chunks, so
//! feeding whole, byte by byte or in random pieces gives identical events.
//!
//! # Express capsule (type 0x82, 84 bytes)
//!
//! | byte | meaning |
//! |---|---|
//! | 0 | high nibble 0xA, low nibble = checksum\[3:0\] |
//! | 1 | high nibble 0x5, low nibble = checksum\[7:4\] |
//! | 2–3 | u16: bits 0–14 start angle q6, bit 15 = first capsule after start |
//! | 4–83 | 16 cabins × {d1 u16, d2 u16, offsets u8} |
//!
//! checksum = XOR of bytes 2..=83. Distance_q2 = d & 0xFFFC; angle offset (q3, 6 bits,
//! unsigned as in the SL-SDK) = offsets nibble (low for d1, high for d2) | (d & 3) << 4.
//! Sample k of capsule i sits at `start_i + k · (start_{i+1} − start_i) / 32 − offset/8`,
//! so a capsule decodes when the next one arrives (one capsule of lag). A third-party port
//! sign-extends the 6-bit offset; the SDK does not, and this follows the SDK.
//!
//! # Dense capsule (type 0x85, 84 bytes)
//!
//! Same 4-byte head, then 40 × u16 distance in **mm**; sample k at
//! `start_i + k · (start_{i+1} − start_i) / 40`.
//!
//! For both capsule kinds a sample starts a new revolution when its interpolated angle
//! (before the offset) crosses 0°, i.e. falls below the previous emitted sample's, so
//! a lost capsule does not lose the boundary. (The SDK flags the sample one step earlier.) A capsule
//! lost to corruption would make the next span cover two capsules; the capsule before the
//! gap is then decoded with the last good span instead. Spans above
//! [`MAX_CAPSULE_SPAN_Q6`] ([`MAX_ULTRA_CAPSULE_SPAN_Q6`] for ultra capsules) drop that
//! capsule's samples (counted).
//!
//! # Ultra capsule (type 0x84, 132 bytes)
//!
//! The same 4-byte head (sync nibbles 0xA / 0x5 with the checksum, XOR of bytes 2..=131,
//! and the start word), then 32 cabins of one u32 each (SL-SDK `sl_lidar_cmd.h`
//! `sl_lidar_response_ultra_capsule_measurement_nodes_t`):
//!
//! ```text
//! bit 31                    22 21                  12 11            0
//!     | predict2 (i10)         | predict1 (i10)       | major (u12)   |
//! ```
//!
//! Each cabin gives three samples (SL-SDK `handler_capsules.cpp`
//! `_onScanNodeUltraCapsuleData`, which this follows step by step):
//!
//! 1. `major` and the next cabin's `major` (the next capsule's first cabin for the last
//!    one) are expanded by the variable bit scale [`varbitscale_decode`] to a distance `D`
//!    in mm and a scale level `L`.
//! 2. Sample 0 is `D₁`. Sample 1 is `(predict1 << L₁) + base₁`, sample 2 is
//!    `(predict2 << L₂) + D₂`, where `base₁ = D₁`, except that when `D₁ = 0` and `D₂ ≠ 0`
//!    both base and level of sample 1 come from `D₂`. A predict of −512 or +511 means "no
//!    return" (0). (A prediction below zero, which the SDK would wrap, is taken as 0.)
//! 3. Sample k (0..96) of capsule i sits at `start_i + k · span / 96` (span as for
//!    express capsules) minus an angle offset that depends on the distance in q2 units
//!    `d`: 7.5° as a q16 radian constant when `d < 200`, otherwise
//!    `8° − (k₂ << 6) − k₂³ / 98304` (q16 radians) with `k₂ = 98361 / d`. The q16 radian
//!    offset is turned into q16 degrees by `· 180 / 3.14159265`, truncated, as the SDK does.
//!
//! Quality is 47 (the SDK's `0x2F`) for a return and 0 for none.
//!
//! # HQ capsule (type 0x83, 781 bytes)
//!
//! | byte | meaning |
//! |---|---|
//! | 0 | sync 0xA5 |
//! | 1–8 | u64 device timestamp, µs (not used) |
//! | 9–776 | 96 nodes × {angle_z_q14 u16, dist_mm_q2 u32, quality u8, flag u8} |
//! | 777–780 | u32 CRC-32 |
//!
//! The CRC is the SL-SDK's `sl_crc.cpp`: CRC-32 (polynomial 0x04C11DB7 reflected, init and
//! final XOR 0xFFFFFFFF) over bytes 0..777 followed by `4 − (777 mod 4)` = 3 zero bytes
//! ([`hq_crc32`]). Node angle: the SDK's own q14 → q6 conversion
//! `angle_q6 = (angle_z_q14 · 90) >> 8` (`sl_lidar_driver.cpp` `convert`); distance
//! `dist_mm_q2` in 1/4 mm; quality `>> 2` into the 6-bit scale of standard nodes; flag bit 0
//! = new revolution (`SL_LIDAR_RESP_HQ_FLAG_SYNCBIT`). Each node carries its own angle, so
//! HQ capsules decode without lag.
//!
//! # Configuration answers
//!
//! | type | layout |
//! |---|---|
//! | 0x20 GET_LIDAR_CONF | u32 conf type (echoes the request), then the value |
//! | 0xFF GET_ACC_BOARD_FLAG | u32 support flags (bit 0: motor PWM control) |
//!
//! Ultra-dense (0x86) streams are recognised and reported as
//! [`DecodeError::UnsupportedStream`]; their bytes are skipped and counted.

use std::collections::VecDeque;

use super::super::{DecoderStats, LidarSample};
use super::{FULL_TURN_Q6, vendor_to_sample};

/// First descriptor byte.
pub const ANSWER_SYNC_1: u8 = 0xA5;
/// Second descriptor byte.
pub const ANSWER_SYNC_2: u8 = 0x5A;
/// Descriptor size.
pub const DESCRIPTOR_LEN: usize = 7;
/// Low 30 bits of the descriptor's u32: length.
pub const DESCRIPTOR_LENGTH_MASK: u32 = 0x3FFF_FFFF;
/// The send mode sits in the top 2 bits.
pub const DESCRIPTOR_MODE_SHIFT: u32 = 30;
/// Device-info payload size.
pub const INFO_LEN: usize = 20;
/// Health payload size.
pub const HEALTH_LEN: usize = 3;
/// Sample-rate payload size.
pub const SAMPLERATE_LEN: usize = 4;
/// Longest single answer accepted; longer descriptors are taken for corruption.
pub const MAX_SINGLE_LEN: usize = 256;
/// Standard node size.
pub const NODE_LEN: usize = 5;
/// Express / dense capsule size.
pub const CAPSULE_LEN: usize = 84;
/// Ultra capsule size.
pub const ULTRA_CAPSULE_LEN: usize = 132;
/// Cabins (u32 words) per ultra capsule.
pub const ULTRA_CABINS: usize = 32;
/// Samples per ultra capsule (three per cabin).
pub const ULTRA_SAMPLES: usize = 3 * ULTRA_CABINS;
/// HQ capsule size: sync, u64 timestamp, 96 nodes of 8 bytes, u32 CRC.
pub const HQ_CAPSULE_LEN: usize = 1 + 8 + HQ_NODES * HQ_NODE_LEN + 4;
/// HQ capsule sync byte.
pub const HQ_SYNC: u8 = 0xA5;
/// Nodes per HQ capsule.
pub const HQ_NODES: usize = 96;
/// Size of one HQ node.
pub const HQ_NODE_LEN: usize = 8;
/// HQ node flag: first node of a new revolution.
pub const HQ_FLAG_SYNC: u8 = 0x01;
/// Longest stream unit length accepted in an HQ descriptor (lenient: the SDK never checks).
pub const MAX_HQ_UNIT_LEN: usize = 4096;
/// Configuration value bytes kept from a GET_LIDAR_CONF answer (mode names are shorter).
pub const CONF_DATA_MAX: usize = 32;
/// Node byte 0: start flag.
pub const NODE_START_BIT: u8 = 0x01;
/// Node byte 0: inverted start flag.
pub const NODE_INV_START_BIT: u8 = 0x02;
/// Node byte 0: quality sits above the two flags.
pub const NODE_QUALITY_SHIFT: u32 = 2;
/// Node byte 1: check bit, always 1.
pub const NODE_CHECK_BIT: u8 = 0x01;
/// Capsule byte 0 high nibble.
pub const CAPSULE_SYNC_1: u8 = 0xA;
/// Capsule byte 1 high nibble.
pub const CAPSULE_SYNC_2: u8 = 0x5;
/// Capsule start word: first capsule after start.
pub const CAPSULE_NEW_SCAN_BIT: u16 = 0x8000;
/// Capsule start word: angle bits.
pub const CAPSULE_ANGLE_MASK: u16 = 0x7FFF;
/// Samples per express capsule.
pub const EXPRESS_SAMPLES: usize = 32;
/// Samples per dense capsule.
pub const DENSE_SAMPLES: usize = 40;
/// Express distance word: the low 2 bits carry angle-offset bits.
pub const EXPRESS_DISTANCE_MASK: u16 = 0xFFFC;

/// Default largest forward angle step between successive standard nodes, q6 (20°).
pub const DEFAULT_MAX_STEP_Q6: u32 = 20 * 64;
/// Largest backward step between successive standard nodes still taken as jitter, q6 (5°).
pub const MAX_BACKWARD_STEP_Q6: u32 = 5 * 64;
/// Nodes scored per candidate phase while hunting.
pub const HUNT_NODES: usize = 8;
/// Lowest hunting score (valid nodes + plausible pairs, at most 2·HUNT_NODES − 1) to lock.
pub const HUNT_MIN_SCORE: u32 = HUNT_NODES as u32;
/// A start flag confirms the previous one when it comes at least this far (travelled
/// angle, q6) after it (350°)...
pub const MIN_REVOLUTION_Q6: i64 = 350 * 64;
/// ...and within this angle (q6) of it (5°): starts sit at the encoder index.
pub const START_ANGLE_TOLERANCE_Q6: i64 = 5 * 64;
/// With no start flag after a full turn plus this much (q6, 5°), the decoder sets one.
pub const MISSED_START_SLACK_Q6: i64 = 5 * 64;
/// Largest start-angle span between two successive express or dense capsules, q6 (90°).
pub const MAX_CAPSULE_SPAN_Q6: u32 = 90 * 64;
/// Largest start-angle span between two successive ultra capsules (three times the
/// samples of an express capsule), q6 (180°).
pub const MAX_ULTRA_CAPSULE_SPAN_Q6: u32 = 180 * 64;
/// Consumed bytes kept before the buffer is compacted.
const COMPACT_AT: usize = 4096;

/// Answer (data) types this decoder knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AnswerType {
    /// 0x04: device info.
    DevInfo,
    /// 0x06: health.
    DevHealth,
    /// 0x15: sample rate.
    SampleRate,
    /// 0x81: standard 5-byte nodes.
    Measurement,
    /// 0x82: express capsules.
    Capsuled,
    /// 0x83: HQ capsules.
    Hq,
    /// 0x84: ultra capsules.
    UltraCapsuled,
    /// 0x85: dense capsules.
    DenseCapsuled,
    /// 0x86: ultra-dense capsules (not decoded).
    UltraDenseCapsuled,
    /// 0x20: a GET_LIDAR_CONF answer.
    LidarConf,
    /// 0xFF: a GET_ACC_BOARD_FLAG answer.
    AccBoardFlag,
}

impl AnswerType {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            Self::DevInfo => 0x04,
            Self::DevHealth => 0x06,
            Self::SampleRate => 0x15,
            Self::Measurement => 0x81,
            Self::Capsuled => 0x82,
            Self::Hq => 0x83,
            Self::UltraCapsuled => 0x84,
            Self::DenseCapsuled => 0x85,
            Self::UltraDenseCapsuled => 0x86,
            Self::LidarConf => 0x20,
            Self::AccBoardFlag => 0xFF,
        }
    }

    /// The type for a wire code, if known.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0x04 => Self::DevInfo,
            0x06 => Self::DevHealth,
            0x15 => Self::SampleRate,
            0x81 => Self::Measurement,
            0x82 => Self::Capsuled,
            0x83 => Self::Hq,
            0x84 => Self::UltraCapsuled,
            0x85 => Self::DenseCapsuled,
            0x86 => Self::UltraDenseCapsuled,
            0x20 => Self::LidarConf,
            0xFF => Self::AccBoardFlag,
            _ => return None,
        })
    }

    /// Whether the answer is a measurement stream.
    pub fn is_stream(self) -> bool {
        !matches!(
            self,
            Self::DevInfo
                | Self::DevHealth
                | Self::SampleRate
                | Self::LidarConf
                | Self::AccBoardFlag
        )
    }

    /// Whether this decoder decodes the stream (every stream type but ultra-dense).
    pub fn is_decoded_stream(self) -> bool {
        self.is_stream() && self != Self::UltraDenseCapsuled
    }

    /// Whether `length` is plausible for this type.
    fn accepts_length(self, length: usize) -> bool {
        let min = match self {
            Self::DevInfo => INFO_LEN,
            Self::DevHealth => HEALTH_LEN,
            Self::SampleRate => SAMPLERATE_LEN,
            Self::Measurement => return length == NODE_LEN,
            Self::Capsuled | Self::DenseCapsuled => return length == CAPSULE_LEN,
            Self::UltraCapsuled => return length == ULTRA_CAPSULE_LEN,
            Self::Hq => return (1..=MAX_HQ_UNIT_LEN).contains(&length),
            Self::LidarConf | Self::AccBoardFlag => 4,
            Self::UltraDenseCapsuled => 1,
        };
        (min..=MAX_SINGLE_LEN).contains(&length)
    }
}

/// Descriptor send mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendMode {
    /// One answer.
    Single,
    /// Repeating units.
    Multi,
    /// Reserved values 2 and 3 (accepted, reported as is).
    Reserved(u8),
}

/// A parsed response descriptor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Descriptor {
    /// Data length (single) or unit length (multi), bytes.
    pub length: u32,
    /// Send mode from the top two bits.
    pub mode: SendMode,
    /// Answer type.
    pub answer: AnswerType,
}

impl Descriptor {
    /// Parses 7 bytes; `None` unless the sync bytes, a known type and a plausible length
    /// are all there. The send mode is not checked (lenient): the type decides.
    pub fn parse(bytes: [u8; DESCRIPTOR_LEN]) -> Option<Self> {
        let [s1, s2, l0, l1, l2, l3, code] = bytes;
        if s1 != ANSWER_SYNC_1 || s2 != ANSWER_SYNC_2 {
            return None;
        }
        let word = u32::from_le_bytes([l0, l1, l2, l3]);
        let length = word & DESCRIPTOR_LENGTH_MASK;
        let answer = AnswerType::from_code(code)?;
        if !answer.accepts_length(length as usize) {
            return None;
        }
        let mode = match (word >> DESCRIPTOR_MODE_SHIFT) as u8 {
            0 => SendMode::Single,
            1 => SendMode::Multi,
            m => SendMode::Reserved(m),
        };
        Some(Self {
            length,
            mode,
            answer,
        })
    }

    /// The 7 wire bytes.
    pub fn encode(&self) -> [u8; DESCRIPTOR_LEN] {
        let mode = match self.mode {
            SendMode::Single => 0,
            SendMode::Multi => 1,
            SendMode::Reserved(m) => u32::from(m & 3),
        };
        let word = (self.length & DESCRIPTOR_LENGTH_MASK) | (mode << DESCRIPTOR_MODE_SHIFT);
        let [l0, l1, l2, l3] = word.to_le_bytes();
        [
            ANSWER_SYNC_1,
            ANSWER_SYNC_2,
            l0,
            l1,
            l2,
            l3,
            self.answer.code(),
        ]
    }
}

/// GET_INFO answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceInfo {
    /// Model byte: high nibble = series (1 A1, 2 A2, 3 A3, 4 C, 6 S1), low = sub-model.
    pub model: u8,
    /// Firmware minor version.
    pub firmware_minor: u8,
    /// Firmware major version.
    pub firmware_major: u8,
    /// Hardware version.
    pub hardware: u8,
    /// Serial number bytes.
    pub serial: [u8; 16],
}

impl DeviceInfo {
    /// Parses the 20-byte payload.
    pub fn parse(bytes: [u8; INFO_LEN]) -> Self {
        let [model, firmware_minor, firmware_major, hardware, serial @ ..] = bytes;
        Self {
            model,
            firmware_minor,
            firmware_major,
            hardware,
            serial,
        }
    }

    /// The 20 wire bytes.
    pub fn encode(&self) -> [u8; INFO_LEN] {
        let mut out = [0u8; INFO_LEN];
        out[0] = self.model;
        out[1] = self.firmware_minor;
        out[2] = self.firmware_major;
        out[3] = self.hardware;
        out[4..].copy_from_slice(&self.serial);
        out
    }

    /// Firmware version as the Slamtec SDK prints it, "major.minor" with two minor
    /// digits (`1.29`, `1.05`).
    pub fn firmware_text(&self) -> String {
        format!("{}.{:02}", self.firmware_major, self.firmware_minor)
    }

    /// Serial number as 32 upper-case hex digits (the SDK's order).
    pub fn serial_hex(&self) -> String {
        self.serial.iter().map(|b| format!("{b:02X}")).collect()
    }

    /// Series name from the model's high nibble, if known.
    pub fn series(&self) -> Option<&'static str> {
        Some(match self.model >> 4 {
            1 => "A1",
            2 => "A2",
            3 => "A3",
            4 => "C1",
            6 => "S1",
            _ => return None,
        })
    }

    /// Native baud rate by the SL-SDK's rule (protocols.md §3.1), if known: A series with
    /// hardware < 6 → 115200, ≥ 6 → 256000; C → 460800; S1 → 256000.
    pub fn native_baud(&self) -> Option<u32> {
        match self.model >> 4 {
            1..=3 if self.hardware >= 6 => Some(256_000),
            1..=3 => Some(115_200),
            4 => Some(460_800),
            6 => Some(256_000),
            _ => None,
        }
    }
}

/// Health status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HealthStatus {
    /// 0: good.
    Good,
    /// 1: warning (the device still scans).
    Warning,
    /// 2: error (protection stop; needs a RESET).
    Error,
    /// Any other value.
    Unknown(u8),
}

/// GET_HEALTH answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Health {
    /// Status.
    pub status: HealthStatus,
    /// Device error code (meaningful with warning/error).
    pub error_code: u16,
}

impl Health {
    /// Parses the 3-byte payload.
    pub fn parse(bytes: [u8; HEALTH_LEN]) -> Self {
        let [s, e0, e1] = bytes;
        let status = match s {
            0 => HealthStatus::Good,
            1 => HealthStatus::Warning,
            2 => HealthStatus::Error,
            v => HealthStatus::Unknown(v),
        };
        Self {
            status,
            error_code: u16::from_le_bytes([e0, e1]),
        }
    }

    /// The 3 wire bytes.
    pub fn encode(&self) -> [u8; HEALTH_LEN] {
        let s = match self.status {
            HealthStatus::Good => 0,
            HealthStatus::Warning => 1,
            HealthStatus::Error => 2,
            HealthStatus::Unknown(v) => v,
        };
        let [e0, e1] = self.error_code.to_le_bytes();
        [s, e0, e1]
    }
}

/// GET_SAMPLERATE answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleRate {
    /// Time per sample in standard scan, µs.
    pub standard_us: u16,
    /// Time per sample in express scan, µs.
    pub express_us: u16,
}

impl SampleRate {
    /// Parses the 4-byte payload.
    pub fn parse(bytes: [u8; SAMPLERATE_LEN]) -> Self {
        let [a, b, c, d] = bytes;
        Self {
            standard_us: u16::from_le_bytes([a, b]),
            express_us: u16::from_le_bytes([c, d]),
        }
    }

    /// The 4 wire bytes.
    pub fn encode(&self) -> [u8; SAMPLERATE_LEN] {
        let [a, b] = self.standard_us.to_le_bytes();
        let [c, d] = self.express_us.to_le_bytes();
        [a, b, c, d]
    }
}

/// A GET_LIDAR_CONF answer: the conf type it answers and the value's bytes (the first
/// [`CONF_DATA_MAX`] of them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LidarConf {
    /// The configuration entry (e.g. [`super::request::CONF_SCAN_MODE_COUNT`]).
    pub conf_type: u32,
    /// Value bytes kept (at most [`CONF_DATA_MAX`]).
    pub len: u8,
    /// The value, little-endian as sent; bytes past `len` are 0.
    pub data: [u8; CONF_DATA_MAX],
}

impl LidarConf {
    /// An answer for `conf_type` carrying `value` (truncated to [`CONF_DATA_MAX`] bytes).
    pub fn new(conf_type: u32, value: &[u8]) -> Self {
        let mut data = [0u8; CONF_DATA_MAX];
        let n = value.len().min(CONF_DATA_MAX);
        data[..n].copy_from_slice(&value[..n]);
        Self {
            conf_type,
            len: n as u8,
            data,
        }
    }

    /// Parses a payload: u32 type, then the value. `None` when shorter than 4 bytes.
    pub fn parse(payload: &[u8]) -> Option<Self> {
        let (head, value) = payload.split_first_chunk::<4>()?;
        Some(Self::new(u32::from_le_bytes(*head), value))
    }

    /// The value bytes.
    pub fn value(&self) -> &[u8] {
        &self.data[..usize::from(self.len).min(CONF_DATA_MAX)]
    }

    /// The value as a little-endian u16 (mode count, typical mode), if long enough.
    pub fn as_u16(&self) -> Option<u16> {
        Some(u16::from_le_bytes(*self.value().first_chunk::<2>()?))
    }

    /// The value as a little-endian u32 (µs per sample in q8, max distance in q8).
    pub fn as_u32(&self) -> Option<u32> {
        Some(u32::from_le_bytes(*self.value().first_chunk::<4>()?))
    }

    /// The value as text up to the first NUL (mode names), lossy.
    pub fn as_text(&self) -> String {
        let v = self.value();
        let end = v.iter().position(|&b| b == 0).unwrap_or(v.len());
        String::from_utf8_lossy(&v[..end]).trim().to_owned()
    }
}

/// Why a standard node failed its checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NodeError {
    /// Byte 0: S == !S.
    #[error("start flag equals its inverse")]
    StartFlags,
    /// Byte 1: C == 0.
    #[error("check bit clear")]
    CheckBit,
    /// angle_q6 ≥ 360 · 64.
    #[error("angle_q6 {0} is not below 360°")]
    Angle(u16),
}

/// A standard 5-byte scan node, raw fields in wire scaling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanNode {
    /// S: first node of a new revolution.
    pub start: bool,
    /// Quality, 0..=63.
    pub quality: u8,
    /// Vendor (clockwise) angle, 1/64 °, below `360 · 64`.
    pub angle_q6: u16,
    /// Range, 1/4 mm; 0 = invalid.
    pub distance_q2: u16,
}

impl ScanNode {
    /// Parses and checks 5 wire bytes.
    #[inline]
    pub fn parse(bytes: [u8; NODE_LEN]) -> Result<Self, NodeError> {
        let [b0, b1, b2, d0, d1] = bytes;
        if (b0 ^ (b0 >> 1)) & NODE_START_BIT == 0 {
            return Err(NodeError::StartFlags);
        }
        if b1 & NODE_CHECK_BIT == 0 {
            return Err(NodeError::CheckBit);
        }
        let angle_q6 = u16::from(b1 >> 1) | (u16::from(b2) << 7);
        if u32::from(angle_q6) >= FULL_TURN_Q6 {
            return Err(NodeError::Angle(angle_q6));
        }
        Ok(Self {
            start: b0 & NODE_START_BIT != 0,
            quality: b0 >> NODE_QUALITY_SHIFT,
            angle_q6,
            distance_q2: u16::from_le_bytes([d0, d1]),
        })
    }

    /// The 5 wire bytes (quality above 63 and angles above 15 bits are masked).
    pub fn encode(&self) -> [u8; NODE_LEN] {
        let flags = if self.start {
            NODE_START_BIT
        } else {
            NODE_INV_START_BIT
        };
        let b0 = ((self.quality & 0x3F) << NODE_QUALITY_SHIFT) | flags;
        let a = self.angle_q6 & 0x7FFF;
        let b1 = (((a & 0x7F) as u8) << 1) | NODE_CHECK_BIT;
        let b2 = (a >> 7) as u8;
        let [d0, d1] = self.distance_q2.to_le_bytes();
        [b0, b1, b2, d0, d1]
    }
}

/// One decoded measurement from any stream, raw fields in wire scaling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Measurement {
    /// First sample of a new revolution.
    pub new_revolution: bool,
    /// Vendor (clockwise) angle, 1/64 °, in `0..360 · 64`.
    pub angle_q6: u16,
    /// Range, 1/4 mm; 0 = invalid. (u32: dense capsules reach 65535 mm.)
    pub distance_q2: u32,
    /// Quality (standard nodes 0..=63; capsules report none: 0).
    pub quality: u8,
}

impl Measurement {
    /// In our convention (see [`vendor_to_sample`]).
    #[inline]
    pub fn to_sample(&self) -> LidarSample {
        vendor_to_sample(self.angle_q6, self.distance_q2, self.quality)
    }
}

impl From<ScanNode> for Measurement {
    fn from(n: ScanNode) -> Self {
        Self {
            new_revolution: n.start,
            angle_q6: n.angle_q6,
            distance_q2: u32::from(n.distance_q2),
            quality: n.quality,
        }
    }
}

/// Something the decoder produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// A response descriptor.
    Descriptor(Descriptor),
    /// GET_INFO answer.
    Info(DeviceInfo),
    /// GET_HEALTH answer.
    Health(Health),
    /// GET_SAMPLERATE answer.
    SampleRate(SampleRate),
    /// GET_LIDAR_CONF answer.
    LidarConf(LidarConf),
    /// GET_ACC_BOARD_FLAG answer: the support flags.
    AccBoardFlag(u32),
    /// A measurement from a standard, express, dense, ultra or HQ stream.
    Measurement(Measurement),
}

/// A decoding failure; the decoder has already resynchronised past it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// A standard node failed its check bits.
    #[error("standard node {bytes:02X?} dropped: {reason}")]
    BadNode {
        /// The node's bytes.
        bytes: [u8; NODE_LEN],
        /// The failed check.
        reason: NodeError,
    },
    /// A standard node whose angle fits neither neighbour.
    #[error(
        "standard node at vendor angle_q6 {angle_q6} dropped: inconsistent with its neighbours"
    )]
    ImplausibleNode {
        /// Its angle.
        angle_q6: u16,
    },
    /// An HQ capsule failed its CRC-32.
    #[error("HQ capsule CRC-32 0x{computed:08X} != received 0x{received:08X}")]
    HqCrc {
        /// Received CRC.
        received: u32,
        /// Computed CRC.
        computed: u32,
    },
    /// An express/dense/ultra capsule failed its checksum.
    #[error("capsule checksum 0x{computed:02X} != received 0x{received:02X}")]
    CapsuleChecksum {
        /// Received checksum.
        received: u8,
        /// Computed checksum.
        computed: u8,
    },
    /// A capsule's samples could not be placed (span too large, or a gap with no span
    /// known yet).
    #[error("capsule dropped: {samples} samples could not be placed in angle")]
    CapsuleDropped {
        /// Samples lost.
        samples: u32,
    },
    /// A measurement stream this decoder does not decode.
    #[error("answer type 0x{code:02X} is not supported; its bytes are skipped")]
    UnsupportedStream {
        /// Answer type code.
        code: u8,
    },
}

/// Decoder counters: the shared [`DecoderStats`] plus RPLIDAR specifics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RplidarStats {
    /// Shared counters: `frames_ok` counts descriptors, single answers, standard nodes and
    /// capsules that passed; `checksum_failures` capsules; `malformed_frames` standard
    /// nodes failing their check bits and rejected descriptors; `bytes_skipped` every byte
    /// not part of an accepted frame.
    pub common: DecoderStats,
    /// Standard nodes dropped as inconsistent with both neighbours.
    pub implausible_nodes: u64,
    /// Capsule samples that could not be placed.
    pub capsule_samples_dropped: u64,
    /// Measurements flagged as a new revolution.
    pub revolutions: u64,
    /// Standard-node start flags cleared as corrupt (too soon after the last start).
    pub spurious_starts: u64,
    /// Standard-node start flags set because a turn passed without one.
    pub synthesized_starts: u64,
}

/// Revolution-start tracking for standard nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Starts {
    /// Angle travelled since the last start, q6.
    travelled_q6: i64,
    /// None: no start seen; Some((angle_q6, confirmed)): the last start's angle and
    /// whether it came a full turn after, and at the angle of, the one before.
    last: Option<(u16, bool)>,
}

impl Starts {
    const NONE: Self = Self {
        travelled_q6: 0,
        last: None,
    };
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Lock {
    Locked,
    Hunting { keep_phase: bool },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CapsuleKind {
    Express,
    Dense,
    Ultra,
}

impl CapsuleKind {
    /// Bytes per capsule.
    fn len(self) -> usize {
        match self {
            Self::Express | Self::Dense => CAPSULE_LEN,
            Self::Ultra => ULTRA_CAPSULE_LEN,
        }
    }

    /// Largest plausible start-angle span to the next capsule, q6.
    fn max_span_q6(self) -> u32 {
        match self {
            Self::Express | Self::Dense => MAX_CAPSULE_SPAN_Q6,
            Self::Ultra => MAX_ULTRA_CAPSULE_SPAN_Q6,
        }
    }

    /// Samples per capsule.
    fn samples(self) -> usize {
        match self {
            Self::Express => EXPRESS_SAMPLES,
            Self::Dense => DENSE_SAMPLES,
            Self::Ultra => ULTRA_SAMPLES,
        }
    }
}

/// Body bytes kept per capsule (the ultra capsule's, the longest; shorter kinds use a prefix).
const CAPSULE_BODY_MAX: usize = ULTRA_CAPSULE_LEN - 4;

#[derive(Debug, Clone, Copy)]
struct Capsule {
    start_q6: u16,
    new_scan: bool,
    body: [u8; CAPSULE_BODY_MAX],
}

/// The decoder's state.
#[derive(Debug, Clone, Copy)]
enum State {
    /// Looking for `A5 5A` and a valid descriptor.
    AwaitDescriptor,
    /// Reading a single answer's payload.
    Single { answer: AnswerType, length: usize },
    /// Standard 5-byte nodes.
    Standard {
        lock: Lock,
        last_angle_q6: Option<u16>,
        starts: Starts,
    },
    /// Express, dense or ultra capsules.
    Capsules {
        kind: CapsuleKind,
        prev: Option<Capsule>,
        last_span_q6: Option<u32>,
        gap: bool,
        /// Interpolated angle (q16, before offsets, in `0..360°`) of the last emitted
        /// sample: a revolution starts where the angle falls below it.
        last_base_q16: Option<i64>,
    },
    /// HQ capsules.
    Hq,
    /// A stream type not decoded: swallow.
    Unsupported,
}

enum Step {
    Emit(Result<Event, DecodeError>),
    Continue,
    NeedMore,
}

/// The RPLIDAR response decoder (sans-IO).
///
/// Push bytes with [`push_bytes`](Self::push_bytes), pull results with
/// [`next_event`](Self::next_event) until it returns `None`. After sending a request whose
/// answer starts with a new descriptor (after STOP, or to switch modes), call
/// [`reset`](Self::reset) so the decoder looks for a descriptor again.
///
/// ```
/// use railcal::device::lidar::rplidar::{Event, RplidarDecoder};
/// let mut d = RplidarDecoder::new();
/// d.push_bytes(&[0xA5, 0x5A, 0x03, 0x00, 0x00, 0x00, 0x06, 0x00, 0x12, 0x34]);
/// assert!(matches!(d.next_event(), Some(Ok(Event::Descriptor(_)))));
/// let Some(Ok(Event::Health(h))) = d.next_event() else { panic!() };
/// assert_eq!(h.error_code, 0x3412);
/// assert_eq!(d.next_event(), None);
/// ```
#[derive(Debug, Clone)]
pub struct RplidarDecoder {
    buf: Vec<u8>,
    pos: usize,
    state: State,
    pending: VecDeque<Measurement>,
    max_step_q6: u32,
    stats: RplidarStats,
}

impl Default for RplidarDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl RplidarDecoder {
    /// A decoder waiting for a descriptor.
    pub fn new() -> Self {
        Self {
            buf: Vec::with_capacity(2 * COMPACT_AT),
            pos: 0,
            state: State::AwaitDescriptor,
            pending: VecDeque::with_capacity(DENSE_SAMPLES),
            max_step_q6: DEFAULT_MAX_STEP_Q6,
            stats: RplidarStats::default(),
        }
    }

    /// Largest forward angle step between successive standard nodes before a node counts as
    /// implausible. Default: 20°. Raise it for very sparse standard scans. Clamped to
    /// 1/64 °..=180°; non-finite values keep the default.
    pub fn with_max_angle_step_deg(mut self, deg: f64) -> Self {
        if deg.is_finite() {
            self.max_step_q6 = (deg * 64.0).round().clamp(1.0, 180.0 * 64.0) as u32;
        }
        self
    }

    /// Counters so far.
    pub fn stats(&self) -> RplidarStats {
        self.stats
    }

    /// Drops buffered bytes and waits for a new descriptor (counters are kept). Call after
    /// flushing the port's input and before (or right after) sending a request.
    pub fn reset(&mut self) {
        self.buf.clear();
        self.pos = 0;
        self.pending.clear();
        self.state = State::AwaitDescriptor;
    }

    /// Decodes a standard-node stream that started without a descriptor (e.g. a capture
    /// cut mid-stream). Buffered bytes are kept.
    pub fn expect_standard_stream(&mut self) {
        self.state = State::Standard {
            lock: Lock::Hunting { keep_phase: false },
            last_angle_q6: None,
            starts: Starts::NONE,
        };
    }

    /// Appends received bytes.
    pub fn push_bytes(&mut self, bytes: &[u8]) {
        if self.pos > 0 {
            if self.pos >= self.buf.len() {
                self.buf.clear();
                self.pos = 0;
            } else if self.pos >= COMPACT_AT {
                self.buf.drain(..self.pos);
                self.pos = 0;
            }
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes buffered and not yet consumed.
    pub fn buffered(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    /// The next event or error, or `None` when more bytes are needed.
    pub fn next_event(&mut self) -> Option<Result<Event, DecodeError>> {
        loop {
            let step = match self.state {
                State::AwaitDescriptor => self.step_descriptor(),
                State::Single { answer, length } => self.step_single(answer, length),
                State::Standard { .. } => self.step_standard(),
                State::Capsules { .. } => self.step_capsules(),
                State::Hq => self.step_hq(),
                State::Unsupported => {
                    let n = self.buffered();
                    self.skip(n);
                    Step::NeedMore
                }
            };
            match step {
                Step::Emit(e) => return Some(e),
                Step::Continue => {}
                Step::NeedMore => return None,
            }
        }
    }

    /// Pushes `bytes` and appends every resulting event and error to `out`.
    pub fn decode(&mut self, bytes: &[u8], out: &mut Vec<Result<Event, DecodeError>>) {
        self.push_bytes(bytes);
        while let Some(e) = self.next_event() {
            out.push(e);
        }
    }

    /// Pushes `bytes` and appends only the measurements to `out` (errors are counted in
    /// [`stats`](Self::stats); other events are dropped). The fast path for streaming.
    pub fn decode_measurements(&mut self, bytes: &[u8], out: &mut Vec<Measurement>) {
        self.push_bytes(bytes);
        loop {
            self.fast_standard(out);
            out.extend(self.pending.drain(..));
            match self.next_event() {
                Some(Ok(Event::Measurement(m))) => out.push(m),
                Some(_) => {}
                None => break,
            }
        }
    }

    fn skip(&mut self, n: usize) {
        self.pos += n;
        self.stats.common.bytes_skipped += n as u64;
    }

    fn array_at<const N: usize>(&self, at: usize) -> Option<[u8; N]> {
        let end = at.checked_add(N)?;
        self.buf.get(at..end)?.try_into().ok()
    }

    /// Skips (counted) to the next `sync` byte: `None` when one is at the position, else
    /// the step to take (`Continue` after skipping, `NeedMore` when none is buffered).
    fn hunt(&mut self, sync: u8) -> Option<Step> {
        let rest = self.buf.get(self.pos..).unwrap_or(&[]);
        match rest.iter().position(|&b| b == sync) {
            Some(0) => None,
            Some(k) => {
                self.skip(k);
                Some(Step::Continue)
            }
            None => {
                let n = rest.len();
                self.skip(n);
                Some(Step::NeedMore)
            }
        }
    }

    fn step_descriptor(&mut self) -> Step {
        if let Some(step) = self.hunt(ANSWER_SYNC_1) {
            return step;
        }
        let rest = self.buf.get(self.pos..).unwrap_or(&[]);
        let Some(bytes) = self.array_at::<DESCRIPTOR_LEN>(self.pos) else {
            // A lone trailing A5 5A..: wait, unless the second byte already rules it out.
            if rest.get(1).is_some_and(|&b| b != ANSWER_SYNC_2) {
                self.skip(1);
                return Step::Continue;
            }
            return Step::NeedMore;
        };
        let Some(d) = Descriptor::parse(bytes) else {
            if bytes[1] == ANSWER_SYNC_2 {
                self.stats.common.malformed_frames += 1;
            }
            self.skip(1);
            return Step::Continue;
        };
        self.pos += DESCRIPTOR_LEN;
        self.stats.common.frames_ok += 1;
        self.state = match d.answer {
            AnswerType::DevInfo
            | AnswerType::DevHealth
            | AnswerType::SampleRate
            | AnswerType::LidarConf
            | AnswerType::AccBoardFlag => State::Single {
                answer: d.answer,
                length: d.length as usize,
            },
            AnswerType::Measurement => State::Standard {
                lock: Lock::Hunting { keep_phase: false },
                last_angle_q6: None,
                starts: Starts::NONE,
            },
            AnswerType::Capsuled | AnswerType::DenseCapsuled | AnswerType::UltraCapsuled => {
                State::Capsules {
                    kind: match d.answer {
                        AnswerType::Capsuled => CapsuleKind::Express,
                        AnswerType::DenseCapsuled => CapsuleKind::Dense,
                        _ => CapsuleKind::Ultra,
                    },
                    prev: None,
                    last_span_q6: None,
                    gap: false,
                    last_base_q16: None,
                }
            }
            AnswerType::Hq => State::Hq,
            AnswerType::UltraDenseCapsuled => State::Unsupported,
        };
        Step::Emit(Ok(Event::Descriptor(d)))
    }

    fn step_single(&mut self, answer: AnswerType, length: usize) -> Step {
        let Some(end) = self.pos.checked_add(length) else {
            return Step::NeedMore;
        };
        if self.buf.len() < end {
            return Step::NeedMore;
        }
        let event = match answer {
            AnswerType::DevInfo => self
                .array_at(self.pos)
                .map(DeviceInfo::parse)
                .map(Event::Info),
            AnswerType::DevHealth => self
                .array_at(self.pos)
                .map(Health::parse)
                .map(Event::Health),
            AnswerType::SampleRate => self
                .array_at(self.pos)
                .map(SampleRate::parse)
                .map(Event::SampleRate),
            AnswerType::LidarConf => self
                .buf
                .get(self.pos..end)
                .and_then(LidarConf::parse)
                .map(Event::LidarConf),
            AnswerType::AccBoardFlag => self
                .array_at(self.pos)
                .map(|b| Event::AccBoardFlag(u32::from_le_bytes(b))),
            _ => None,
        };
        self.pos = end;
        self.state = State::AwaitDescriptor;
        match event {
            Some(e) => {
                self.stats.common.frames_ok += 1;
                Step::Emit(Ok(e))
            }
            // Unreachable by construction (lengths are checked in the descriptor); count.
            None => {
                self.stats.common.malformed_frames += 1;
                Step::Continue
            }
        }
    }

    #[inline]
    fn plausible(&self, prev_q6: u16, next_q6: u16) -> bool {
        plausible(self.max_step_q6, prev_q6, next_q6)
    }

    /// The standard stream's common case without event wrapping: locked, every node
    /// valid and plausible. Stops (leaving the rest to [`next_event`](Self::next_event))
    /// at the first node that needs anything else, so results are identical.
    fn fast_standard(&mut self, out: &mut Vec<Measurement>) {
        let State::Standard {
            lock: Lock::Locked,
            mut last_angle_q6,
            mut starts,
        } = self.state
        else {
            return;
        };
        let max_step = self.max_step_q6;
        let mut pos = self.pos;
        let rest = self.buf.get(pos..).unwrap_or(&[]);
        for chunk in rest.chunks_exact(NODE_LEN) {
            let Ok(bytes) = <[u8; NODE_LEN]>::try_from(chunk) else {
                break;
            };
            let Ok(node) = ScanNode::parse(bytes) else {
                break;
            };
            if last_angle_q6.is_some_and(|p| !plausible(max_step, p, node.angle_q6)) {
                break;
            }
            pos += NODE_LEN;
            let (m, s) = track_start(&mut self.stats, node, last_angle_q6, starts);
            starts = s;
            last_angle_q6 = Some(node.angle_q6);
            out.push(m);
        }
        self.stats.common.frames_ok += ((pos - self.pos) / NODE_LEN) as u64;
        self.pos = pos;
        self.state = State::Standard {
            lock: Lock::Locked,
            last_angle_q6,
            starts,
        };
    }

    #[inline]
    fn node_at(&self, at: usize) -> Option<Result<ScanNode, NodeError>> {
        self.array_at::<NODE_LEN>(at).map(ScanNode::parse)
    }

    fn hunt_score(&self, start: usize) -> u32 {
        let mut score = 0;
        let mut prev: Option<u16> = None;
        for j in 0..HUNT_NODES {
            match self.node_at(start + j * NODE_LEN) {
                Some(Ok(n)) => {
                    score += 1;
                    if prev.is_some_and(|p| self.plausible(p, n.angle_q6)) {
                        score += 1;
                    }
                    prev = Some(n.angle_q6);
                }
                _ => prev = None,
            }
        }
        score
    }

    fn step_standard(&mut self) -> Step {
        let State::Standard {
            lock,
            last_angle_q6,
            starts,
        } = self.state
        else {
            return Step::NeedMore;
        };
        match lock {
            Lock::Locked => {
                let Some(bytes) = self.array_at::<NODE_LEN>(self.pos) else {
                    return Step::NeedMore;
                };
                match ScanNode::parse(bytes) {
                    Ok(node) => {
                        let fits = last_angle_q6.is_none_or(|p| self.plausible(p, node.angle_q6));
                        if !fits {
                            let Some(next) = self.node_at(self.pos + NODE_LEN) else {
                                return Step::NeedMore;
                            };
                            let next_fits =
                                next.is_ok_and(|n| self.plausible(node.angle_q6, n.angle_q6));
                            if !next_fits {
                                self.skip(NODE_LEN);
                                self.stats.implausible_nodes += 1;
                                return Step::Emit(Err(DecodeError::ImplausibleNode {
                                    angle_q6: node.angle_q6,
                                }));
                            }
                        }
                        self.pos += NODE_LEN;
                        let (m, starts) = track_start(&mut self.stats, node, last_angle_q6, starts);
                        self.state = State::Standard {
                            lock,
                            last_angle_q6: Some(node.angle_q6),
                            starts,
                        };
                        self.stats.common.frames_ok += 1;
                        Step::Emit(Ok(Event::Measurement(m)))
                    }
                    Err(reason) => {
                        self.stats.common.malformed_frames += 1;
                        self.skip(1);
                        self.state = State::Standard {
                            lock: Lock::Hunting { keep_phase: true },
                            last_angle_q6,
                            starts,
                        };
                        Step::Emit(Err(DecodeError::BadNode { bytes, reason }))
                    }
                }
            }
            Lock::Hunting { keep_phase } => {
                let window = HUNT_NODES * NODE_LEN + NODE_LEN - 1;
                if self.buffered() < window {
                    return Step::NeedMore;
                }
                // Phase 4 (after a failed node at pos − 1) is the old alignment.
                let order: [usize; NODE_LEN] = if keep_phase {
                    [4, 0, 1, 2, 3]
                } else {
                    [0, 1, 2, 3, 4]
                };
                let mut best = (0usize, 0u32);
                for (i, &phase) in order.iter().enumerate() {
                    let s = self.hunt_score(self.pos + phase);
                    if i == 0 || s > best.1 {
                        best = (phase, s);
                    }
                }
                if best.1 >= HUNT_MIN_SCORE {
                    self.skip(best.0);
                    self.state = State::Standard {
                        lock: Lock::Locked,
                        last_angle_q6,
                        starts,
                    };
                } else {
                    self.skip(NODE_LEN);
                    self.state = State::Standard {
                        lock: Lock::Hunting { keep_phase: false },
                        last_angle_q6,
                        starts,
                    };
                }
                Step::Continue
            }
        }
    }

    fn step_capsules(&mut self) -> Step {
        if let Some(m) = self.pending.pop_front() {
            return Step::Emit(Ok(Event::Measurement(m)));
        }
        let State::Capsules {
            kind,
            prev,
            last_span_q6,
            gap,
            mut last_base_q16,
        } = self.state
        else {
            return Step::NeedMore;
        };
        let len = kind.len();
        let Some(bytes) = self
            .pos
            .checked_add(len)
            .and_then(|end| self.buf.get(self.pos..end))
        else {
            return Step::NeedMore;
        };
        let &[b0, b1, a0, a1, ref rest @ ..] = bytes else {
            return Step::NeedMore;
        };
        let computed = bytes
            .get(2..)
            .unwrap_or(&[])
            .iter()
            .fold(0u8, |acc, b| acc ^ b);
        let mut body = [0u8; CAPSULE_BODY_MAX];
        if let Some(dst) = body.get_mut(..rest.len()) {
            dst.copy_from_slice(rest);
        }
        if b0 >> 4 != CAPSULE_SYNC_1 || b1 >> 4 != CAPSULE_SYNC_2 {
            self.skip(1);
            self.state = State::Capsules {
                kind,
                prev,
                last_span_q6,
                gap: true,
                last_base_q16,
            };
            return Step::Continue;
        }
        let received = (b0 & 0x0F) | ((b1 & 0x0F) << 4);
        if received != computed {
            self.stats.common.checksum_failures += 1;
            self.skip(1);
            self.state = State::Capsules {
                kind,
                prev,
                last_span_q6,
                gap: true,
                last_base_q16,
            };
            return Step::Emit(Err(DecodeError::CapsuleChecksum { received, computed }));
        }
        self.pos += len;
        self.stats.common.frames_ok += 1;
        let word = u16::from_le_bytes([a0, a1]);
        let current = Capsule {
            start_q6: word & CAPSULE_ANGLE_MASK,
            new_scan: word & CAPSULE_NEW_SCAN_BIT != 0,
            body,
        };
        let mut new_span = last_span_q6;
        let mut error = None;
        if let Some(p) = prev {
            let cur = u32::from(current.start_q6) % FULL_TURN_Q6;
            let before = u32::from(p.start_q6) % FULL_TURN_Q6;
            let measured = (cur + FULL_TURN_Q6 - before) % FULL_TURN_Q6;
            let span = if gap || current.new_scan {
                last_span_q6
            } else if measured <= kind.max_span_q6() {
                new_span = Some(measured);
                Some(measured)
            } else {
                None
            };
            match span {
                Some(s) => self.expand(kind, &p, &current, s, &mut last_base_q16),
                None => {
                    let samples = kind.samples() as u32;
                    self.stats.capsule_samples_dropped += u64::from(samples);
                    error = Some(DecodeError::CapsuleDropped { samples });
                }
            }
        }
        self.state = State::Capsules {
            kind,
            prev: Some(current),
            last_span_q6: new_span,
            gap: false,
            last_base_q16,
        };
        match error {
            Some(e) => Step::Emit(Err(e)),
            None => Step::Continue,
        }
    }

    /// Interpolates capsule `c`'s samples over `span_q6` into `pending` (`next` is the
    /// capsule after it: the ultra decoding reads its first cabin).
    fn expand(
        &mut self,
        kind: CapsuleKind,
        c: &Capsule,
        next: &Capsule,
        span_q6: u32,
        last_base_q16: &mut Option<i64>,
    ) {
        let full_q16 = i64::from(FULL_TURN_Q6) << 10;
        let span_q16 = i64::from(span_q6) << 10;
        let mut base_q16 = i64::from(c.start_q6) << 10;
        match kind {
            CapsuleKind::Express => {
                let inc_q16 = span_q16 / EXPRESS_SAMPLES as i64;
                for cabin in c.body.get(..CAPSULE_LEN - 4).unwrap_or(&[]).chunks_exact(5) {
                    let [d1a, d1b, d2a, d2b, offsets] = cabin else {
                        continue;
                    };
                    let d1 = u16::from_le_bytes([*d1a, *d1b]);
                    let d2 = u16::from_le_bytes([*d2a, *d2b]);
                    let o1 = i64::from((offsets & 0x0F) | (((d1 & 3) as u8) << 4));
                    let o2 = i64::from((offsets >> 4) | (((d2 & 3) as u8) << 4));
                    for (d, o) in [(d1, o1), (d2, o2)] {
                        // offset q3 → q16: << 13; the angle is q16 >> 10 = q6.
                        let angle_q6 =
                            wrap_turn((base_q16 - (o << 13)) >> 10, i64::from(FULL_TURN_Q6));
                        let wrapped = wraps(base_q16, inc_q16, full_q16, last_base_q16);
                        self.push_sample(Measurement {
                            new_revolution: wrapped,
                            angle_q6: angle_q6 as u16,
                            distance_q2: u32::from(d & EXPRESS_DISTANCE_MASK),
                            quality: 0,
                        });
                        base_q16 += inc_q16;
                    }
                }
            }
            CapsuleKind::Dense => {
                let inc_q16 = span_q16 / DENSE_SAMPLES as i64;
                for pair in c.body.get(..CAPSULE_LEN - 4).unwrap_or(&[]).chunks_exact(2) {
                    let [lo, hi] = pair else { continue };
                    let mm = u16::from_le_bytes([*lo, *hi]);
                    let angle_q6 = wrap_turn(base_q16 >> 10, i64::from(FULL_TURN_Q6));
                    let wrapped = wraps(base_q16, inc_q16, full_q16, last_base_q16);
                    self.push_sample(Measurement {
                        new_revolution: wrapped,
                        angle_q6: angle_q6 as u16,
                        distance_q2: u32::from(mm) << 2,
                        quality: 0,
                    });
                    base_q16 += inc_q16;
                }
            }
            CapsuleKind::Ultra => {
                let inc_q16 = span_q16 / ULTRA_SAMPLES as i64;
                let words = ultra_words(&c.body);
                let next_first = ultra_words(&next.body)[0];
                for (i, &word) in words.iter().enumerate() {
                    let following = words.get(i + 1).copied().unwrap_or(next_first);
                    for distance_q2 in ultra_cabin_distances_q2(word, following) {
                        let offset_q16 = ultra_angle_offset_q16(distance_q2);
                        let angle_q6 =
                            wrap_turn((base_q16 - offset_q16) >> 10, i64::from(FULL_TURN_Q6));
                        let wrapped = wraps(base_q16, inc_q16, full_q16, last_base_q16);
                        self.push_sample(Measurement {
                            new_revolution: wrapped,
                            angle_q6: angle_q6 as u16,
                            distance_q2,
                            quality: if distance_q2 > 0 { ULTRA_QUALITY } else { 0 },
                        });
                        base_q16 += inc_q16;
                    }
                }
            }
        }
    }

    fn step_hq(&mut self) -> Step {
        if let Some(m) = self.pending.pop_front() {
            return Step::Emit(Ok(Event::Measurement(m)));
        }
        if let Some(step) = self.hunt(HQ_SYNC) {
            return step;
        }
        let Some(capsule) = self.array_at::<HQ_CAPSULE_LEN>(self.pos) else {
            return Step::NeedMore;
        };
        let (covered, crc) = capsule.split_at(HQ_CAPSULE_LEN - 4);
        let received = crc.first_chunk::<4>().map_or(0, |b| u32::from_le_bytes(*b));
        let computed = hq_crc32(covered);
        if received != computed {
            self.stats.common.checksum_failures += 1;
            self.skip(1);
            return Step::Emit(Err(DecodeError::HqCrc { received, computed }));
        }
        self.pos += HQ_CAPSULE_LEN;
        self.stats.common.frames_ok += 1;
        for node in covered.get(9..).unwrap_or(&[]).chunks_exact(HQ_NODE_LEN) {
            if let Some(m) = hq_node(node) {
                self.push_sample(m);
            }
        }
        Step::Continue
    }

    fn push_sample(&mut self, m: Measurement) {
        if m.new_revolution {
            self.stats.revolutions += 1;
        }
        self.pending.push_back(m);
    }
}

/// Quality given to an ultra-capsule return (the SL-SDK's `0x2F`, in the 6-bit scale).
pub const ULTRA_QUALITY: u8 = 0x2F;

/// The 32 cabin words of an ultra capsule body.
fn ultra_words(body: &[u8; CAPSULE_BODY_MAX]) -> [u32; ULTRA_CABINS] {
    let mut words = [0u32; ULTRA_CABINS];
    for (w, b) in words.iter_mut().zip(body.chunks_exact(4)) {
        if let Ok(b) = <[u8; 4]>::try_from(b) {
            *w = u32::from_le_bytes(b);
        }
    }
    words
}

/// Variable bit scale decoding of an ultra-capsule major distance (SL-SDK
/// `_varbitscale_decode`, constants `SL_LIDAR_VARBITSCALE_*` in `sl_lidar_cmd.h`): the
/// 12-bit code `scaled` becomes (distance in mm, scale level). Codes from 3328 stand for
/// 16384 mm plus 16 mm steps, from 1792 for 4096 + 8 mm steps, from 1280 for 2048 + 4 mm
/// steps, from 512 for 512 + 2 mm steps; below 512 the code is the distance.
///
/// ```
/// use railcal::device::lidar::rplidar::decoder::varbitscale_decode;
/// assert_eq!(varbitscale_decode(100), (100, 0));
/// assert_eq!(varbitscale_decode(512), (512, 1));
/// assert_eq!(varbitscale_decode(1281), (2048 + 4, 2));
/// assert_eq!(varbitscale_decode(4095), (16384 + (4095 - 3328) * 16, 4));
/// ```
pub fn varbitscale_decode(scaled: u32) -> (u32, u32) {
    const LEVELS: [(u32, u32, u32); 5] = [
        (3328, 4, 1 << 14),
        (1792, 3, 1 << 12),
        (1280, 2, 1 << 11),
        (512, 1, 1 << 9),
        (0, 0, 0),
    ];
    for (base, level, target) in LEVELS {
        if scaled >= base {
            return (target + ((scaled - base) << level), level);
        }
    }
    (scaled, 0)
}

/// A predicted ultra distance that means "no return" (−512 and +511, the 10-bit extremes).
fn ultra_predict_is_void(predict: i32) -> bool {
    predict == -512 || predict == 511
}

/// The three distances (q2, 1/4 mm) of an ultra cabin `word`, given the next cabin's word
/// (module docs, step 1–2).
pub fn ultra_cabin_distances_q2(word: u32, next_word: u32) -> [u32; 3] {
    let (major, level1) = varbitscale_decode(word & 0xFFF);
    let (major2, level2) = varbitscale_decode(next_word & 0xFFF);
    // Sign-extend the two 10-bit predictions (bits 12..22 and 22..32).
    let predict1 = ((word << 10) as i32) >> 22;
    let predict2 = (word as i32) >> 22;
    let (base1, level1) = if major == 0 && major2 != 0 {
        (major2, level2)
    } else {
        (major, level1)
    };
    let predicted = |predict: i32, level: u32, base: u32| -> u32 {
        if ultra_predict_is_void(predict) {
            return 0;
        }
        let mm = i64::from(predict) * (1i64 << level) + i64::from(base);
        u32::try_from(mm.max(0) * 4).unwrap_or(0)
    };
    [
        major << 2,
        predicted(predict1, level1, base1),
        predicted(predict2, level2, major2),
    ]
}

/// The ultra angle offset for a return at `distance_q2`, in q16 **degrees**, computed as the
/// SL-SDK does (module docs, step 3): a q16-radian value from integer arithmetic, then
/// `· 180 / 3.14159265` truncated.
// The SDK's own truncated π values (3.1415926535 and 3.14159265) are part of its maths:
// std's PI would move some offsets by one q16 unit.
#[allow(clippy::approx_constant)]
pub fn ultra_angle_offset_q16(distance_q2: u32) -> i64 {
    const PI_SDK: f64 = 3.1415926535;
    let mut offset_rad_q16 = (7.5 * PI_SDK * 65536.0 / 180.0) as i64;
    if distance_q2 >= 50 * 4 {
        let k1: i64 = 98361;
        let k2 = k1 / i64::from(distance_q2);
        offset_rad_q16 =
            (8.0 * PI_SDK * 65536.0 / 180.0) as i64 - (k2 << 6) - (k2 * k2 * k2) / 98304;
    }
    (offset_rad_q16 as f64 * 180.0 / 3.14159265) as i64
}

/// One HQ node (8 bytes) as a measurement (module docs); `None` for a short slice.
fn hq_node(node: &[u8]) -> Option<Measurement> {
    let [a0, a1, d0, d1, d2, d3, quality, flag] = *node else {
        return None;
    };
    let angle_z_q14 = u32::from(u16::from_le_bytes([a0, a1]));
    Some(Measurement {
        new_revolution: flag & HQ_FLAG_SYNC != 0,
        // (q14 · 90) >> 8 < 23040 for every u16: always inside one turn.
        angle_q6: ((angle_z_q14 * 90) >> 8) as u16,
        distance_q2: u32::from_le_bytes([d0, d1, d2, d3]),
        quality: quality >> 2,
    })
}

/// The reflected CRC-32 table (polynomial 0x04C11DB7, reflected 0xEDB88320).
const CRC32_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            bit += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// The HQ capsule CRC as the SL-SDK computes it (`sl_crc.cpp` `cal`): CRC-32 with init and
/// final XOR 0xFFFFFFFF over `bytes`, then over `4 − (len mod 4)` zero bytes (1 to 4).
///
/// ```
/// use railcal::device::lidar::rplidar::decoder::hq_crc32;
/// // "1234" padded with four zero bytes, i.e. the standard CRC-32 of "1234\0\0\0\0".
/// assert_eq!(hq_crc32(b"1234"), 0xC5F6_53B4);
/// ```
pub fn hq_crc32(bytes: &[u8]) -> u32 {
    let step = |crc: u32, b: u8| (crc >> 8) ^ CRC32_TABLE[usize::from((crc as u8) ^ b)];
    let pad = 4 - (bytes.len() & 3);
    let crc = bytes.iter().fold(0xFFFF_FFFF, |c, &b| step(c, b));
    (0..pad).fold(crc, |c, _| step(c, 0)) ^ 0xFFFF_FFFF
}

/// Applies the start-flag rules (module docs) to an accepted node.
#[inline]
fn track_start(
    stats: &mut RplidarStats,
    node: ScanNode,
    last_angle_q6: Option<u16>,
    mut starts: Starts,
) -> (Measurement, Starts) {
    let mut m = Measurement::from(node);
    if let Some(p) = last_angle_q6 {
        let full = i64::from(FULL_TURN_Q6);
        let mut d = (i64::from(node.angle_q6) - i64::from(p)).rem_euclid(full);
        if d > full / 2 {
            d -= full;
        }
        starts.travelled_q6 = starts.travelled_q6.saturating_add(d);
    }
    let full = i64::from(FULL_TURN_Q6);
    match (node.start, starts.last) {
        (true, None) => {
            starts.last = Some((node.angle_q6, false));
            starts.travelled_q6 = 0;
        }
        (true, Some((at, confirmed))) => {
            let mut off = (i64::from(node.angle_q6) - i64::from(at)).rem_euclid(full);
            off = off.min(full - off);
            if starts.travelled_q6 >= MIN_REVOLUTION_Q6 && off <= START_ANGLE_TOLERANCE_Q6 {
                starts.last = Some((node.angle_q6, true));
                starts.travelled_q6 = 0;
            } else if confirmed {
                m.new_revolution = false;
                stats.spurious_starts += 1;
            } else {
                // The earlier start was never confirmed: this one replaces it.
                starts.last = Some((node.angle_q6, false));
                starts.travelled_q6 = 0;
            }
        }
        (false, Some((at, _))) if starts.travelled_q6 >= full + MISSED_START_SLACK_Q6 => {
            m.new_revolution = true;
            stats.synthesized_starts += 1;
            starts.last = Some((at, true));
            starts.travelled_q6 = 0;
        }
        (false, _) => {}
    }
    if m.new_revolution {
        stats.revolutions += 1;
    }
    (m, starts)
}

/// Whether an interpolated capsule sample at `base_q16` starts a revolution: its angle
/// (mod 360°) is below the last emitted one's, or, for the very first sample, it lies
/// within one step after 0°. Works across lost capsules.
#[inline]
fn wraps(base_q16: i64, inc_q16: i64, full_q16: i64, last: &mut Option<i64>) -> bool {
    let now = wrap_turn(base_q16, full_q16);
    let wrapped = match *last {
        Some(before) => now < before,
        None => now < inc_q16.max(1),
    };
    *last = Some(now);
    wrapped
}

/// `x` mod `full` into `0..full`; cheap for the usual `-full..2·full`.
#[inline]
fn wrap_turn(x: i64, full: i64) -> i64 {
    let mut v = x;
    if v < 0 {
        v += full;
    }
    if v >= full {
        v -= full;
    }
    if (0..full).contains(&v) {
        v
    } else {
        v.rem_euclid(full)
    }
}

/// Whether `next_q6` may follow `prev_q6` in a standard stream.
#[inline]
fn plausible(max_step_q6: u32, prev_q6: u16, next_q6: u16) -> bool {
    let d = (u32::from(next_q6) + FULL_TURN_Q6 - u32::from(prev_q6)) % FULL_TURN_Q6;
    d <= max_step_q6 || d >= FULL_TURN_Q6 - MAX_BACKWARD_STEP_Q6
}

/// Groups measurements into revolutions (a revolution starts at a measurement flagged
/// `new_revolution`). Samples before the first flag belong to a partial revolution and
/// are dropped (counted).
///
/// ```
/// use railcal::device::lidar::rplidar::{Measurement, RevolutionBuilder};
/// let m = |new_revolution, angle_q6| Measurement { new_revolution, angle_q6, distance_q2: 4, quality: 0 };
/// let mut b = RevolutionBuilder::default();
/// assert!(b.push(&m(false, 10)).is_none()); // partial: dropped
/// assert!(b.push(&m(true, 0)).is_none());
/// assert!(b.push(&m(false, 64)).is_none());
/// let rev = b.push(&m(true, 0)).unwrap();
/// assert_eq!(rev.len(), 2);
/// assert_eq!(b.partial_dropped(), 1);
/// ```
#[derive(Debug, Clone, Default)]
pub struct RevolutionBuilder {
    current: Vec<LidarSample>,
    started: bool,
    partial_dropped: u64,
}

impl RevolutionBuilder {
    /// Adds a measurement; returns the finished revolution when `m` starts a new one.
    pub fn push(&mut self, m: &Measurement) -> Option<Vec<LidarSample>> {
        if m.new_revolution {
            let done = self.started.then(|| std::mem::take(&mut self.current));
            self.started = true;
            self.current.push(m.to_sample());
            done
        } else {
            if self.started {
                self.current.push(m.to_sample());
            } else {
                self.partial_dropped += 1;
            }
            None
        }
    }

    /// Samples of the revolution in progress.
    pub fn in_progress(&self) -> &[LidarSample] {
        &self.current
    }

    /// Samples dropped before the first revolution start.
    pub fn partial_dropped(&self) -> u64 {
        self.partial_dropped
    }
}
