//! Lidar decoders and what they yield.
//!
//! Every decoder turns vendor bytes into [`LidarSample`]s in our convention: angles
//! counter-clockwise seen from +z, in degrees at this edge (the session file's unit),
//! ranges in mm with 0 marking an invalid return. Vendors that count clockwise are
//! converted here, before anything is stored.

pub mod rplidar;

/// One return in our convention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarSample {
    /// Beam angle, degrees, counter-clockwise seen from +z, in [0, 360).
    pub angle_deg: f64,
    /// Range, mm; 0 marks an invalid return.
    pub range_mm: f64,
    /// Return intensity as the device reports it (0 when it reports none).
    pub intensity: f64,
}

/// Counters every decoder keeps, for the health display.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames that passed every check.
    pub frames_ok: u64,
    /// Frames dropped for a bad checksum or CRC.
    pub checksum_failures: u64,
    /// Frames dropped for an impossible length or field.
    pub malformed_frames: u64,
    /// Bytes skipped while looking for a frame header.
    pub bytes_skipped: u64,
}
