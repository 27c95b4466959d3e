//! LDROBOT LD06 / LD19 / STL-19P / STL-27L decoder and encoder: the 47-byte `0x54 0x2C`
//! packets with CRC-8 (`docs/protocols.md` §2). Sans-IO: bytes in, frames out.
//!
//! # Wire format (little-endian)
//!
//! Measurement packet, 47 bytes:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 1 | header `0x54` |
//! | 1 | 1 | VerLen `0x2C`: low 5 bits = 12 points, top 3 bits = packet type 1 |
//! | 2 | 2 | speed, degrees per second (3600 = 10 Hz) |
//! | 4 | 2 | start angle, hundredths of a degree, clockwise |
//! | 6 + 3i | 2 | distance of point i, mm (0 = no return) |
//! | 8 + 3i | 1 | intensity of point i |
//! | 42 | 2 | end angle (the last point's), hundredths of a degree |
//! | 44 | 2 | timestamp, ms, wraps at 30000 |
//! | 46 | 1 | CRC-8 of bytes 0..46 |
//!
//! Other packets of the same stream (the SDK's state machine): health `54 E0 err crc`
//! (4 bytes; 0x01 stall, 0x02 occluded, 0x03 both) and manufacturer information `54 0F`
//! speed u16, product version u16, serial high u32, serial low u32, hardware version u32,
//! firmware version u32, crc (23 bytes).
//!
//! CRC-8: MSB first, polynomial 0x4D, init 0, no reflection, no final XOR (the SDK's table;
//! check value "123456789" → 0xC3).
//!
//! Angles: point i is at start + i·step with step = ((end − start) mod 360°)/11, wrapping
//! through 360° (the SDK's `Parse`). Raw angles are clockwise seen from above; samples are
//! converted to our counter-clockwise convention by [`sample_from_raw`]. The protocol does
//! not mark revolutions: they are cut where the angle wraps
//! ([`super::revolution::RevolutionAssembler`]).
//!
//! VerLen leniency: real units send exactly 0x2C and the decoder requires it by default
//! (0x54 is common inside data, so the second sync byte matters). ArduPilot's simulator sets
//! only the low 5 bits (12) and leaves the top bits undefined;
//! [`LdConfig::any_packet_type`] accepts any VerLen whose low 5 bits are 12.
//!
//! ```
//! use railcal::device::lidar::Decoder;
//! use railcal::device::lidar::ldrobot::{LdDecoder, LdMessage, encode_frame};
//! use railcal::device::lidar::revolution::{Mounting, RevolutionAssembler};
//!
//! let mut bytes = vec![0x54, 0x54]; // Noise first: skipped and counted.
//! encode_frame(&LdMessage::Health { error_code: 0x01 }, &mut bytes);
//! let mut decoder = LdDecoder::new();
//! let mut frames = Vec::new();
//! decoder.feed(&bytes, &mut frames);
//! assert_eq!(frames[0].message, LdMessage::Health { error_code: 0x01 });
//! assert_eq!(decoder.stats().bytes_skipped, 2);
//! // Measurement frames go on to revolution assembly.
//! let mut assembler = RevolutionAssembler::new(Mounting::default());
//! let mut scans = Vec::new();
//! for f in &frames {
//!     assembler.push_frame(f, &mut scans);
//! }
//! assert!(scans.is_empty());
//! ```

use super::{Decoder, DecoderStats, LidarSample, ScanFrame, cw_centideg_to_ccw_deg};

/// Header byte.
pub const HEADER: u8 = 0x54;
/// VerLen byte of a measurement packet as real units send it.
pub const VER_LEN: u8 = 0x2C;
/// Second byte of a health packet.
pub const KIND_HEALTH: u8 = 0xE0;
/// Second byte of a manufacturer-information packet.
pub const KIND_INFO: u8 = 0x0F;
/// Points per measurement packet.
pub const POINTS: usize = 12;
/// Mask of the point count in VerLen.
pub const POINT_COUNT_MASK: u8 = 0x1F;
/// Size of a measurement packet.
pub const MEASUREMENT_LEN: usize = 47;
/// Size of a health packet.
pub const HEALTH_LEN: usize = 4;
/// Size of a manufacturer-information packet.
pub const INFO_LEN: usize = 23;
/// Hundredths of a degree in a turn.
pub const TURN_CDEG: u16 = 36000;
/// Timestamps wrap at this many milliseconds.
pub const TIMESTAMP_WRAP_MS: u16 = 30000;

/// One point as sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LdPoint {
    /// Distance, mm; 0 = no return.
    pub distance_mm: u16,
    /// Intensity (0–255).
    pub intensity: u8,
}

/// A measurement packet in wire units.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LdMeasurement {
    /// The VerLen byte (0x2C on real units).
    pub ver_len: u8,
    /// Rotation speed, degrees per second.
    pub speed_deg_per_s: u16,
    /// Angle of point 0, hundredths of a degree, clockwise.
    pub start_angle_cdeg: u16,
    /// The 12 points.
    pub points: [LdPoint; POINTS],
    /// Angle of point 11, hundredths of a degree, clockwise.
    pub end_angle_cdeg: u16,
    /// Device timestamp, ms (wraps at 30000).
    pub timestamp_ms: u16,
}

impl Default for LdMeasurement {
    fn default() -> Self {
        LdMeasurement {
            ver_len: VER_LEN,
            speed_deg_per_s: 0,
            start_angle_cdeg: 0,
            points: [LdPoint::default(); POINTS],
            end_angle_cdeg: 0,
            timestamp_ms: 0,
        }
    }
}

/// A manufacturer-information packet in wire units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LdInfo {
    /// Rotation speed, degrees per second.
    pub speed_deg_per_s: u16,
    /// Product version.
    pub product_version: u16,
    /// Serial number, high word.
    pub serial_high: u32,
    /// Serial number, low word.
    pub serial_low: u32,
    /// Hardware version.
    pub hardware_version: u32,
    /// Firmware version.
    pub firmware_version: u32,
}

/// A packet's message in wire units: what the encoder takes and the decoder recovers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LdMessage {
    /// 12 returns.
    Measurement(LdMeasurement),
    /// Health: 0x01 blocked/stall, 0x02 occluded, 0x03 both.
    Health {
        /// The error code.
        error_code: u8,
    },
    /// Manufacturer information.
    Info(LdInfo),
}

/// One accepted packet.
#[derive(Debug, Clone, PartialEq)]
pub struct LdFrame {
    /// The message in wire units.
    pub message: LdMessage,
    /// The measurement's returns in our convention (empty for other packets).
    pub samples: Vec<LidarSample>,
}

impl LdFrame {
    /// The reported rotation speed in revolutions per second (measurement and info
    /// packets).
    pub fn speed_hz(&self) -> Option<f64> {
        match &self.message {
            LdMessage::Measurement(m) => Some(f64::from(m.speed_deg_per_s) / 360.0),
            LdMessage::Info(i) => Some(f64::from(i.speed_deg_per_s) / 360.0),
            LdMessage::Health { .. } => None,
        }
    }

    /// The device timestamp of a measurement, ms (wraps at [`TIMESTAMP_WRAP_MS`]).
    pub fn timestamp_ms(&self) -> Option<u16> {
        match &self.message {
            LdMessage::Measurement(m) => Some(m.timestamp_ms),
            _ => None,
        }
    }
}

impl ScanFrame for LdFrame {
    fn samples(&self) -> &[LidarSample] {
        &self.samples
    }

    /// Always false: LDROBOT packets carry no revolution mark.
    fn starts_revolution(&self) -> bool {
        false
    }
}

/// The one conversion from wire units to a [`LidarSample`]: a clockwise angle in hundredths
/// of a degree (fractional after interpolation), a distance in mm and the intensity byte
/// become our counter-clockwise degrees in [0, 360), millimetres (0 stays 0 = invalid) and
/// intensity.
pub fn sample_from_raw(angle_cw_cdeg: f64, distance_mm: u16, intensity: u8) -> LidarSample {
    LidarSample {
        angle_deg: cw_centideg_to_ccw_deg(angle_cw_cdeg),
        range_mm: f64::from(distance_mm),
        intensity: f64::from(intensity),
    }
}

/// Clockwise angles of the 12 points in hundredths of a degree, in [0, 36000): start + i·step,
/// step = ((end − start) mod 36000)/11.
pub fn point_angles_cdeg(start_angle_cdeg: u16, end_angle_cdeg: u16) -> [f64; POINTS] {
    let turn = f64::from(TURN_CDEG);
    let start = f64::from(start_angle_cdeg % TURN_CDEG);
    let end = f64::from(end_angle_cdeg % TURN_CDEG);
    let step = (end - start).rem_euclid(turn) / (POINTS - 1) as f64;
    let mut angles = [0.0; POINTS];
    for (i, a) in angles.iter_mut().enumerate() {
        let raw = start + step * i as f64;
        *a = if raw >= turn { raw - turn } else { raw };
    }
    angles
}

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LdConfig {
    /// Accept a measurement whose VerLen has 12 in its low 5 bits whatever its top bits
    /// (ArduPilot's simulator). Default: false (exactly 0x2C, as real units send).
    pub any_packet_type: bool,
}

/// Where the decoder is in a packet; the bytes sit in the decoder's buffer, starting at the
/// candidate header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum State {
    /// Looking for [`HEADER`].
    #[default]
    Hunting,
    /// A header byte is first in the buffer; waiting for the kind byte after it.
    Kind,
    /// The kind byte names a packet of `len` bytes; waiting for all of them.
    Body {
        /// Total packet size including the CRC.
        len: usize,
    },
}

/// Streaming decoder for the LDROBOT family. See the module docs for the format.
#[derive(Debug, Clone, Default)]
pub struct LdDecoder {
    config: LdConfig,
    state: State,
    /// Bytes of an incomplete packet; its first byte is the candidate header.
    pending: Vec<u8>,
    stats: DecoderStats,
}

impl LdDecoder {
    /// A decoder with the default settings.
    pub fn new() -> Self {
        Self::default()
    }

    /// A decoder with these settings.
    pub fn with_config(config: LdConfig) -> Self {
        LdDecoder {
            config,
            ..Self::default()
        }
    }

    /// Packet size named by the byte after the header, if it names one.
    fn packet_len(&self, kind: u8) -> Option<usize> {
        match kind {
            VER_LEN => Some(MEASUREMENT_LEN),
            KIND_HEALTH => Some(HEALTH_LEN),
            KIND_INFO => Some(INFO_LEN),
            k if self.config.any_packet_type && k & POINT_COUNT_MASK == POINTS as u8 => {
                Some(MEASUREMENT_LEN)
            }
            _ => None,
        }
    }

    /// Runs the state machine over `data`, returning how many bytes were consumed (accepted
    /// or skipped); the rest is an incomplete packet starting at a header.
    fn process(&mut self, data: &[u8], out: &mut Vec<LdFrame>) -> usize {
        let mut pos = 0;
        loop {
            let Some(rest) = data.get(pos..) else {
                return data.len();
            };
            match self.state {
                State::Hunting => match super::skip_to_header(rest, HEADER, &mut self.stats) {
                    Some(skip) => {
                        pos += skip;
                        self.state = State::Kind;
                    }
                    None => return data.len(),
                },
                State::Kind => {
                    let Some(&kind) = rest.get(1) else {
                        return pos;
                    };
                    match self.packet_len(kind) {
                        Some(len) => self.state = State::Body { len },
                        None => {
                            // Not a packet start: skip the header byte, count nothing else.
                            self.stats.bytes_skipped += 1;
                            pos += 1;
                            self.state = State::Hunting;
                        }
                    }
                }
                State::Body { len } => {
                    let Some(packet) = rest.get(..len) else {
                        return pos;
                    };
                    match decode_packet(packet) {
                        Some(frame) => {
                            self.stats.frames_ok += 1;
                            out.push(frame);
                            pos += len;
                        }
                        None => {
                            self.stats.checksum_failures += 1;
                            self.stats.bytes_skipped += 1;
                            pos += 1;
                        }
                    }
                    self.state = State::Hunting;
                }
            }
        }
    }
}

impl Decoder for LdDecoder {
    type Frame = LdFrame;

    fn feed(&mut self, bytes: &[u8], out: &mut Vec<LdFrame>) {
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

/// Checks the CRC of a complete candidate packet and decodes it; `None` = bad CRC.
fn decode_packet(packet: &[u8]) -> Option<LdFrame> {
    let (body, crc) = packet.split_last_chunk::<1>()?;
    if crc8(body) != crc[0] {
        return None;
    }
    let message = match body {
        [_, ver_len, rest @ ..] if body.len() == MEASUREMENT_LEN - 1 => {
            LdMessage::Measurement(parse_measurement(*ver_len, rest)?)
        }
        [_, KIND_HEALTH, error_code] => LdMessage::Health {
            error_code: *error_code,
        },
        [_, KIND_INFO, rest @ ..] => LdMessage::Info(parse_info(rest)?),
        _ => return None,
    };
    let samples = match &message {
        LdMessage::Measurement(m) => {
            let angles = point_angles_cdeg(m.start_angle_cdeg, m.end_angle_cdeg);
            angles
                .iter()
                .zip(&m.points)
                .map(|(&a, p)| sample_from_raw(a, p.distance_mm, p.intensity))
                .collect()
        }
        _ => Vec::new(),
    };
    Some(LdFrame { message, samples })
}

/// Reads a little-endian u16 at `at`.
fn le16(bytes: &[u8], at: usize) -> Option<u16> {
    let b = bytes.get(at..at + 2)?;
    Some(u16::from_le_bytes(b.try_into().ok()?))
}

/// Reads a little-endian u32 at `at`.
fn le32(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at + 4)?;
    Some(u32::from_le_bytes(b.try_into().ok()?))
}

/// Parses the 44 measurement bytes after header and VerLen (CRC excluded).
fn parse_measurement(ver_len: u8, rest: &[u8]) -> Option<LdMeasurement> {
    let mut points = [LdPoint::default(); POINTS];
    let point_bytes = rest.get(4..4 + 3 * POINTS)?;
    for (p, raw) in points.iter_mut().zip(point_bytes.chunks_exact(3)) {
        if let [d_lo, d_hi, intensity] = raw {
            *p = LdPoint {
                distance_mm: u16::from_le_bytes([*d_lo, *d_hi]),
                intensity: *intensity,
            };
        }
    }
    let tail = 4 + 3 * POINTS;
    Some(LdMeasurement {
        ver_len,
        speed_deg_per_s: le16(rest, 0)?,
        start_angle_cdeg: le16(rest, 2)?,
        points,
        end_angle_cdeg: le16(rest, tail)?,
        timestamp_ms: le16(rest, tail + 2)?,
    })
}

/// Parses the 20 information bytes after header and kind (CRC excluded).
fn parse_info(rest: &[u8]) -> Option<LdInfo> {
    Some(LdInfo {
        speed_deg_per_s: le16(rest, 0)?,
        product_version: le16(rest, 2)?,
        serial_high: le32(rest, 4)?,
        serial_low: le32(rest, 8)?,
        hardware_version: le32(rest, 12)?,
        firmware_version: le32(rest, 16)?,
    })
}

/// CRC-8 table: MSB first, polynomial 0x4D (the LDROBOT SDK's `CrcTable`), built at compile
/// time.
pub const CRC8_TABLE: [u8; 256] = {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x4D
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

/// `CRC8_SLICES[k][x]` = T applied k + 1 times to x (T = [`CRC8_TABLE`]), for
/// slicing-by-4. T is linear over GF(2), so four steps `crc = T[crc ^ b]` over b0..b3 equal
/// T⁴[crc ^ b0] ^ T³[b1] ^ T²[b2] ^ T[b3]: one dependent lookup per four bytes instead of four.
const CRC8_SLICES: [[u8; 256]; 4] = {
    let mut slices = [CRC8_TABLE; 4];
    let mut k = 1;
    while k < 4 {
        let mut x = 0;
        while x < 256 {
            slices[k][x] = CRC8_TABLE[slices[k - 1][x] as usize];
            x += 1;
        }
        k += 1;
    }
    slices
};

/// CRC-8 of `bytes` as LDROBOT computes it: init 0, `crc = T[crc ^ byte]` (computed four
/// bytes at a time; same result).
pub fn crc8(bytes: &[u8]) -> u8 {
    let [t1, t2, t3, t4] = &CRC8_SLICES;
    let mut chunks = bytes.chunks_exact(4);
    let mut crc = 0u8;
    for c in &mut chunks {
        if let [b0, b1, b2, b3] = c {
            crc = t4[usize::from(crc ^ b0)]
                ^ t3[usize::from(*b1)]
                ^ t2[usize::from(*b2)]
                ^ t1[usize::from(*b3)];
        }
    }
    chunks
        .remainder()
        .iter()
        .fold(crc, |crc, &b| t1[usize::from(crc ^ b)])
}

/// CRC-8 one byte at a time, straight from the table (the reference for [`crc8`]).
pub fn crc8_bytewise(bytes: &[u8]) -> u8 {
    bytes
        .iter()
        .fold(0u8, |crc, &b| CRC8_TABLE[usize::from(crc ^ b)])
}

/// Appends one complete packet (header through CRC) for `message` to `out`. Pure: same input,
/// same bytes. A measurement's `ver_len` is written as given.
pub fn encode_frame(message: &LdMessage, out: &mut Vec<u8>) {
    let start = out.len();
    out.push(HEADER);
    match message {
        LdMessage::Measurement(m) => {
            out.push(m.ver_len);
            out.extend_from_slice(&m.speed_deg_per_s.to_le_bytes());
            out.extend_from_slice(&m.start_angle_cdeg.to_le_bytes());
            for p in &m.points {
                out.extend_from_slice(&p.distance_mm.to_le_bytes());
                out.push(p.intensity);
            }
            out.extend_from_slice(&m.end_angle_cdeg.to_le_bytes());
            out.extend_from_slice(&m.timestamp_ms.to_le_bytes());
        }
        LdMessage::Health { error_code } => {
            out.push(KIND_HEALTH);
            out.push(*error_code);
        }
        LdMessage::Info(i) => {
            out.push(KIND_INFO);
            out.extend_from_slice(&i.speed_deg_per_s.to_le_bytes());
            out.extend_from_slice(&i.product_version.to_le_bytes());
            out.extend_from_slice(&i.serial_high.to_le_bytes());
            out.extend_from_slice(&i.serial_low.to_le_bytes());
            out.extend_from_slice(&i.hardware_version.to_le_bytes());
            out.extend_from_slice(&i.firmware_version.to_le_bytes());
        }
    }
    let crc = crc8(out.get(start..).unwrap_or_default());
    out.push(crc);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc8_check_value() {
        assert_eq!(crc8(b"123456789"), 0xC3);
        assert_eq!(crc8_bytewise(b"123456789"), 0xC3);
    }

    #[test]
    fn sliced_crc8_equals_bytewise() {
        let data: Vec<u8> = (0..200u32).map(|i| (i * 73 + 11) as u8).collect();
        for len in 0..data.len() {
            assert_eq!(crc8(&data[..len]), crc8_bytewise(&data[..len]), "{len}");
        }
    }

    #[test]
    fn crc8_table_is_the_bitwise_crc() {
        for (x, &t) in CRC8_TABLE.iter().enumerate() {
            let mut crc = x as u8;
            for _ in 0..8 {
                crc = if crc & 0x80 != 0 {
                    (crc << 1) ^ 0x4D
                } else {
                    crc << 1
                };
            }
            assert_eq!(t, crc, "{x}");
        }
    }

    #[test]
    fn sample_conversion() {
        let s = sample_from_raw(32427.0, 224, 228);
        assert!((s.angle_deg - 35.73).abs() < 1e-9, "{}", s.angle_deg);
        assert_eq!(s.range_mm, 224.0);
        assert_eq!(s.intensity, 228.0);
        assert_eq!(sample_from_raw(0.0, 0, 0).angle_deg, 0.0);
    }

    #[test]
    fn angles_interpolate_and_wrap() {
        let a = point_angles_cdeg(32427, 33470);
        assert_eq!(a[0], 32427.0);
        assert!((a[11] - 33470.0).abs() < 1e-9);
        // Through 360°: 355.00° → 5.00° is a 10° span.
        let w = point_angles_cdeg(35500, 500);
        assert_eq!(w[0], 35500.0);
        assert!((w[11] - 500.0).abs() < 1e-9, "{}", w[11]);
        assert!(w.iter().all(|&x| (0.0..36000.0).contains(&x)));
        let crossing = w.windows(2).filter(|p| p[1] < p[0]).count();
        assert_eq!(crossing, 1);
    }

    #[test]
    fn lenient_ver_len() {
        let strict = LdDecoder::new();
        let lenient = LdDecoder::with_config(LdConfig {
            any_packet_type: true,
        });
        assert_eq!(strict.packet_len(0x0C), None);
        assert_eq!(lenient.packet_len(0x0C), Some(MEASUREMENT_LEN));
        assert_eq!(lenient.packet_len(0xEC), Some(MEASUREMENT_LEN));
        assert_eq!(lenient.packet_len(0x2D), None);
        assert_eq!(strict.packet_len(KIND_HEALTH), Some(HEALTH_LEN));
    }
}
