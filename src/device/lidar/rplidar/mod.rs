//! Slamtec RPLIDAR A1/A2/A3/C1/S1: the `0xA5` request/response protocol, sans-IO.
//!
//! Facts from `shared/docs/protocols.md` §3 (Slamtec SL-SDK `sl_lidar_cmd.h`,
//! `sl_lidarprotocol_codec.cpp`, `handler_normalnode.cpp`, `handler_capsules.cpp`).
//!
//! - [`request`]: the pure request encoder ([`Request::encode`]).
//! - [`decoder`]: the response decoder ([`RplidarDecoder`]): response descriptors, single
//!   answers (device info, health, sample rate, configuration) and measurement streams
//!   (standard 5-byte nodes; express, dense, ultra and HQ capsules) as [`Measurement`]s.
//! - [`emulator`]: a sans-IO device ([`RplidarEmulator`]) that answers requests and streams
//!   revolutions you give it.
//! - [`driver`]: the start sequence as a state machine ([`RplidarDriver`]) that tells a
//!   thin port loop what to write, when to flush, how long to wait.
//!
//! # Wire overview
//!
//! ```text
//! host -> device   A5 cmd                              (no payload, cmd < 0x80)
//!                  A5 cmd size payload[size] xor       (cmd & 0x80; xor of every byte before)
//! device -> host   A5 5A | len:30 mode:2 (u32 LE) | type   (7-byte response descriptor)
//!                  then `len` bytes once (mode 0), or `len`-byte units forever (mode 1)
//! ```
//!
//! # Angles: vendor clockwise to our counter-clockwise
//!
//! RPLIDAR angles grow **clockwise** seen from above (protocols.md §3.5). Ours grow
//! counter-clockwise seen from +z (formats.md "Frames and signs"), with the lidar frame's
//! x axis on the vendor's 0° direction. So, in degrees,
//!
//! ```text
//! θ_ours = (360 − θ_vendor) mod 360          θ_vendor = angle_q6 / 64
//! ```
//!
//! a mirror about the 0° direction (vendor 90° is our 270°). SL-ROS additionally turns by
//! 180° (ROS angle = π − raw); that is a mounting offset, applied elsewhere. Ranges are
//! `distance_q2 / 4` mm, and 0 means "no return". [`vendor_to_sample`] is the one function
//! that does this conversion.
//!
//! # Motor
//!
//! - A1 (standard USB adapter): the motor is driven by the port's DTR line. DTR
//!   **asserted = motor stopped**, DTR deasserted = motor running (SL-SDK `setMotorSpeed`).
//!   The driver asks for it with [`driver::Action::SetDtr`]; the port layer applies it and
//!   tolerates failure (pseudo-terminals and some adapters refuse DTR) with a warning.
//! - A2/A3 with the accessory board: [`Request::SetMotorPwm`] (`0xF0`).
//! - S1/C1: [`Request::MotorSpeedRpm`] (`0xA8`).
//! - [`MotorControl::Auto`] picks one of these as the SL-SDK's `checkMotorCtrlSupport` does:
//!   model series ≥ 6 → rpm; series 2–5 → ask GET_ACC_BOARD_FLAG, PWM when its bit 0 is
//!   set, DTR otherwise; series 1 → DTR.

pub mod decoder;
pub mod driver;
pub mod emulator;
pub mod request;

pub use decoder::{
    AnswerType, DecodeError, Descriptor, DeviceInfo, Event, Health, HealthStatus, LidarConf,
    Measurement, NodeError, RevolutionBuilder, RplidarDecoder, RplidarStats, SampleRate, ScanNode,
    SendMode,
};
pub use driver::{
    Action, ModeChoice, MotorControl, RplidarDriver, ScanMode, ScanModeInfo, StartError,
};
pub use emulator::{EmulatedScanMode, EmulatorMode, RplidarEmulator};
pub use request::Request;

use super::LidarSample;

/// One full turn in the vendor's q6 fixed point (`360 * 64`).
pub const FULL_TURN_Q6: u32 = 360 * 64;

/// Converts vendor raw fields to a [`LidarSample`] in our convention.
///
/// `angle_q6` is the vendor's clockwise angle in 1/64 °, `distance_q2` the range in 1/4 mm
/// (0 = invalid), `quality` the vendor's quality (0..=63 in standard mode, 0 when the mode
/// reports none). Angles at or above 360° are wrapped.
///
/// ```
/// use railcal::device::lidar::rplidar::vendor_to_sample;
/// let s = vendor_to_sample(90 * 64, 4 * 1000, 15);
/// assert_eq!((s.angle_deg, s.range_mm, s.intensity), (270.0, 1000.0, 15.0));
/// assert_eq!(vendor_to_sample(0, 0, 0).angle_deg, 0.0);
/// ```
pub fn vendor_to_sample(angle_q6: u16, distance_q2: u32, quality: u8) -> LidarSample {
    let q6 = u32::from(angle_q6) % FULL_TURN_Q6;
    // (360 − θ) mod 360, exactly, in q6 integers before the one division.
    let ours_q6 = (FULL_TURN_Q6 - q6) % FULL_TURN_Q6;
    LidarSample {
        angle_deg: f64::from(ours_q6) / 64.0,
        range_mm: f64::from(distance_q2) / 4.0,
        intensity: f64::from(quality),
    }
}

/// The inverse of [`vendor_to_sample`] for the angle: our counter-clockwise degrees to the
/// vendor's clockwise q6, rounded to the nearest 1/64 ° and wrapped into `0..FULL_TURN_Q6`.
/// Non-finite input gives 0.
pub fn ours_deg_to_vendor_q6(angle_deg: f64) -> u16 {
    if !angle_deg.is_finite() {
        return 0;
    }
    let vendor_deg = (360.0 - angle_deg).rem_euclid(360.0);
    let q6 = (vendor_deg * 64.0).round() as i64;
    // `as` saturates; the value is within 0..=23040 here.
    (q6.rem_euclid(i64::from(FULL_TURN_Q6))) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversion_mirrors_and_scales() {
        let s = vendor_to_sample(0x4E0C, 0x057B, 15);
        // 0x4E0C / 64 = 312.1875 vendor → 47.8125 ours.
        assert_eq!(s.angle_deg, 360.0 - 312.1875);
        assert_eq!(s.range_mm, 350.75);
        assert_eq!(s.intensity, 15.0);
        assert_eq!(vendor_to_sample(0, 0, 0).angle_deg, 0.0);
        assert_eq!(vendor_to_sample(1, 4, 0).angle_deg, 360.0 - 1.0 / 64.0);
        // Out-of-range wire angles wrap instead of leaving [0, 360).
        assert_eq!(vendor_to_sample(23040 + 64, 0, 0).angle_deg, 359.0);
    }

    #[test]
    fn inverse_conversion_round_trips_every_q6() {
        for q6 in 0..FULL_TURN_Q6 as u16 {
            let s = vendor_to_sample(q6, 0, 0);
            assert!((0.0..360.0).contains(&s.angle_deg));
            assert_eq!(ours_deg_to_vendor_q6(s.angle_deg), q6);
        }
        assert_eq!(ours_deg_to_vendor_q6(f64::NAN), 0);
        assert_eq!(ours_deg_to_vendor_q6(-90.0), 90 * 64);
        assert_eq!(ours_deg_to_vendor_q6(359.999), 0);
    }
}
