//! 3irobotix Delta-2A / 2B / 2D / 2G (and 1A) decoder and encoder: the simplex
//! "0xAA … 0x61 0xAD" stream (`docs/protocols.md` §1). Sans-IO: bytes in, frames out.
//!
//! # Wire format (all multi-byte fields big-endian)
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 1 | header `0xAA` |
//! | 1 | 2 | frame length L = total bytes − 2 (header through last parameter byte) |
//! | 3 | 1 | protocol version (0x00 in the 2A/1A docs, 0x10 in the 2D doc, 0x01 on real 2A/2G units) |
//! | 4 | 1 | frame type, fixed `0x61` |
//! | 5 | 1 | command: `0xAD` measurement, `0xAE` speed fault, `0xAB` health (SDK only) |
//! | 6 | 2 | parameter length N_p (must equal L − 8) |
//! | 8 | N_p | parameters |
//! | 8 + N_p | 2 | check: 16-bit byte sum of bytes 0..L (the vendor documents), or CRC-16/MODBUS of the same bytes (the vendor SDK, for version 0); both sent high byte first |
//!
//! Measurement (`0xAD`) parameters, in one of two layouts told apart by N_p mod 3:
//!
//! | layout | N_p | fields |
//! |---|---|---|
//! | "3N+5" (2A/1A/2G docs) | ≡ 2 (mod 3) | speed u8 (×0.05 r/s), zero offset i16 (×0.01°), start angle u16 (×0.01°), N × (signal u8, distance u16 ×0.25 mm) |
//! | "3N+7" (2D doc) | ≡ 1 (mod 3) | speed, zero offset, start angle, **end angle** u16 (×0.01°), N × (signal, distance) |
//!
//! Point angles: 3N+5 frames cover a fixed span (22.5° = 360°/16 on 2A/2B/2D, 24° = 360°/15
//! on 2G): point k (0-based) is at start + span·k/N (the protocol PDF's "角度计算"). The span is
//! inferred per frame from the start angle (multiples of 22.5° versus 24°, see
//! [`FrameSpan::Auto`]) or fixed by configuration. 3N+7 frames interpolate from the start to
//! the end angle, the end being the last point's angle **\[inference, like LDROBOT\]**.
//! Raw angles are clockwise seen from above; samples are converted to our counter-clockwise
//! convention by [`sample_from_raw`]. A frame whose start angle is 0 begins a revolution.
//!
//! The check: a frame is accepted when the sum matches, or (unless disabled) when
//! CRC-16/MODBUS matches; the frame records which ([`CheckKind`]). The version byte never
//! decides (the documents' version-0 examples carry sums, contradicting the SDK's rule).
//!
//! Baud: units run at 230400 or 115200 and the protocol has no handshake; use
//! [`super::plausibility`] on a second of bytes at each rate.
//!
//! ```
//! use railcal::device::lidar::Decoder;
//! use railcal::device::lidar::delta2::{CheckKind, Delta2Decoder, Delta2Message};
//!
//! // The Delta-2A protocol document's speed-fault frame, split across two reads.
//! let frame = [0xAA, 0x00, 0x09, 0x00, 0x61, 0xAE, 0x00, 0x01, 0x69, 0x02, 0x2C];
//! let mut decoder = Delta2Decoder::new();
//! let mut frames = Vec::new();
//! decoder.feed(&frame[..4], &mut frames);
//! assert!(frames.is_empty());
//! decoder.feed(&frame[4..], &mut frames);
//! assert_eq!(frames[0].message, Delta2Message::SpeedFault { speed_x20_rps: 0x69 });
//! assert_eq!(frames[0].check, CheckKind::Sum16);
//! assert_eq!(frames[0].speed_rps(), Some(5.25));
//! assert_eq!(decoder.stats().frames_ok, 1);
//! ```

use super::{Decoder, DecoderStats, LidarSample, ScanFrame, cw_centideg_to_ccw_deg};

/// Header byte.
pub const HEADER: u8 = 0xAA;
/// Frame type byte at offset 4.
pub const FRAME_TYPE: u8 = 0x61;
/// Command: measurement.
pub const CMD_MEASUREMENT: u8 = 0xAD;
/// Command: speed fault (current speed out of range).
pub const CMD_SPEED_FAULT: u8 = 0xAE;
/// Command: health (error code), defined by the vendor SDK only.
pub const CMD_HEALTH: u8 = 0xAB;
/// Bytes before the parameters: header, length, version, type, command, parameter length.
pub const FIXED_LEN: usize = 8;
/// Bytes of the check after the parameters.
pub const CHECK_LEN: usize = 2;
/// Largest frame-length field accepted. Real frames stay below 250 (the SDK's limit); the
/// margin is leniency for slow units with many points per frame.
pub const MAX_LENGTH_FIELD: usize = 1024;
/// Measurement parameters before the points, 3N+5 layout.
pub const PREFIX_3N5: usize = 5;
/// Measurement parameters before the points, 3N+7 layout.
pub const PREFIX_3N7: usize = 7;
/// Bytes per point: signal u8, distance u16.
pub const POINT_LEN: usize = 3;
/// Hundredths of a degree in a turn.
pub const TURN_CDEG: u16 = 36000;
/// Frame span of 2A/2B/2D units, 16 frames per turn, in hundredths of a degree.
pub const SPAN_16_CDEG: u16 = 2250;
/// Frame span of 2G units, 15 frames per turn, in hundredths of a degree.
pub const SPAN_15_CDEG: u16 = 2400;

/// One point as sent: raw wire units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Delta2Point {
    /// Signal quality byte (the documents call it debug information).
    pub signal: u8,
    /// Distance in quarter millimetres; 0 = no return.
    pub distance_q2: u16,
}

/// A measurement (`0xAD`) frame's parameters in wire units.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Delta2Measurement {
    /// Rotation speed in 1/20 r/s (130 = 6.5 r/s).
    pub speed_x20_rps: u8,
    /// Zero offset in hundredths of a degree (signed; debug information).
    pub zero_offset_cdeg: i16,
    /// Start angle in hundredths of a degree, clockwise (0..36000).
    pub start_angle_cdeg: u16,
    /// End angle in hundredths of a degree: `Some` exactly for the 3N+7 layout.
    pub end_angle_cdeg: Option<u16>,
    /// The points, in measurement order.
    pub points: Vec<Delta2Point>,
}

/// A frame's message in wire units: what the encoder takes and the decoder recovers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Delta2Message {
    /// `0xAD`: distances over one frame span.
    Measurement(Delta2Measurement),
    /// `0xAE`: the motor speed is out of range; current speed in 1/20 r/s.
    SpeedFault {
        /// Current speed in 1/20 r/s.
        speed_x20_rps: u8,
    },
    /// `0xAB` (SDK only): 0 none, 1 CCD, 2 calibration parameters, 3 LD optical power.
    Health {
        /// The error code.
        error_code: u8,
    },
    /// Any other command with a valid check, kept so nothing is silently lost.
    Other {
        /// The command byte.
        command: u8,
        /// The parameters as sent.
        params: Vec<u8>,
    },
}

/// Which check a frame carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CheckKind {
    /// 16-bit sum of every byte, header through last parameter (vendor documents).
    #[default]
    Sum16,
    /// CRC-16/MODBUS over the same bytes, sent big-endian (vendor SDK, version 0).
    Crc16Modbus,
}

/// One accepted frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Delta2Frame {
    /// Protocol version byte ("address code").
    pub version: u8,
    /// Which check matched.
    pub check: CheckKind,
    /// The message in wire units.
    pub message: Delta2Message,
    /// Angular span used to place the points of a 3N+5 measurement, hundredths of a degree
    /// (for 3N+7 frames: end − start; 0 for non-measurement frames).
    pub span_cdeg: u16,
    /// The measurement's returns in our convention (empty for other messages).
    pub samples: Vec<LidarSample>,
}

impl Delta2Frame {
    /// The reported rotation speed in revolutions per second (measurement and speed-fault
    /// frames).
    pub fn speed_rps(&self) -> Option<f64> {
        match &self.message {
            Delta2Message::Measurement(m) => Some(speed_rps(m.speed_x20_rps)),
            Delta2Message::SpeedFault { speed_x20_rps } => Some(speed_rps(*speed_x20_rps)),
            _ => None,
        }
    }
}

impl ScanFrame for Delta2Frame {
    fn samples(&self) -> &[LidarSample] {
        &self.samples
    }

    /// A measurement whose start angle is 0 (the SDK's `isFirstScan`, KAI's
    /// `scan_completed`).
    fn starts_revolution(&self) -> bool {
        matches!(&self.message, Delta2Message::Measurement(m) if m.start_angle_cdeg % TURN_CDEG == 0)
    }
}

/// Converts a speed byte (1/20 r/s) to revolutions per second.
pub fn speed_rps(speed_x20_rps: u8) -> f64 {
    f64::from(speed_x20_rps) * 0.05
}

/// The one conversion from wire units to a [`LidarSample`]: a clockwise angle in hundredths
/// of a degree (fractional after interpolation), a distance in quarter millimetres and the
/// signal byte become our counter-clockwise degrees in [0, 360), millimetres (0 stays 0 =
/// invalid) and intensity.
pub fn sample_from_raw(angle_cw_cdeg: f64, distance_q2: u16, signal: u8) -> LidarSample {
    LidarSample {
        angle_deg: cw_centideg_to_ccw_deg(angle_cw_cdeg),
        range_mm: f64::from(distance_q2) * 0.25,
        intensity: f64::from(signal),
    }
}

/// How the angular span of a 3N+5 frame is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FrameSpan {
    /// Infer it from the start angle: a start that is a multiple of 24° but not of 22.5°
    /// means a 2G (15 frames per turn), a multiple of 22.5° means 16 frames, anything else
    /// (or 0, which fits both) keeps the last inferred span, 22.5° at first.
    #[default]
    Auto,
    /// Always this span, in hundredths of a degree.
    Fixed(u16),
}

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Delta2Config {
    /// How 3N+5 points are spread. Default: [`FrameSpan::Auto`].
    pub span: FrameSpan,
    /// Also accept frames whose check is CRC-16/MODBUS. Default: true.
    pub accept_crc16: bool,
}

impl Default for Delta2Config {
    fn default() -> Self {
        Delta2Config {
            span: FrameSpan::Auto,
            accept_crc16: true,
        }
    }
}

/// Where the decoder is in a frame; the bytes themselves sit in the decoder's buffer,
/// starting at the candidate header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum State {
    /// Looking for [`HEADER`].
    #[default]
    Hunting,
    /// A header byte is first in the buffer; waiting for the [`FIXED_LEN`] fixed bytes.
    Fixed,
    /// The fixed part is plausible; waiting for the whole frame of `frame_len` bytes.
    Body {
        /// Total frame size including the check.
        frame_len: usize,
    },
}

/// Streaming decoder for the Delta-2 family. See the module docs for the format.
#[derive(Debug, Clone, Default)]
pub struct Delta2Decoder {
    config: Delta2Config,
    state: State,
    /// Bytes of an incomplete frame; its first byte is the candidate header.
    pending: Vec<u8>,
    stats: DecoderStats,
    /// Last span inferred by [`FrameSpan::Auto`]; 0 = none yet.
    inferred_span_cdeg: u16,
}

/// Why a frame was rejected (internal; callers see counters).
enum Reject {
    /// Not a frame at all: only the header byte is skipped, no failure counted.
    NotAFrame,
    /// Structure impossible (length fields, measurement layout).
    Malformed,
    /// The check matched neither algorithm.
    Check,
}

impl Delta2Decoder {
    /// A decoder with the default settings.
    pub fn new() -> Self {
        Self::default()
    }

    /// A decoder with these settings.
    pub fn with_config(config: Delta2Config) -> Self {
        Delta2Decoder {
            config,
            ..Self::default()
        }
    }

    /// Runs the state machine over `data`, returning how many bytes were consumed (accepted
    /// or skipped); the rest is an incomplete frame starting at a header.
    fn process(&mut self, data: &[u8], out: &mut Vec<Delta2Frame>) -> usize {
        let mut pos = 0;
        loop {
            let Some(rest) = data.get(pos..) else {
                return data.len();
            };
            match self.state {
                State::Hunting => match super::skip_to_header(rest, HEADER, &mut self.stats) {
                    Some(skip) => {
                        pos += skip;
                        self.state = State::Fixed;
                    }
                    None => return data.len(),
                },
                State::Fixed => {
                    let Some(fixed) = rest.get(..FIXED_LEN) else {
                        return pos;
                    };
                    match check_fixed(fixed) {
                        Ok(frame_len) => self.state = State::Body { frame_len },
                        Err(reject) => {
                            self.reject(reject);
                            pos += 1;
                        }
                    }
                }
                State::Body { frame_len } => {
                    let Some(frame) = rest.get(..frame_len) else {
                        return pos;
                    };
                    match self.decode_frame(frame) {
                        Ok(decoded) => {
                            self.stats.frames_ok += 1;
                            out.push(decoded);
                            pos += frame_len;
                            self.state = State::Hunting;
                        }
                        Err(reject) => {
                            self.reject(reject);
                            pos += 1;
                        }
                    }
                }
            }
        }
    }

    /// Counts a rejection and returns to hunting; the caller advances one byte.
    fn reject(&mut self, reject: Reject) {
        match reject {
            Reject::NotAFrame => {}
            Reject::Malformed => self.stats.malformed_frames += 1,
            Reject::Check => self.stats.checksum_failures += 1,
        }
        self.stats.bytes_skipped += 1;
        self.state = State::Hunting;
    }

    /// Checks and decodes a complete candidate frame (its fixed part already checked).
    fn decode_frame(&mut self, frame: &[u8]) -> Result<Delta2Frame, Reject> {
        let body_len = frame
            .len()
            .checked_sub(CHECK_LEN)
            .ok_or(Reject::Malformed)?;
        let (body, check) = frame.split_at(body_len);
        let [hi, lo] = check else {
            return Err(Reject::Malformed);
        };
        let sent = u16::from_be_bytes([*hi, *lo]);
        let kind = if sum16(body) == sent {
            CheckKind::Sum16
        } else if self.config.accept_crc16 && crc16_modbus(body) == sent {
            CheckKind::Crc16Modbus
        } else {
            return Err(Reject::Check);
        };
        let (&version, &command) = match (body.get(3), body.get(5)) {
            (Some(v), Some(c)) => (v, c),
            _ => return Err(Reject::Malformed),
        };
        let params = body.get(FIXED_LEN..).ok_or(Reject::Malformed)?;
        let message = match command {
            CMD_MEASUREMENT => Delta2Message::Measurement(parse_measurement(params)?),
            CMD_SPEED_FAULT => Delta2Message::SpeedFault {
                speed_x20_rps: *params.first().ok_or(Reject::Malformed)?,
            },
            CMD_HEALTH => Delta2Message::Health {
                error_code: *params.first().ok_or(Reject::Malformed)?,
            },
            other => Delta2Message::Other {
                command: other,
                params: params.to_vec(),
            },
        };
        let (span_cdeg, samples) = match &message {
            Delta2Message::Measurement(m) => {
                let span = self.span_for(m);
                (span, measurement_samples(m, span))
            }
            _ => (0, Vec::new()),
        };
        Ok(Delta2Frame {
            version,
            check: kind,
            message,
            span_cdeg,
            samples,
        })
    }

    /// The span used to spread a measurement's points (and the update of the inference).
    fn span_for(&mut self, m: &Delta2Measurement) -> u16 {
        if let Some(end) = m.end_angle_cdeg {
            return angle_diff_cdeg(m.start_angle_cdeg, end);
        }
        match self.config.span {
            FrameSpan::Fixed(span) => span,
            FrameSpan::Auto => {
                let start = m.start_angle_cdeg % TURN_CDEG;
                let fits_16 = start.is_multiple_of(SPAN_16_CDEG);
                let fits_15 = start.is_multiple_of(SPAN_15_CDEG);
                if fits_15 && !fits_16 {
                    self.inferred_span_cdeg = SPAN_15_CDEG;
                } else if fits_16 && !fits_15 {
                    self.inferred_span_cdeg = SPAN_16_CDEG;
                }
                if self.inferred_span_cdeg == 0 {
                    SPAN_16_CDEG
                } else {
                    self.inferred_span_cdeg
                }
            }
        }
    }
}

impl Decoder for Delta2Decoder {
    type Frame = Delta2Frame;

    fn feed(&mut self, bytes: &[u8], out: &mut Vec<Delta2Frame>) {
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

/// Checks the 8 fixed bytes; returns the total frame size.
fn check_fixed(fixed: &[u8]) -> Result<usize, Reject> {
    let [
        header,
        l_hi,
        l_lo,
        _version,
        frame_type,
        _command,
        p_hi,
        p_lo,
    ] = fixed
    else {
        return Err(Reject::NotAFrame);
    };
    if *header != HEADER || *frame_type != FRAME_TYPE {
        return Err(Reject::NotAFrame);
    }
    let length = usize::from(u16::from_be_bytes([*l_hi, *l_lo]));
    let params = usize::from(u16::from_be_bytes([*p_hi, *p_lo]));
    if length > MAX_LENGTH_FIELD || length != FIXED_LEN + params {
        return Err(Reject::Malformed);
    }
    Ok(length + CHECK_LEN)
}

/// Parses measurement parameters in either layout.
fn parse_measurement(params: &[u8]) -> Result<Delta2Measurement, Reject> {
    let prefix = match params.len() % POINT_LEN {
        2 => PREFIX_3N5,
        1 => PREFIX_3N7,
        _ => return Err(Reject::Malformed),
    };
    let (head, points) = params.split_at_checked(prefix).ok_or(Reject::Malformed)?;
    let (speed, offset, start, end) = match head {
        [speed, o_hi, o_lo, s_hi, s_lo] => (*speed, [*o_hi, *o_lo], [*s_hi, *s_lo], None),
        [speed, o_hi, o_lo, s_hi, s_lo, e_hi, e_lo] => (
            *speed,
            [*o_hi, *o_lo],
            [*s_hi, *s_lo],
            Some(u16::from_be_bytes([*e_hi, *e_lo])),
        ),
        _ => return Err(Reject::Malformed),
    };
    let mut parsed = Vec::with_capacity(points.len() / POINT_LEN);
    for p in points.chunks_exact(POINT_LEN) {
        if let [signal, d_hi, d_lo] = p {
            parsed.push(Delta2Point {
                signal: *signal,
                distance_q2: u16::from_be_bytes([*d_hi, *d_lo]),
            });
        }
    }
    Ok(Delta2Measurement {
        speed_x20_rps: speed,
        zero_offset_cdeg: i16::from_be_bytes(offset),
        start_angle_cdeg: u16::from_be_bytes(start),
        end_angle_cdeg: end,
        points: parsed,
    })
}

/// Clockwise difference from `start` to `end`, hundredths of a degree, in [0, 36000).
fn angle_diff_cdeg(start: u16, end: u16) -> u16 {
    let start = u32::from(start % TURN_CDEG);
    let end = u32::from(end % TURN_CDEG);
    let diff = (end + u32::from(TURN_CDEG) - start) % u32::from(TURN_CDEG);
    u16::try_from(diff).unwrap_or(0)
}

/// Places the points: 3N+5 spreads N points over `span` (point k at start + span·k/N);
/// 3N+7 runs from start to end inclusive (point k at start + span·k/(N−1)).
fn measurement_samples(m: &Delta2Measurement, span_cdeg: u16) -> Vec<LidarSample> {
    let n = m.points.len();
    let divisor = match m.end_angle_cdeg {
        Some(_) => n.saturating_sub(1).max(1),
        None => n.max(1),
    };
    let step = f64::from(span_cdeg) / divisor as f64;
    let start = f64::from(m.start_angle_cdeg % TURN_CDEG);
    m.points
        .iter()
        .enumerate()
        .map(|(k, p)| sample_from_raw(start + step * k as f64, p.distance_q2, p.signal))
        .collect()
}

/// 16-bit sum of `bytes`, overflow ignored (the vendor documents' check).
pub fn sum16(bytes: &[u8]) -> u16 {
    bytes
        .iter()
        .fold(0u16, |acc, &b| acc.wrapping_add(u16::from(b)))
}

/// CRC-16/MODBUS lookup table (poly 0x8005 reflected = 0xA001), built at compile time.
const CRC16_TABLE: [u16; 256] = {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u16;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

/// CRC-16/MODBUS (init 0xFFFF, reflected poly 0xA001, no final XOR) of `bytes`: the vendor
/// SDK's table CRC. Check value: "123456789" → 0x4B37.
pub fn crc16_modbus(bytes: &[u8]) -> u16 {
    bytes.iter().fold(0xFFFFu16, |crc, &b| {
        let index = usize::from((crc ^ u16::from(b)) & 0xFF);
        (crc >> 8) ^ CRC16_TABLE.get(index).copied().unwrap_or(0)
    })
}

/// Why a message cannot be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Delta2EncodeError {
    /// The frame would be longer than the length field allows.
    #[error("Delta-2 frame too long: {params} parameter bytes (at most {max})")]
    TooLong {
        /// Parameter bytes the message needs.
        params: usize,
        /// The most this encoder writes.
        max: usize,
    },
}

/// Appends one complete frame (header through check) for `message` to `out`. Pure: same
/// input, same bytes. Measurements use the 3N+7 layout exactly when `end_angle_cdeg` is
/// `Some`. On error nothing is appended.
///
/// # Errors
/// [`Delta2EncodeError::TooLong`] when the frame-length field would exceed
/// [`MAX_LENGTH_FIELD`] (the decoder would refuse it).
pub fn encode_frame(
    version: u8,
    message: &Delta2Message,
    check: CheckKind,
    out: &mut Vec<u8>,
) -> Result<(), Delta2EncodeError> {
    let mut params = Vec::new();
    let command = match message {
        Delta2Message::Measurement(m) => {
            params.reserve(PREFIX_3N7 + POINT_LEN * m.points.len());
            params.push(m.speed_x20_rps);
            params.extend_from_slice(&m.zero_offset_cdeg.to_be_bytes());
            params.extend_from_slice(&m.start_angle_cdeg.to_be_bytes());
            if let Some(end) = m.end_angle_cdeg {
                params.extend_from_slice(&end.to_be_bytes());
            }
            for p in &m.points {
                params.push(p.signal);
                params.extend_from_slice(&p.distance_q2.to_be_bytes());
            }
            CMD_MEASUREMENT
        }
        Delta2Message::SpeedFault { speed_x20_rps } => {
            params.push(*speed_x20_rps);
            CMD_SPEED_FAULT
        }
        Delta2Message::Health { error_code } => {
            params.push(*error_code);
            CMD_HEALTH
        }
        Delta2Message::Other { command, params: p } => {
            params.extend_from_slice(p);
            *command
        }
    };
    let max = MAX_LENGTH_FIELD - FIXED_LEN;
    let (Ok(length), Ok(param_len)) = (
        u16::try_from(FIXED_LEN + params.len()),
        u16::try_from(params.len()),
    ) else {
        return Err(Delta2EncodeError::TooLong {
            params: params.len(),
            max,
        });
    };
    if params.len() > max {
        return Err(Delta2EncodeError::TooLong {
            params: params.len(),
            max,
        });
    }
    let start = out.len();
    out.push(HEADER);
    out.extend_from_slice(&length.to_be_bytes());
    out.push(version);
    out.push(FRAME_TYPE);
    out.push(command);
    out.extend_from_slice(&param_len.to_be_bytes());
    out.extend_from_slice(&params);
    let body = out.get(start..).unwrap_or_default();
    let value = match check {
        CheckKind::Sum16 => sum16(body),
        CheckKind::Crc16Modbus => crc16_modbus(body),
    };
    out.extend_from_slice(&value.to_be_bytes());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc16_check_value() {
        assert_eq!(crc16_modbus(b"123456789"), 0x4B37);
    }

    #[test]
    fn sum16_wraps() {
        assert_eq!(sum16(&[0xFF; 258]), 0xFF_u16.wrapping_mul(258));
        assert_eq!(sum16(&[]), 0);
    }

    #[test]
    fn sample_conversion() {
        // 270.00° clockwise = 90° counter-clockwise; 8506 q2 = 2126.5 mm.
        let s = sample_from_raw(27000.0, 8506, 70);
        assert!((s.angle_deg - 90.0).abs() < 1e-12, "{}", s.angle_deg);
        assert_eq!(s.range_mm, 2126.5);
        assert_eq!(s.intensity, 70.0);
        let zero = sample_from_raw(0.0, 0, 0);
        assert_eq!((zero.angle_deg, zero.range_mm), (0.0, 0.0));
    }

    #[test]
    fn span_inference() {
        let mut d = Delta2Decoder::new();
        let m = |start| Delta2Measurement {
            start_angle_cdeg: start,
            ..Delta2Measurement::default()
        };
        assert_eq!(d.span_for(&m(0)), SPAN_16_CDEG);
        assert_eq!(d.span_for(&m(2400)), SPAN_15_CDEG);
        // 0 fits both and keeps the last inference.
        assert_eq!(d.span_for(&m(0)), SPAN_15_CDEG);
        assert_eq!(d.span_for(&m(4500)), SPAN_16_CDEG);
        assert_eq!(d.span_for(&m(1234)), SPAN_16_CDEG);
        let mut fixed = Delta2Decoder::with_config(Delta2Config {
            span: FrameSpan::Fixed(3000),
            ..Delta2Config::default()
        });
        assert_eq!(fixed.span_for(&m(2400)), 3000);
    }

    #[test]
    fn angle_diff_wraps() {
        assert_eq!(angle_diff_cdeg(6780, 8984), 2204);
        assert_eq!(angle_diff_cdeg(35000, 1000), 2000);
        assert_eq!(angle_diff_cdeg(36000, 100), 100);
    }
}
