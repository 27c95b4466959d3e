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

pub mod delta2;
pub mod ldrobot;
pub mod revolution;
pub mod timing;
pub mod ydlidar;

/// A sans-IO lidar decoder: bytes in, frames out, in the order they arrived.
///
/// Contract shared by every implementation:
/// - Output depends only on the concatenation of the bytes fed, never on how they were
///   split into `feed` calls (whole, byte by byte or at random points).
/// - A frame is accepted only after its structure is plausible and its check passes. On
///   any rejection the decoder advances one byte past the rejected header and hunts for the
///   next one, so a real frame that starts inside a corrupt one is still found.
/// - Every byte fed ends up in exactly one of: an accepted frame,
///   [`DecoderStats::bytes_skipped`], or [`Decoder::buffered_len`] (an incomplete tail).
/// - It never panics, whatever the bytes.
pub trait Decoder {
    /// What one accepted frame decodes to.
    type Frame;

    /// Consumes `bytes` and appends every frame they complete to `out`.
    fn feed(&mut self, bytes: &[u8], out: &mut Vec<Self::Frame>);

    /// Counters so far.
    fn stats(&self) -> DecoderStats;

    /// Bytes held back because they may start a frame that is not complete yet.
    fn buffered_len(&self) -> usize;
}

/// The header hunt every frame decoder shares: the offset of the next `header` byte in
/// `rest`, with the bytes before it counted as skipped; `None` (everything skipped) when
/// there is none.
pub(crate) fn skip_to_header(rest: &[u8], header: u8, stats: &mut DecoderStats) -> Option<usize> {
    let found = rest.iter().position(|&b| b == header);
    stats.bytes_skipped += found.unwrap_or(rest.len()) as u64;
    found
}

/// The buffering every frame decoder shares: runs `process` over the tail kept from the
/// last call followed by `bytes`, and keeps what `process` did not consume (it returns how
/// many bytes it used) for the next call. Without a kept tail, `bytes` is processed in place.
pub(crate) fn feed_buffered(
    pending: &mut Vec<u8>,
    bytes: &[u8],
    process: impl FnOnce(&[u8]) -> usize,
) {
    if pending.is_empty() {
        let used = process(bytes);
        pending.extend_from_slice(bytes.get(used..).unwrap_or_default());
    } else {
        pending.extend_from_slice(bytes);
        let used = process(pending);
        pending.drain(..used.min(pending.len()));
    }
}

/// What a lidar frame offers to revolution assembly, whatever its protocol.
pub trait ScanFrame {
    /// The returns of this frame in our convention, in the order they were measured
    /// (empty for status frames).
    fn samples(&self) -> &[LidarSample];

    /// Whether the protocol itself marks this frame as the first of a new revolution.
    /// `false` where the protocol has no such mark; the angle wrap then decides.
    fn starts_revolution(&self) -> bool;
}

/// Fraction of `bytes` (0 to 1) that a fresh decoder accepts as frames: about 1 for a
/// clean stream at the right baud, about 0 for noise (e.g. the wrong baud rate). A port
/// layer that does not know the baud can read a second at each candidate rate and keep the
/// highest. Bytes still buffered at the end (an incomplete last frame) count as not
/// accepted, so feed a few frames' worth. Returns 0 for empty input.
pub fn plausibility<D: Decoder>(mut decoder: D, bytes: &[u8]) -> f64 {
    if bytes.is_empty() {
        return 0.0;
    }
    let before = decoder.stats().bytes_skipped + decoder.buffered_len() as u64;
    let mut frames = Vec::new();
    decoder.feed(bytes, &mut frames);
    let after = decoder.stats().bytes_skipped + decoder.buffered_len() as u64;
    let rejected = after.saturating_sub(before).min(bytes.len() as u64);
    (bytes.len() as u64 - rejected) as f64 / bytes.len() as f64
}

/// Normalises an angle in degrees to [0, 360). Non-finite input comes back unchanged.
pub fn normalize_deg(angle_deg: f64) -> f64 {
    // Fast paths for the common cases (no division); `+ 0.0` turns −0 into +0.
    if (0.0..360.0).contains(&angle_deg) {
        return angle_deg + 0.0;
    }
    let r = if (-360.0..0.0).contains(&angle_deg) {
        angle_deg + 360.0
    } else {
        angle_deg.rem_euclid(360.0)
    };
    // Both round a tiny negative number up to exactly 360.
    if r >= 360.0 { 0.0 } else { r + 0.0 }
}

/// Converts a vendor angle counted clockwise seen from above, in hundredths of a degree
/// (wire units; fractional after interpolation), to our counter-clockwise degrees in
/// [0, 360): θ = −raw/100, normalised.
pub fn cw_centideg_to_ccw_deg(angle_cw_cdeg: f64) -> f64 {
    normalize_deg(-angle_cw_cdeg / 100.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_deg_range() {
        assert_eq!(normalize_deg(0.0), 0.0);
        assert_eq!(normalize_deg(360.0), 0.0);
        assert_eq!(normalize_deg(-90.0), 270.0);
        assert_eq!(normalize_deg(725.5), 5.5);
        // A tiny negative angle must not come out as 360.
        let tiny = normalize_deg(-1e-15);
        assert!((0.0..360.0).contains(&tiny), "{tiny}");
        assert!(normalize_deg(f64::NAN).is_nan());
        assert!(normalize_deg(f64::INFINITY).is_nan());
        // Never −0 (it would be written as -0.0).
        assert!(normalize_deg(-0.0).is_sign_positive());
        assert!(normalize_deg(-360.0).is_sign_positive());
        assert_eq!(normalize_deg(-360.0), 0.0);
        assert_eq!(normalize_deg(-720.25), 359.75);
        assert!(cw_centideg_to_ccw_deg(0.0).is_sign_positive());
    }

    #[test]
    fn clockwise_becomes_counter_clockwise() {
        assert_eq!(cw_centideg_to_ccw_deg(0.0), 0.0);
        assert_eq!(cw_centideg_to_ccw_deg(9000.0), 270.0);
        assert_eq!(cw_centideg_to_ccw_deg(27000.0), 90.0);
        assert_eq!(cw_centideg_to_ccw_deg(36000.0), 0.0);
        assert!((cw_centideg_to_ccw_deg(100.0) - 359.0).abs() < 1e-12);
    }
}
