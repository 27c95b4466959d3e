//! Reading and writing the version-1 JSON contract (`docs/formats.md`), atomic saves and
//! PLY export.
//!
//! Reading is strict: every file that breaks the contract is rejected with one line naming
//! the file and the JSON path of the offending field (or the line and column of a syntax
//! error), never a panic and never a NaN carried on. Parsing is typed (no intermediate
//! `serde_json::Value`), with `serde_path_to_error` recording paths; the contract's checks
//! run after the parse. Unknown fields are ignored at every level (later versions may add
//! fields); those of `lidar`, `rail` and of a calibration are kept for a lossless round trip.
//!
//! Decisions the contract leaves open:
//! - A range of 0, negative or not finite is an invalid return: kept as read, skipped by
//!   [`crate::model::Scan::is_valid`], with one warning when negative ranges are present.
//! - `sphere_radius_mm` may be absent (sessions of other objects);
//!   [`LoadedSession::require_sphere_radius`] is what the calibration path calls.
//! - A stored `direction` must have a norm within [`UNIT_NORM_TOLERANCE`] of 1 and its
//!   `v_z` must not contradict `rail_toward`; it is normalised when read.
//! - A leading UTF-8 byte-order mark is skipped; `null` is never taken for "absent".
//!
//! ```
//! use railcal::files::parse_session;
//!
//! let text = r#"{"format": "railcal-session", "version": 1, "sphere_radius_mm": 114,
//!   "stops": [{"rail_mm": 0, "scans": [{"angle_deg": [0, 0.72], "range_mm": [812.25, "abc"]}]}]}"#;
//! let e = parse_session(text.as_bytes(), "paper.json").unwrap_err();
//! assert_eq!(e.json_path(), Some("stops[0].scans[0].range_mm[1]"));
//! assert_eq!(
//!     e.to_string(),
//!     r#"paper.json: stops[0].scans[0].range_mm[1]: expected a number, found a string "abc""#
//! );
//!
//! // With a 0 there instead (an invalid return), the file is accepted.
//! let fixed = text.replace("\"abc\"", "0");
//! let loaded = parse_session(fixed.as_bytes(), "paper.json").unwrap();
//! assert_eq!(loaded.session.stops[0].valid_count(), 1);
//! assert!(loaded.warnings.is_empty());
//! ```
//!
//! Writing checks the same contract first (so what is written can be read back), puts
//! `format` and `version` first, and goes through [`write_atomic`].

mod atomic;
mod calibration;
pub(crate) mod de;
mod error;
mod journal;
pub mod pcd;
pub mod ply;
pub mod provenance;
pub mod ros;
mod session;

pub use atomic::write_atomic;
pub use calibration::{
    UNIT_NORM_TOLERANCE, calibration_to_json, parse_calibration, read_calibration,
    validate_calibration, write_calibration,
};
pub use error::{FileError, IoOp};
pub use journal::{
    CaptureJournal, JOURNAL_FORMAT, Recovered, SYNC_INTERVAL, journal_path, journal_stop_count,
    recover,
};
pub use session::{
    LoadedSession, MAX_ABS_RAIL_MM, MAX_TRACK_SHORTFALL_S, parse_session, read_session,
    session_to_json, validate_session, write_session,
};
