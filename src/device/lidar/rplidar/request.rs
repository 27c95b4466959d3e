//! Host → device requests (pure encoder).
//!
//! ```text
//! no payload:   A5 cmd
//! with payload: A5 cmd size payload[size] checksum     (cmd has bit 0x80 set)
//!               checksum = XOR of every preceding byte, the A5 included
//! ```
//!
//! Multi-byte payload fields are little-endian (protocols.md §3.2, SL-SDK
//! `sl_lidar_cmd.h`, `sl_lidarprotocol_codec.cpp` `onEncodeData`).

use super::decoder::AnswerType;

/// First byte of every request.
pub const REQUEST_SYNC: u8 = 0xA5;
/// Commands with this bit set carry `size payload checksum`.
pub const CMD_FLAG_HAS_PAYLOAD: u8 = 0x80;

/// STOP: leave scanning. No answer; wait [`STOP_SETTLE_US`] before the next request.
pub const CMD_STOP: u8 = 0x25;
/// RESET: reboot the core. No answer (maybe a text banner); wait [`RESET_SETTLE_US`].
pub const CMD_RESET: u8 = 0x40;
/// SCAN: legacy standard scan, 5-byte nodes.
pub const CMD_SCAN: u8 = 0x20;
/// FORCE_SCAN: like SCAN without the rotation-speed check.
pub const CMD_FORCE_SCAN: u8 = 0x21;
/// GET_INFO: model, firmware, hardware, serial number.
pub const CMD_GET_INFO: u8 = 0x50;
/// GET_HEALTH: status and error code.
pub const CMD_GET_HEALTH: u8 = 0x52;
/// GET_SAMPLERATE: sample durations of the standard and express modes.
pub const CMD_GET_SAMPLERATE: u8 = 0x59;
/// EXPRESS_SCAN: capsule modes; payload {mode u8, flags u16, param u16}.
pub const CMD_EXPRESS_SCAN: u8 = 0x82;
/// SET_MOTOR_PWM (A2/A3 accessory board): payload u16 duty.
pub const CMD_SET_MOTOR_PWM: u8 = 0xF0;
/// HQ_MOTOR_SPEED_CTRL (S1/C1): payload u16 rpm.
pub const CMD_MOTOR_SPEED_RPM: u8 = 0xA8;
/// GET_ACC_BOARD_FLAG: payload u32 (reserved, 0).
pub const CMD_GET_ACC_BOARD_FLAG: u8 = 0xFF;
/// GET_LIDAR_CONF (firmware ≥ 1.24): payload {type u32, then the entry's argument}.
pub const CMD_GET_LIDAR_CONF: u8 = 0x84;

/// GET_LIDAR_CONF entry: number of scan modes (answer u16). SL-SDK `sl_lidar_cmd.h`
/// `SL_LIDAR_CONF_SCAN_MODE_COUNT`, like the entries below.
pub const CONF_SCAN_MODE_COUNT: u32 = 0x70;
/// GET_LIDAR_CONF entry: µs per sample of a mode (argument u16 mode; answer u32, q8).
pub const CONF_SCAN_MODE_US_PER_SAMPLE: u32 = 0x71;
/// GET_LIDAR_CONF entry: maximum distance of a mode (argument u16 mode; answer u32, q8 m).
pub const CONF_SCAN_MODE_MAX_DISTANCE: u32 = 0x74;
/// GET_LIDAR_CONF entry: answer type of a mode's stream (argument u16 mode; answer u8).
pub const CONF_SCAN_MODE_ANS_TYPE: u32 = 0x75;
/// GET_LIDAR_CONF entry: the mode the vendor recommends (answer u16 mode id).
pub const CONF_SCAN_MODE_TYPICAL: u32 = 0x7C;
/// GET_LIDAR_CONF entry: a mode's name (argument u16 mode; answer text).
pub const CONF_SCAN_MODE_NAME: u32 = 0x7F;
/// GET_ACC_BOARD_FLAG answer bit: the board drives the motor by SET_MOTOR_PWM.
pub const ACC_BOARD_FLAG_MOTOR_CTRL: u32 = 0x1;

/// Minimum wait after STOP before the next request, µs (Slamtec protocol doc: ≥ 1 ms).
pub const STOP_SETTLE_US: u32 = 1_000;
/// Minimum wait after RESET before the next request, µs (Slamtec protocol doc: ≥ 2 ms).
pub const RESET_SETTLE_US: u32 = 2_000;

/// PWM duty the SL-SDK uses as its default for A2/A3 (`A5 F0 02 94 02 C1`).
pub const DEFAULT_MOTOR_PWM: u16 = 660;

/// A request to the lidar.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Leave scanning (`A5 25`).
    Stop,
    /// Reboot the core (`A5 40`).
    Reset,
    /// Standard scan (`A5 20`).
    Scan,
    /// Standard scan without the speed check (`A5 21`).
    ForceScan,
    /// Device info (`A5 50`).
    GetInfo,
    /// Health (`A5 52`).
    GetHealth,
    /// Sample durations (`A5 59`).
    GetSampleRate,
    /// Express scan (`A5 82 05 mode flags_lo flags_hi param_lo param_hi xor`).
    ExpressScan {
        /// Working mode: 0 = legacy express (answer 0x82); other ids are device scan modes.
        working_mode: u8,
        /// Working flags (0 in the SDK).
        flags: u16,
        /// Parameter (0 in the SDK).
        param: u16,
    },
    /// A2/A3 accessory board motor duty (`A5 F0 02 lo hi xor`); 0 stops the motor.
    SetMotorPwm {
        /// Duty, 0..=1023 on A2/A3.
        pwm: u16,
    },
    /// S1/C1 motor speed (`A5 A8 02 lo hi xor`).
    MotorSpeedRpm {
        /// Rotation speed, revolutions per minute.
        rpm: u16,
    },
    /// Accessory-board capability query (`A5 FF 04 flags[4] xor`).
    GetAccBoardFlag {
        /// Reserved flags (0).
        flags: u32,
    },
    /// Configuration query (`A5 84 size type[4] [mode[2]] xor`).
    GetLidarConf {
        /// The entry, e.g. [`CONF_SCAN_MODE_COUNT`].
        conf_type: u32,
        /// The scan mode the entry is asked for (per-mode entries only).
        mode: Option<u16>,
    },
}

impl Request {
    /// The command byte.
    pub fn cmd(&self) -> u8 {
        match self {
            Self::Stop => CMD_STOP,
            Self::Reset => CMD_RESET,
            Self::Scan => CMD_SCAN,
            Self::ForceScan => CMD_FORCE_SCAN,
            Self::GetInfo => CMD_GET_INFO,
            Self::GetHealth => CMD_GET_HEALTH,
            Self::GetSampleRate => CMD_GET_SAMPLERATE,
            Self::ExpressScan { .. } => CMD_EXPRESS_SCAN,
            Self::SetMotorPwm { .. } => CMD_SET_MOTOR_PWM,
            Self::MotorSpeedRpm { .. } => CMD_MOTOR_SPEED_RPM,
            Self::GetAccBoardFlag { .. } => CMD_GET_ACC_BOARD_FLAG,
            Self::GetLidarConf { .. } => CMD_GET_LIDAR_CONF,
        }
    }

    /// Appends the request's bytes to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let start = out.len();
        out.push(REQUEST_SYNC);
        out.push(self.cmd());
        let mut payload = [0u8; 6];
        let len = match *self {
            Self::ExpressScan {
                working_mode,
                flags,
                param,
            } => {
                payload[0] = working_mode;
                payload[1..3].copy_from_slice(&flags.to_le_bytes());
                payload[3..5].copy_from_slice(&param.to_le_bytes());
                5
            }
            Self::SetMotorPwm { pwm: v } | Self::MotorSpeedRpm { rpm: v } => {
                payload[..2].copy_from_slice(&v.to_le_bytes());
                2
            }
            Self::GetAccBoardFlag { flags } => {
                payload[..4].copy_from_slice(&flags.to_le_bytes());
                4
            }
            Self::GetLidarConf { conf_type, mode } => {
                payload[..4].copy_from_slice(&conf_type.to_le_bytes());
                match mode {
                    Some(m) => {
                        payload[4..6].copy_from_slice(&m.to_le_bytes());
                        6
                    }
                    None => 4,
                }
            }
            _ => 0,
        };
        if self.cmd() & CMD_FLAG_HAS_PAYLOAD != 0 {
            out.push(len as u8);
            out.extend_from_slice(payload.get(..len).unwrap_or(&[]));
            let checksum = out
                .get(start..)
                .unwrap_or(&[])
                .iter()
                .fold(0u8, |a, b| a ^ b);
            out.push(checksum);
        }
    }

    /// The request's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(10);
        self.encode(&mut out);
        out
    }

    /// The answer type the device replies with, or `None` for requests without an answer.
    /// `EXPRESS_SCAN` with a non-zero working mode answers with a device-specific type
    /// (e.g. 0x85 dense on C1/S1); this returns the legacy 0x82 only for mode 0.
    pub fn expected_answer(&self) -> Option<AnswerType> {
        match self {
            Self::Scan | Self::ForceScan => Some(AnswerType::Measurement),
            Self::GetInfo => Some(AnswerType::DevInfo),
            Self::GetHealth => Some(AnswerType::DevHealth),
            Self::GetSampleRate => Some(AnswerType::SampleRate),
            Self::ExpressScan {
                working_mode: 0, ..
            } => Some(AnswerType::Capsuled),
            Self::GetLidarConf { .. } => Some(AnswerType::LidarConf),
            Self::GetAccBoardFlag { .. } => Some(AnswerType::AccBoardFlag),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_match_literal_bytes() {
        assert_eq!(Request::Stop.to_bytes(), [0xA5, 0x25]);
        assert_eq!(Request::Reset.to_bytes(), [0xA5, 0x40]);
        assert_eq!(Request::Scan.to_bytes(), [0xA5, 0x20]);
        assert_eq!(Request::ForceScan.to_bytes(), [0xA5, 0x21]);
        assert_eq!(Request::GetInfo.to_bytes(), [0xA5, 0x50]);
        assert_eq!(Request::GetHealth.to_bytes(), [0xA5, 0x52]);
        assert_eq!(Request::GetSampleRate.to_bytes(), [0xA5, 0x59]);
        // protocols.md §3.2 examples.
        let express = Request::ExpressScan {
            working_mode: 0,
            flags: 0,
            param: 0,
        };
        assert_eq!(
            express.to_bytes(),
            [0xA5, 0x82, 0x05, 0x00, 0x00, 0x00, 0x00, 0x00, 0x22]
        );
        assert_eq!(
            Request::SetMotorPwm { pwm: 660 }.to_bytes(),
            [0xA5, 0xF0, 0x02, 0x94, 0x02, 0xC1]
        );
        assert_eq!(
            Request::SetMotorPwm { pwm: 0 }.to_bytes(),
            [0xA5, 0xF0, 0x02, 0x00, 0x00, 0x57]
        );
        assert_eq!(
            Request::MotorSpeedRpm { rpm: 600 }.to_bytes(),
            [0xA5, 0xA8, 0x02, 0x58, 0x02, 0x55]
        );
        assert_eq!(
            Request::GetAccBoardFlag { flags: 0 }.to_bytes(),
            [0xA5, 0xFF, 0x04, 0, 0, 0, 0, 0xA5 ^ 0xFF ^ 0x04]
        );
    }

    #[test]
    fn lidar_conf_request_carries_type_and_mode() {
        let count = Request::GetLidarConf {
            conf_type: CONF_SCAN_MODE_COUNT,
            mode: None,
        };
        assert_eq!(
            count.to_bytes(),
            [0xA5, 0x84, 0x04, 0x70, 0, 0, 0, 0xA5 ^ 0x84 ^ 0x04 ^ 0x70]
        );
        let name = Request::GetLidarConf {
            conf_type: CONF_SCAN_MODE_NAME,
            mode: Some(3),
        };
        assert_eq!(
            name.to_bytes(),
            [
                0xA5,
                0x84,
                0x06,
                0x7F,
                0,
                0,
                0,
                3,
                0,
                0xA5 ^ 0x84 ^ 0x06 ^ 0x7F ^ 3
            ]
        );
    }

    #[test]
    fn express_payload_is_little_endian_and_checksummed() {
        let r = Request::ExpressScan {
            working_mode: 3,
            flags: 0x1234,
            param: 0xABCD,
        };
        let b = r.to_bytes();
        assert_eq!(&b[..8], &[0xA5, 0x82, 5, 3, 0x34, 0x12, 0xCD, 0xAB]);
        assert_eq!(b[8], b[..8].iter().fold(0, |a, x| a ^ x));
        // encode appends: the checksum covers only this request.
        let mut out = vec![0x55];
        r.encode(&mut out);
        assert_eq!(&out[1..], &b[..]);
    }
}
