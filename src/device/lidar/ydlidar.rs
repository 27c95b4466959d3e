//! YDLIDAR X2 / X4 / T-mini family: the `AA 55` packets, sans-IO (decoder, encoder, the
//! start and stop commands, and an emulated device).
//!
//! Facts from `shared/docs/protocols.md` §4, which cites the YDLIDAR SDK
//! (`YDLIDAR/YDLidar-SDK`, `doc/YDLidar-SDK-Communication-Protocol.md`,
//! `core/common/ydlidar_protocol.h`, `src/YDlidarDriver.cpp`, `src/CYdLidar.cpp`,
//! `doc/Dataset.md`) and the X2 / X4 manuals.
//!
//! # Packet (little-endian)
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 2 | PH = 0x55AA (bytes `AA 55`) |
//! | 2 | 1 | CT: bit 0 = zero packet (first of a revolution, LSN = 1); in a zero packet, CT >> 1 = scan frequency in 0.1 Hz (0: not reported) |
//! | 3 | 1 | LSN: number of samples |
//! | 4 | 2 | FSA: first sample's angle, (FSA >> 1) / 64 ° (bit 0 is a check bit, 1) |
//! | 6 | 2 | LSA: last sample's angle, same coding |
//! | 8 | 2 | CS: check code |
//! | 10 | 2·LSN or 3·LSN | samples |
//!
//! Samples come in two variants, told apart by their check code (both are tried; the
//! decoder keeps to the one that passed last, as the SDK's automatic intensity switch does;
//! when both pass, as all-zero samples can, the one whose packet is followed by the next
//! header wins). To keep the decoder's output independent of how the stream is split into
//! reads, a packet is decided only once both readings are complete, and when both pass,
//! once the two bytes after the longer one have arrived: the last packet of a stream waits
//! for them, and [`YdDecoder::finish`] decides it at a recording's end):
//!
//! - **plain** (X2, X4): 2 bytes, the distance in 1/4 mm (`Si / 4`);
//! - **intensity** (T-mini): 3 bytes S0 S1 S2, intensity = `((S1 & 3) << 8) | S0`,
//!   distance = `((S2 << 8) | S1) >> 2` mm. (The SDK reads the T-mini's intensity as the
//!   8-bit S0 and the two low bits of S1 as a flag; the distance is the same.)
//!
//! Check code: the 16-bit XOR of the words PH, FSA, every sample (intensity variant: S0 on
//! its own, then the word S1 S2), `LSN << 8 | CT` and LSA; CS itself is left out.
//!
//! # Angles
//!
//! Sample i of n is at `FSA + i · diff / (n − 1)` with `diff = LSA − FSA` (+360° when
//! negative), in the vendor's clockwise sense. Triangulation models (X2, X4) then add the
//! SDK's correction `atan(21.8 · (155.3 − d) / (155.3 · d))` (degrees; none when d = 0);
//! the T-mini does not (`YDlidarDriver.cpp` `parsePoints` skips it for T-mini). By default
//! ([`AngleCorrection::ByVariant`]) the correction goes with plain samples and not with
//! intensity samples, which is how these three models pair up.
//! Then θ_ours = (360° − θ_vendor) mod 360 (the SDK's `inverted` option turns the raw
//! clockwise angle into a counter-clockwise one the same way: `2π − angle`, `CYdLidar.cpp`).
//!
//! # Other bytes on the line
//!
//! A response descriptor `A5 5A len:30 mode:2 type` (7 bytes, as RPLIDAR's) answers the
//! commands: type 0x81 the scan start (also printed once at power-up by the X2, after its
//! device info), 0x04 device info (20 bytes: model, firmware minor, firmware major,
//! hardware, serial\[16\]), 0x06 health (3 bytes). The decoder recognises them between
//! packets ([`YdMessage`]).
//!
//! # Commands (`A5 cmd`, no payload, no checksum)
//!
//! `A5 60` scan, `A5 65` stop, `A5 90` device info, `A5 92` health (the SDK's code; the X4
//! manual says 0x91), `A5 80` restart. The X4 is idle at power-on and needs `A5 60`; the X2
//! streams by itself. Motor: the SDK asserts DTR to run the motor and clears it to stop
//! (the opposite of the RPLIDAR A1).
//!
//! ```
//! use railcal::device::lidar::Decoder;
//! use railcal::device::lidar::ydlidar::{YdDecoder, YdMessage};
//! // The zero packet of the SDK's protocol document.
//! let bytes = [0xAA, 0x55, 0x01, 0x01, 0x53, 0xAE, 0x53, 0xAE, 0xAB, 0x54, 0x00, 0x00];
//! let mut d = YdDecoder::new();
//! let mut frames = Vec::new();
//! d.feed(&bytes, &mut frames);
//! // Alone, the packet waits: it might still be the start of a longer intensity packet.
//! assert!(frames.is_empty());
//! d.finish(&mut frames); // the end of the recording decides it
//! let YdMessage::Packet(p) = &frames[0].message else { panic!() };
//! assert!(p.is_zero_packet());
//! assert!((p.first_angle_deg() - 348.640625).abs() < 1e-12);
//! ```

use super::{Decoder, DecoderStats, LidarSample, ScanFrame, normalize_deg};

/// First packet byte.
pub const PH_1: u8 = 0xAA;
/// Second packet byte.
pub const PH_2: u8 = 0x55;
/// The packet header as a little-endian word.
pub const PH: u16 = 0x55AA;
/// Bytes before the samples.
pub const HEADER_LEN: usize = 10;
/// CT bit 0: zero packet (start of a revolution).
pub const CT_ZERO_PACKET: u8 = 0x01;
/// First descriptor byte.
pub const DESCRIPTOR_SYNC_1: u8 = 0xA5;
/// Second descriptor byte.
pub const DESCRIPTOR_SYNC_2: u8 = 0x5A;
/// Descriptor size.
pub const DESCRIPTOR_LEN: usize = 7;
/// Descriptor answer type of the scan start.
pub const ANS_TYPE_SCAN: u8 = 0x81;
/// Descriptor answer type of the device info.
pub const ANS_TYPE_INFO: u8 = 0x04;
/// Descriptor answer type of the health.
pub const ANS_TYPE_HEALTH: u8 = 0x06;
/// Device-info payload size.
pub const INFO_LEN: usize = 20;
/// Health payload size.
pub const HEALTH_LEN: usize = 3;
/// Command sync byte.
pub const CMD_SYNC: u8 = 0xA5;
/// Start scanning.
pub const CMD_SCAN: u8 = 0x60;
/// Stop scanning.
pub const CMD_STOP: u8 = 0x65;
/// Ask for the device info.
pub const CMD_GET_INFO: u8 = 0x90;
/// Ask for the health (YD-SDK `LIDAR_CMD_GET_DEVICE_HEALTH`).
pub const CMD_GET_HEALTH: u8 = 0x92;
/// Ask for the health as the X4 manual names it.
pub const CMD_GET_HEALTH_X4: u8 = 0x91;
/// Restart.
pub const CMD_RESTART: u8 = 0x80;
/// The triangulation correction's constants (YD-SDK protocol document, "Second-level
/// analysis"): atan(K1 · (K2 − d) / (K2 · d)).
const TRI_K1: f64 = 21.8;
const TRI_K2: f64 = 155.3;

/// How samples are coded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SampleWidth {
    /// 2 bytes, distance in 1/4 mm (X2, X4).
    #[default]
    Plain,
    /// 3 bytes with a 10-bit intensity (T-mini).
    Intensity,
}

impl SampleWidth {
    /// Bytes per sample.
    pub fn bytes(self) -> usize {
        match self {
            Self::Plain => 2,
            Self::Intensity => 3,
        }
    }

    fn other(self) -> Self {
        match self {
            Self::Plain => Self::Intensity,
            Self::Intensity => Self::Plain,
        }
    }
}

/// Whether the triangulation angle correction is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AngleCorrection {
    /// With plain samples (X2, X4), not with intensity samples (T-mini).
    #[default]
    ByVariant,
    /// Always.
    Always,
    /// Never (time-of-flight models).
    Never,
}

/// One sample as sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct YdRawSample {
    /// Distance in 1/4 mm (plain) or mm (intensity: already shifted); see [`YdPacket`].
    pub distance_q2: u16,
    /// Intensity (0 for plain samples).
    pub intensity: u16,
}

/// A packet in wire units.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct YdPacket {
    /// CT byte.
    pub ct: u8,
    /// FSA word (angle and check bit).
    pub fsa: u16,
    /// LSA word.
    pub lsa: u16,
    /// How the samples were coded.
    pub width: SampleWidth,
    /// Samples: `distance_q2` is the distance in 1/4 mm for both variants (the intensity
    /// variant's mm are stored × 4).
    pub samples: Vec<YdRawSample>,
}

impl YdPacket {
    /// Whether this is a zero packet (first of a revolution).
    pub fn is_zero_packet(&self) -> bool {
        self.ct & CT_ZERO_PACKET != 0
    }

    /// Scan frequency reported by a zero packet, Hz (`None` when not reported).
    pub fn scan_frequency_hz(&self) -> Option<f64> {
        (self.is_zero_packet() && self.ct >> 1 != 0).then(|| f64::from(self.ct >> 1) / 10.0)
    }

    /// The first sample's vendor angle, degrees: (FSA >> 1) / 64.
    pub fn first_angle_deg(&self) -> f64 {
        f64::from(self.fsa >> 1) / 64.0
    }

    /// The last sample's vendor angle, degrees.
    pub fn last_angle_deg(&self) -> f64 {
        f64::from(self.lsa >> 1) / 64.0
    }

    /// Vendor (clockwise) angles of the samples before any correction, degrees in [0, 360).
    pub fn raw_angles_deg(&self) -> Vec<f64> {
        let n = self.samples.len();
        let first = self.first_angle_deg();
        let mut diff = self.last_angle_deg() - first;
        if diff < 0.0 {
            diff += 360.0;
        }
        (0..n)
            .map(|i| {
                let a = if n > 1 {
                    first + diff * i as f64 / (n - 1) as f64
                } else {
                    first
                };
                normalize_deg(a)
            })
            .collect()
    }

    /// The samples in our convention, with the angle correction if `corrected`.
    pub fn to_samples(&self, corrected: bool) -> Vec<LidarSample> {
        self.raw_angles_deg()
            .iter()
            .zip(&self.samples)
            .map(|(&raw, s)| sample_from_raw(raw, s.distance_q2, s.intensity, corrected))
            .collect()
    }
}

/// The triangulation angle correction for a distance in mm, degrees (0 for no return).
///
/// ```
/// use railcal::device::lidar::ydlidar::triangulation_correction_deg;
/// // The SDK document's example: -6.7622° at 1000 mm, -7.8374° at 8000 mm.
/// assert!((triangulation_correction_deg(1000.0) + 6.7622).abs() < 1e-4);
/// assert!((triangulation_correction_deg(8000.0) + 7.8374).abs() < 1e-4);
/// assert_eq!(triangulation_correction_deg(0.0), 0.0);
/// ```
pub fn triangulation_correction_deg(distance_mm: f64) -> f64 {
    if distance_mm > 0.0 {
        (TRI_K1 * (TRI_K2 - distance_mm) / (TRI_K2 * distance_mm))
            .atan()
            .to_degrees()
    } else {
        0.0
    }
}

/// The one conversion from wire units to a [`LidarSample`]: the raw clockwise angle in
/// degrees, the distance in 1/4 mm and the intensity; the triangulation correction when
/// `corrected`; then mirrored into our counter-clockwise convention.
pub fn sample_from_raw(
    raw_angle_deg: f64,
    distance_q2: u16,
    intensity: u16,
    corrected: bool,
) -> LidarSample {
    let range_mm = f64::from(distance_q2) / 4.0;
    let vendor = if corrected {
        raw_angle_deg + triangulation_correction_deg(range_mm)
    } else {
        raw_angle_deg
    };
    LidarSample {
        angle_deg: normalize_deg(-vendor),
        range_mm,
        intensity: f64::from(intensity),
    }
}

/// Device info: the same 20-byte layout as RPLIDAR's (model, firmware minor and major,
/// hardware, serial), so the same type. YDLIDAR model codes: 6 for the X4 and X2 in the
/// SDK's table, 150–152 for the T-mini family (`doc/Dataset.md`).
pub use super::rplidar::DeviceInfo as YdDeviceInfo;

/// What one accepted frame holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum YdMessage {
    /// A measurement packet.
    Packet(YdPacket),
    /// The scan-start descriptor `A5 5A .. 81`.
    ScanStarted,
    /// Device info.
    Info(YdDeviceInfo),
    /// Health: status (0 good) and error code.
    Health {
        /// Status byte.
        status: u8,
        /// Error code.
        error_code: u16,
    },
}

/// One accepted frame.
#[derive(Debug, Clone, PartialEq)]
pub struct YdFrame {
    /// The message.
    pub message: YdMessage,
    /// The packet's returns in our convention (empty for other messages).
    pub samples: Vec<LidarSample>,
}

impl ScanFrame for YdFrame {
    fn samples(&self) -> &[LidarSample] {
        &self.samples
    }

    /// True for a zero packet.
    fn starts_revolution(&self) -> bool {
        matches!(&self.message, YdMessage::Packet(p) if p.is_zero_packet())
    }
}

/// Streaming decoder for the YDLIDAR `AA 55` family. See the module docs.
#[derive(Debug, Clone, Default)]
pub struct YdDecoder {
    width: SampleWidth,
    correction: AngleCorrection,
    pending: Vec<u8>,
    stats: DecoderStats,
    /// Set by [`YdDecoder::finish`] while it decides what is held: no more bytes will come.
    at_end: bool,
}

impl YdDecoder {
    /// Ends the stream (a recording's end): decides the packets still held for want of the
    /// bytes after them. No more bytes will come, so a reading that would need them fails.
    /// What is left is a genuinely incomplete tail.
    pub fn finish(&mut self, out: &mut Vec<YdFrame>) {
        self.at_end = true;
        let pending = std::mem::take(&mut self.pending);
        let used = self.process(&pending, out);
        self.pending = pending.get(used..).unwrap_or_default().to_vec();
        self.at_end = false;
    }

    /// A decoder trying plain samples first, correcting angles by variant.
    pub fn new() -> Self {
        Self::default()
    }

    /// The angle correction rule. Default: [`AngleCorrection::ByVariant`].
    pub fn with_angle_correction(mut self, correction: AngleCorrection) -> Self {
        self.correction = correction;
        self
    }

    /// The sample variant of the last accepted packet (plain before any).
    pub fn sample_width(&self) -> SampleWidth {
        self.width
    }

    fn corrected(&self, width: SampleWidth) -> bool {
        match self.correction {
            AngleCorrection::ByVariant => width == SampleWidth::Plain,
            AngleCorrection::Always => true,
            AngleCorrection::Never => false,
        }
    }

    /// Runs over `data`; returns how many bytes were consumed.
    fn process(&mut self, data: &[u8], out: &mut Vec<YdFrame>) -> usize {
        let mut pos = 0;
        loop {
            let Some(rest) = data.get(pos..) else {
                return data.len();
            };
            let Some(start) = rest
                .iter()
                .position(|&b| b == PH_1 || b == DESCRIPTOR_SYNC_1)
            else {
                self.stats.bytes_skipped += rest.len() as u64;
                return data.len();
            };
            self.stats.bytes_skipped += start as u64;
            pos += start;
            let rest = data.get(pos..).unwrap_or_default();
            match self.try_frame(rest) {
                Try::Frame(frame, used) => {
                    self.stats.frames_ok += 1;
                    out.push(frame);
                    pos += used;
                }
                Try::NeedMore => return pos,
                Try::NotAFrame => {
                    self.stats.bytes_skipped += 1;
                    pos += 1;
                }
                Try::BadCheck => {
                    self.stats.checksum_failures += 1;
                    self.stats.bytes_skipped += 1;
                    pos += 1;
                }
            }
        }
    }

    /// Tries a frame at the start of `b` (which starts with a sync byte).
    fn try_frame(&mut self, b: &[u8]) -> Try {
        match b {
            [PH_1] | [DESCRIPTOR_SYNC_1] => Try::NeedMore,
            [PH_1, PH_2, ..] => self.try_packet(b),
            [DESCRIPTOR_SYNC_1, DESCRIPTOR_SYNC_2, ..] => try_descriptor(b),
            _ => Try::NotAFrame,
        }
    }

    fn try_packet(&mut self, b: &[u8]) -> Try {
        let Some(&lsn) = b.get(3) else {
            return Try::NeedMore;
        };
        if lsn == 0 {
            return Try::NotAFrame;
        }
        let locked = self.width;
        let other = locked.other();
        let here = packet_in(b, lsn, locked);
        let there = packet_in(b, lsn, other);
        // The choice may only look at bytes both readings have (and the two after the
        // longer one), or it would depend on how far the current read happens to reach:
        // a reading that passes waits while the other is still incomplete.
        let lookahead = packet_len(lsn, locked).max(packet_len(lsn, other)) + 2;
        let width = match (&here, &there) {
            // Both pass (structured data such as all-zero samples can): the variant whose
            // packet is followed by the next frame's header wins; otherwise the last one.
            (Candidate::Passes(_), Candidate::Passes(_)) => {
                if b.len() < lookahead && !self.at_end {
                    return Try::NeedMore;
                }
                if !followed_by_header(b, lsn, locked) && followed_by_header(b, lsn, other) {
                    other
                } else {
                    locked
                }
            }
            // At the end of a stream the reading that needs more bytes never gets them.
            (Candidate::Passes(_), Candidate::Incomplete) if self.at_end => locked,
            (Candidate::Incomplete, Candidate::Passes(_)) if self.at_end => other,
            (Candidate::Incomplete, _) | (_, Candidate::Incomplete) => return Try::NeedMore,
            (Candidate::Passes(_), Candidate::Fails) => locked,
            (Candidate::Fails, Candidate::Passes(_)) => other,
            (Candidate::Fails, Candidate::Fails) => return Try::BadCheck,
        };
        let chosen = if width == locked { here } else { there };
        let Candidate::Passes(p) = chosen else {
            return Try::BadCheck;
        };
        self.width = width;
        let samples = p.to_samples(self.corrected(width));
        let len = packet_len(lsn, width);
        Try::Frame(
            YdFrame {
                message: YdMessage::Packet(p),
                samples,
            },
            len,
        )
    }
}

/// A packet's size with `lsn` samples of `width`.
fn packet_len(lsn: u8, width: SampleWidth) -> usize {
    HEADER_LEN + usize::from(lsn) * width.bytes()
}

/// The packet at the start of `b` read as `width`.
enum Candidate {
    Passes(YdPacket),
    Fails,
    Incomplete,
}

fn packet_in(b: &[u8], lsn: u8, width: SampleWidth) -> Candidate {
    match b.get(..packet_len(lsn, width)) {
        None => Candidate::Incomplete,
        Some(packet) => parse_packet(packet, width).map_or(Candidate::Fails, Candidate::Passes),
    }
}

/// Whether the bytes after the packet read as `width` start with a packet or descriptor
/// header.
fn followed_by_header(b: &[u8], lsn: u8, width: SampleWidth) -> bool {
    let at = packet_len(lsn, width);
    matches!(
        b.get(at..at + 2),
        Some([PH_1, PH_2] | [DESCRIPTOR_SYNC_1, DESCRIPTOR_SYNC_2])
    )
}

enum Try {
    Frame(YdFrame, usize),
    NeedMore,
    NotAFrame,
    BadCheck,
}

/// A response descriptor (and its payload for info and health) at the start of `b`.
fn try_descriptor(b: &[u8]) -> Try {
    let Some(d) = b.first_chunk::<DESCRIPTOR_LEN>() else {
        return Try::NeedMore;
    };
    let [_, _, l0, l1, l2, l3, kind] = *d;
    let length = (u32::from_le_bytes([l0, l1, l2, l3]) & 0x3FFF_FFFF) as usize;
    let frame = |message| YdFrame {
        message,
        samples: Vec::new(),
    };
    match kind {
        // Lenient on the length: one unit reports a scan descriptor with an odd one.
        ANS_TYPE_SCAN => Try::Frame(frame(YdMessage::ScanStarted), DESCRIPTOR_LEN),
        ANS_TYPE_INFO if length == INFO_LEN => match b
            .get(DESCRIPTOR_LEN..DESCRIPTOR_LEN + INFO_LEN)
            .and_then(|p| <[u8; INFO_LEN]>::try_from(p).ok())
        {
            Some(p) => Try::Frame(
                frame(YdMessage::Info(YdDeviceInfo::parse(p))),
                DESCRIPTOR_LEN + INFO_LEN,
            ),
            None => Try::NeedMore,
        },
        ANS_TYPE_HEALTH if length == HEALTH_LEN => {
            match b.get(DESCRIPTOR_LEN..DESCRIPTOR_LEN + HEALTH_LEN) {
                Some(&[status, e0, e1]) => Try::Frame(
                    frame(YdMessage::Health {
                        status,
                        error_code: u16::from_le_bytes([e0, e1]),
                    }),
                    DESCRIPTOR_LEN + HEALTH_LEN,
                ),
                _ => Try::NeedMore,
            }
        }
        _ => Try::NotAFrame,
    }
}

fn le16(b: &[u8], at: usize) -> u16 {
    b.get(at..at + 2)
        .map_or(0, |w| u16::from_le_bytes([w[0], w[1]]))
}

/// The check code of a complete packet in `width` (module docs).
pub fn check_code(packet: &[u8], width: SampleWidth) -> u16 {
    let mut cs = le16(packet, 0) ^ le16(packet, 2) ^ le16(packet, 4) ^ le16(packet, 6);
    let body = packet.get(HEADER_LEN..).unwrap_or_default();
    match width {
        SampleWidth::Plain => {
            for w in body.chunks_exact(2) {
                cs ^= u16::from_le_bytes([w[0], w[1]]);
            }
        }
        SampleWidth::Intensity => {
            for s in body.chunks_exact(3) {
                cs ^= u16::from(s[0]) ^ u16::from_le_bytes([s[1], s[2]]);
            }
        }
    }
    cs
}

/// Checks and parses a complete packet in `width`; `None` when its check code fails.
fn parse_packet(packet: &[u8], width: SampleWidth) -> Option<YdPacket> {
    if check_code(packet, width) != le16(packet, 8) {
        return None;
    }
    let ct = *packet.get(2)?;
    let body = packet.get(HEADER_LEN..)?;
    let samples = match width {
        SampleWidth::Plain => body
            .chunks_exact(2)
            .map(|w| YdRawSample {
                distance_q2: u16::from_le_bytes([w[0], w[1]]),
                intensity: 0,
            })
            .collect(),
        SampleWidth::Intensity => body
            .chunks_exact(3)
            .map(|s| {
                let word = u16::from_le_bytes([s[1], s[2]]);
                YdRawSample {
                    // (word >> 2) mm, kept in 1/4 mm like the plain variant.
                    distance_q2: word & 0xFFFC,
                    intensity: (u16::from(s[1] & 3) << 8) | u16::from(s[0]),
                }
            })
            .collect(),
    };
    Some(YdPacket {
        ct,
        fsa: le16(packet, 4),
        lsa: le16(packet, 6),
        width,
        samples,
    })
}

impl Decoder for YdDecoder {
    type Frame = YdFrame;

    fn feed(&mut self, bytes: &[u8], out: &mut Vec<YdFrame>) {
        let mut pending = std::mem::take(&mut self.pending);
        super::feed_buffered(&mut pending, bytes, |b| self.process(b, out));
        self.pending = pending;
    }

    fn stats(&self) -> DecoderStats {
        self.stats
    }

    fn buffered_len(&self) -> usize {
        self.pending.len()
    }
}

/// Appends the wire bytes of `p` (check code computed) to `out`. Intensity samples store
/// their distance as `distance_q2 & 0xFFFC` with the intensity's top two bits in the low
/// bits, as the device sends them.
pub fn encode_packet(p: &YdPacket, out: &mut Vec<u8>) {
    let start = out.len();
    out.extend_from_slice(&[PH_1, PH_2, p.ct, p.samples.len().min(255) as u8]);
    out.extend_from_slice(&p.fsa.to_le_bytes());
    out.extend_from_slice(&p.lsa.to_le_bytes());
    out.extend_from_slice(&[0, 0]);
    for s in p.samples.iter().take(255) {
        match p.width {
            SampleWidth::Plain => out.extend_from_slice(&s.distance_q2.to_le_bytes()),
            SampleWidth::Intensity => {
                let word = (s.distance_q2 & 0xFFFC) | ((s.intensity >> 8) & 3);
                out.push(s.intensity as u8);
                out.extend_from_slice(&word.to_le_bytes());
            }
        }
    }
    let packet = out.get(start..).unwrap_or_default();
    let cs = check_code(packet, p.width);
    if let Some(dst) = out.get_mut(start + 8..start + 10) {
        dst.copy_from_slice(&cs.to_le_bytes());
    }
}

/// A vendor angle in degrees as an FSA/LSA word: (round(angle · 64) << 1) | 1, wrapped.
pub fn angle_word(vendor_deg: f64) -> u16 {
    let q6 = if vendor_deg.is_finite() {
        ((vendor_deg.rem_euclid(360.0) * 64.0).round() as u32) % (360 * 64)
    } else {
        0
    };
    ((q6 << 1) | 1) as u16
}

/// The bytes that ask for the device info: `A5 90` (answered while idle; an X2 that
/// streams by itself ignores it, and prints its info only at power-up).
pub fn info_command() -> [u8; 2] {
    [CMD_SYNC, CMD_GET_INFO]
}

/// The firmware version as the YDLIDAR SDK prints it, "major.minor" (`1.3`).
pub fn firmware_text(info: &YdDeviceInfo) -> String {
    format!("{}.{}", info.firmware_major, info.firmware_minor)
}

/// The serial number as the YDLIDAR SDK prints it: each byte in hex without padding
/// (`%01X`); the units' bytes are the digits 0-9, so this reads as the number on the label
/// (`2020080400011111`).
pub fn serial_text(info: &YdDeviceInfo) -> String {
    info.serial.iter().map(|b| format!("{b:X}")).collect()
}

/// The bytes that start a scan: `A5 60` (an X2 that streams by itself ignores it).
pub fn start_command() -> [u8; 2] {
    [CMD_SYNC, CMD_SCAN]
}

/// The bytes that stop a scan: `A5 65`.
pub fn stop_command() -> [u8; 2] {
    [CMD_SYNC, CMD_STOP]
}

/// Which YDLIDAR an [`YdEmulator`] plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum YdModel {
    /// X2: streams at power-on (prints its info and the scan descriptor first), plain
    /// samples, triangulation angles.
    X2,
    /// X4: idle until `A5 60`, plain samples, triangulation angles.
    X4,
    /// T-mini: idle until `A5 60`, intensity samples, no angle correction.
    TMini,
}

impl YdModel {
    /// The sample variant it sends.
    pub fn width(self) -> SampleWidth {
        match self {
            Self::X2 | Self::X4 => SampleWidth::Plain,
            Self::TMini => SampleWidth::Intensity,
        }
    }
}

/// A sans-IO YDLIDAR: consumes command bytes, produces the line's bytes.
///
/// | command | effect |
/// |---|---|
/// | `A5 60` | scan descriptor `A5 5A 05 00 00 40 81`, then packets for each pushed revolution |
/// | `A5 65` | stop |
/// | `A5 90` | device info (`A5 5A 14 00 00 00 04` + 20 bytes), only while idle |
/// | `A5 91` / `A5 92` | health good (`A5 5A 03 00 00 00 06 00 00 00`), only while idle |
///
/// The X2 starts scanning at construction, after writing its info and the descriptor.
/// A revolution (in our convention) becomes a zero packet (CT = 1 | frequency·10 << 1,
/// the revolution's first sample) and packets of [`YdEmulator::with_packet_samples`]
/// samples. Within a packet the device's raw angles are evenly spaced: each packet's
/// FSA/LSA are the raw angles of its first and last samples (for triangulation models,
/// the vendor angle minus the correction at that distance), so decoded angles are exact
/// when the raw angles are evenly spaced and otherwise off by the correction's variation
/// inside the packet. Ranges are sent to 1/4 mm (plain) or 1 mm (intensity).
#[derive(Debug, Clone)]
pub struct YdEmulator {
    model: YdModel,
    info: YdDeviceInfo,
    packet_samples: usize,
    frequency_tenths_hz: u8,
    scanning: bool,
    rx: Vec<u8>,
    out: Vec<u8>,
    received: Vec<u8>,
}

impl YdEmulator {
    /// An emulated `model` with 40 samples per packet reporting 7.0 Hz.
    pub fn new(model: YdModel) -> Self {
        let mut e = Self {
            model,
            info: YdDeviceInfo {
                model: if model == YdModel::TMini { 151 } else { 6 },
                firmware_minor: 2,
                firmware_major: 1,
                hardware: 1,
                serial: [0x20; 16],
            },
            packet_samples: 40,
            frequency_tenths_hz: 70,
            scanning: false,
            rx: Vec::new(),
            out: Vec::new(),
            received: Vec::new(),
        };
        if model == YdModel::X2 {
            e.write_info();
            e.start();
        }
        e
    }

    /// Samples per (non-zero) packet, 1..=255. Default: 40.
    pub fn with_packet_samples(mut self, n: usize) -> Self {
        self.packet_samples = n.clamp(1, 255);
        self
    }

    /// Whether it is streaming.
    pub fn is_scanning(&self) -> bool {
        self.scanning
    }

    /// Command bytes received (`cmd` of each `A5 cmd`), in order.
    pub fn received(&self) -> &[u8] {
        &self.received
    }

    fn write_info(&mut self) {
        self.out.extend_from_slice(&[
            DESCRIPTOR_SYNC_1,
            DESCRIPTOR_SYNC_2,
            0x14,
            0,
            0,
            0,
            ANS_TYPE_INFO,
        ]);
        self.out.extend_from_slice(&self.info.encode());
    }

    fn start(&mut self) {
        self.out.extend_from_slice(&[
            DESCRIPTOR_SYNC_1,
            DESCRIPTOR_SYNC_2,
            0x05,
            0,
            0,
            0x40,
            ANS_TYPE_SCAN,
        ]);
        self.scanning = true;
    }

    /// Consumes command bytes from the host.
    pub fn receive(&mut self, bytes: &[u8]) {
        self.rx.extend_from_slice(bytes);
        let mut pos = 0;
        while let Some(rest) = self.rx.get(pos..) {
            let Some(at) = rest.iter().position(|&b| b == CMD_SYNC) else {
                pos = self.rx.len();
                break;
            };
            let Some(&cmd) = rest.get(at + 1) else {
                pos += at;
                break;
            };
            pos += at + 2;
            self.received.push(cmd);
            match cmd {
                CMD_SCAN => self.start(),
                CMD_STOP => self.scanning = false,
                CMD_GET_INFO if !self.scanning => self.write_info(),
                CMD_GET_HEALTH | CMD_GET_HEALTH_X4 if !self.scanning => {
                    self.out.extend_from_slice(&[
                        DESCRIPTOR_SYNC_1,
                        DESCRIPTOR_SYNC_2,
                        0x03,
                        0,
                        0,
                        0,
                        ANS_TYPE_HEALTH,
                        0,
                        0,
                        0,
                    ]);
                }
                _ => {}
            }
        }
        self.rx.drain(..pos.min(self.rx.len()));
    }

    /// Streams one revolution (our convention) while scanning; returns whether it was taken.
    pub fn push_revolution(&mut self, samples: &[LidarSample]) -> bool {
        if !self.scanning || samples.is_empty() {
            return false;
        }
        let width = self.model.width();
        let corrected = width == SampleWidth::Plain;
        // Device order: vendor clockwise angle ascending; each with its raw angle.
        let mut device: Vec<(f64, f64, YdRawSample)> = samples
            .iter()
            .map(|s| {
                let vendor = (360.0 - s.angle_deg).rem_euclid(360.0);
                let raw = encode_sample(s, width);
                let correction = if corrected {
                    triangulation_correction_deg(f64::from(raw.distance_q2) / 4.0)
                } else {
                    0.0
                };
                (vendor, vendor - correction, raw)
            })
            .collect();
        device.sort_by(|a, b| a.0.total_cmp(&b.0));
        let device: Vec<(f64, YdRawSample)> = device.into_iter().map(|(_, r, s)| (r, s)).collect();
        let (first_raw, first) = device[0];
        let zero = YdPacket {
            ct: CT_ZERO_PACKET | (self.frequency_tenths_hz.min(127) << 1),
            fsa: angle_word(first_raw),
            lsa: angle_word(first_raw),
            width,
            samples: vec![first],
        };
        encode_packet(&zero, &mut self.out);
        for chunk in device
            .get(1..)
            .unwrap_or_default()
            .chunks(self.packet_samples)
        {
            let (Some(&(a, _)), Some(&(b, _))) = (chunk.first(), chunk.last()) else {
                continue;
            };
            let p = YdPacket {
                ct: 0,
                fsa: angle_word(a),
                lsa: angle_word(b),
                width,
                samples: chunk.iter().map(|&(_, s)| s).collect(),
            };
            encode_packet(&p, &mut self.out);
        }
        true
    }

    /// Takes the produced bytes.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }
}

/// A sample in wire units for `width`: ranges beyond the field (or not finite) are 0.
fn encode_sample(s: &LidarSample, width: SampleWidth) -> YdRawSample {
    let (q2, max) = match width {
        SampleWidth::Plain => ((s.range_mm * 4.0).round(), f64::from(u16::MAX)),
        SampleWidth::Intensity => (s.range_mm.round() * 4.0, f64::from(u16::MAX >> 2) * 4.0),
    };
    let distance_q2 = if (0.0..=max).contains(&q2) {
        q2 as u16
    } else {
        0
    };
    let intensity = if width == SampleWidth::Intensity && s.intensity.is_finite() {
        s.intensity.round().clamp(0.0, 1023.0) as u16
    } else {
        0
    };
    YdRawSample {
        distance_q2,
        intensity,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sdk_zero_packet_check_code() {
        let b = [
            0xAA, 0x55, 0x01, 0x01, 0x53, 0xAE, 0x53, 0xAE, 0xAB, 0x54, 0x00, 0x00,
        ];
        assert_eq!(check_code(&b, SampleWidth::Plain), 0x54AB);
    }

    #[test]
    fn device_info_reads_as_the_sdk_prints_it() {
        // The SDK README's S2Pro: "Firmware version: 1.3", "Serial: 2020080400011111".
        let mut payload = [0u8; INFO_LEN];
        payload[..4].copy_from_slice(&[4, 3, 1, 3]);
        for (b, d) in payload[4..].iter_mut().zip(b"2020080400011111") {
            *b = d - b'0';
        }
        let info = YdDeviceInfo::parse(payload);
        assert_eq!(firmware_text(&info), "1.3");
        assert_eq!(serial_text(&info), "2020080400011111");
        assert_eq!(info_command(), [0xA5, 0x90]);
    }

    #[test]
    fn angle_word_round_trips() {
        for q6 in (0..360 * 64).step_by(7) {
            let deg = f64::from(q6) / 64.0;
            let w = angle_word(deg);
            assert_eq!(w & 1, 1);
            assert_eq!(f64::from(w >> 1) / 64.0, deg);
        }
    }
}
