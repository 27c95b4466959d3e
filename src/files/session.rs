//! The `railcal-session` file: reading (typed parse, then the contract's checks, with
//! JSON paths) and writing (one stop per line).

use std::path::Path;

use serde::de::{self, Deserializer, MapAccess};
use serde::ser::{SerializeMap, SerializeStruct, Serializer};
use serde::{Deserialize, Serialize};

use super::atomic::write_atomic;
use super::de::{
    self as fde, ExpectFormat, ExpectVersion, MotionTag, NumVec, Object, SESSION_FORMAT, SeqOf,
    Text, Toward, VERSION, deserialize_object, keep, set, set_seeded, skip,
};
use super::error::{FileError, Invalid, IoOp};
use crate::model::{LidarInfo, Motion, RailInfo, RailTrack, Scan, Session, Stop};

/// Largest |rail_mm| accepted (10 km): anything beyond is a unit or driver error.
pub const MAX_ABS_RAIL_MM: f64 = 1e7;

/// A session read from a file, with the warnings about what it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedSession {
    /// The session, checked against the contract.
    pub session: Session,
    /// Things that are allowed but worth telling the user, e.g. a stop with no valid return.
    pub warnings: Vec<String>,
    /// The file name (or other source name) it was read from, for later messages.
    pub source: String,
}

impl LoadedSession {
    /// The sphere radius, which calibrating needs; sessions of other objects may omit it.
    ///
    /// # Errors
    /// `sphere_radius_mm: missing: needed to calibrate` when the session has none.
    pub fn require_sphere_radius(&self) -> Result<f64, FileError> {
        self.session.sphere_radius_mm.ok_or_else(|| {
            Invalid::new("sphere_radius_mm", "missing: needed to calibrate").in_file(&self.source)
        })
    }
}

/// Reads and checks a session file.
///
/// # Errors
/// A [`FileError`] naming the file and the offending field for anything that breaks the
/// contract of `docs/formats.md`, or the OS error when the file cannot be read.
pub fn read_session(path: &Path) -> Result<LoadedSession, FileError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| FileError::io(&name, IoOp::Read, e))?;
    let mut loaded = parse_session(&bytes, &name)?;
    let journal = super::journal_path(path);
    if journal.exists() {
        loaded.warnings.push(format!(
            "{} is beside this file: a capture into it is running, or was interrupted; what it recorded since is in the journal (running the same capture again folds it in)",
            journal.display()
        ));
    }
    Ok(loaded)
}

/// Parses and checks session bytes; `source` names them in messages (usually the file name).
///
/// Ranges of 0, negative or not finite are invalid returns: kept as they are, skipped by
/// [`Scan::is_valid`], never an error. A stop with no valid return gives a warning, and so
/// does a session with none at all (a covered lidar's recording is kept; solving it fails
/// later with its own message).
///
/// # Errors
/// See [`read_session`].
pub fn parse_session(bytes: &[u8], source: &str) -> Result<LoadedSession, FileError> {
    let raw: RawSession = fde::parse_json(bytes, source)?;
    let session = raw.into_session().map_err(|e| e.in_file(source))?;
    let warnings = check_session(&session).map_err(|e| e.in_file(source))?;
    Ok(LoadedSession {
        session,
        warnings,
        source: source.to_owned(),
    })
}

/// Checks a session built in memory against the contract, as [`write_session`] does.
/// Returns the warnings a reader of the written file would get.
///
/// # Errors
/// The first violation, with its JSON path; `source` names the session in the message.
pub fn validate_session(s: &Session, source: &str) -> Result<Vec<String>, FileError> {
    check_session(s).map_err(|e| e.in_file(source))
}

/// Writes a session file atomically, after checking it against the contract (so that
/// what is written can be read back). Non-finite ranges are written as 0 (both mean an
/// invalid return).
///
/// # Errors
/// A contract violation (e.g. no stops, a NaN angle), or the OS error.
pub fn write_session(path: &Path, s: &Session) -> Result<(), FileError> {
    let name = path.display().to_string();
    check_session(s).map_err(|e| e.in_file(&name))?;
    write_atomic(path, session_to_json(s).as_bytes())
}

/// The session as a version-1 file: `format` and `version` first, then the fields in the
/// order of `docs/formats.md`, one stop per line with compact arrays. Does not check the
/// session (see [`validate_session`]). Non-finite ranges are written as 0.
pub fn session_to_json(s: &Session) -> String {
    let mut out = String::with_capacity(64 + 20 * s.stops.iter().map(len_hint).sum::<usize>());
    out.push_str("{\n");
    field_line(&mut out, "format", &compact(SESSION_FORMAT));
    field_line(&mut out, "version", &VERSION.to_string());
    if let Some(r) = s.sphere_radius_mm {
        field_line(&mut out, "sphere_radius_mm", &compact(&r));
    }
    field_line(&mut out, "rail_toward", &compact(s.rail_toward.as_str()));
    if let Some(t) = &s.captured_utc {
        field_line(&mut out, "captured_utc", &compact(t));
    }
    if let Some(lidar) = &s.lidar {
        field_line(&mut out, "lidar", &compact(lidar));
    }
    if let Some(rail) = &s.rail {
        field_line(&mut out, "rail", &compact(rail));
    }
    if let Some(notes) = &s.notes {
        field_line(&mut out, "notes", &compact(notes));
    }
    if s.motion != Motion::StopAndGo {
        field_line(&mut out, "motion", &compact(s.motion.as_str()));
    }
    if let Some(track) = &s.rail_track {
        field_line(&mut out, "rail_track", &compact(track));
    }
    out.push_str("  \"stops\": [");
    for (k, stop) in s.stops.iter().enumerate() {
        out.push_str(if k == 0 { "\n    " } else { ",\n    " });
        out.push_str(&stop_to_json(stop));
    }
    out.push_str(if s.stops.is_empty() {
        "]\n}\n"
    } else {
        "\n  ]\n}\n"
    });
    out
}

/// One stop as compact JSON, exactly as a session file holds it (non-finite ranges as 0).
pub(crate) fn stop_to_json(stop: &Stop) -> String {
    compact(&StopOut(stop))
}

/// Appends `  "key": json,` and a newline.
pub(crate) fn field_line(out: &mut String, key: &str, json: &str) {
    out.push_str("  \"");
    out.push_str(key);
    out.push_str("\": ");
    out.push_str(json);
    out.push_str(",\n");
}

/// Number of values a stop holds, to size output buffers.
fn len_hint(stop: &Stop) -> usize {
    stop.scans.iter().map(|s| 2 * s.range_mm.len()).sum()
}

/// Compact JSON of a value that cannot fail to serialize (no maps with non-string keys).
fn compact<T: Serialize + ?Sized>(v: &T) -> String {
    // Infallible: these types have only string map keys and no failing Serialize impl, and
    // writing into a String does no I/O.
    serde_json::to_string(v).expect("plain data serializes to a String")
}

// ---------------------------------------------------------------------------------------
// Reading.

#[derive(Default)]
struct RawSession {
    format: Option<()>,
    version: Option<()>,
    sphere_radius_mm: Option<fde::Num>,
    rail_toward: Option<Toward>,
    captured_utc: Option<Text>,
    lidar: Option<LidarInfo>,
    rail: Option<RailInfo>,
    notes: Option<Text>,
    motion: Option<MotionTag>,
    rail_track: Option<RawTrack>,
    stops: Option<SeqOf<RawStop>>,
}

impl Object for RawSession {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "format" => set_seeded(&mut self.format, key, ExpectFormat(SESSION_FORMAT), map),
            "version" => set_seeded(&mut self.version, key, ExpectVersion, map),
            "sphere_radius_mm" => set(&mut self.sphere_radius_mm, key, map),
            "rail_toward" => set(&mut self.rail_toward, key, map),
            "captured_utc" => set(&mut self.captured_utc, key, map),
            "lidar" => set(&mut self.lidar, key, map),
            "rail" => set(&mut self.rail, key, map),
            "notes" => set(&mut self.notes, key, map),
            "motion" => set(&mut self.motion, key, map),
            "rail_track" => set(&mut self.rail_track, key, map),
            "stops" => set(&mut self.stops, key, map),
            _ => skip(map),
        }
    }
}

impl<'de> Deserialize<'de> for RawSession {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

#[derive(Default)]
struct RawStop {
    rail_mm: Option<fde::Num>,
    scans: Option<SeqOf<RawScan>>,
}

impl Object for RawStop {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "rail_mm" => set(&mut self.rail_mm, key, map),
            "scans" => set(&mut self.scans, key, map),
            _ => skip(map),
        }
    }
}

impl<'de> Deserialize<'de> for RawStop {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

#[derive(Default)]
struct RawScan {
    angle_deg: Option<NumVec>,
    range_mm: Option<NumVec>,
    intensity: Option<NumVec>,
    t_s: Option<NumVec>,
}

impl Object for RawScan {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "angle_deg" => set(&mut self.angle_deg, key, map),
            "range_mm" => set(&mut self.range_mm, key, map),
            "intensity" => set(&mut self.intensity, key, map),
            "t_s" => set(&mut self.t_s, key, map),
            _ => skip(map),
        }
    }
}

impl<'de> Deserialize<'de> for RawScan {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

#[derive(Default)]
struct RawTrack {
    t_s: Option<NumVec>,
    rail_mm: Option<NumVec>,
}

impl Object for RawTrack {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "t_s" => set(&mut self.t_s, key, map),
            "rail_mm" => set(&mut self.rail_mm, key, map),
            _ => skip(map),
        }
    }
}

impl<'de> Deserialize<'de> for RawTrack {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

impl Object for LidarInfo {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "model" => set_text(&mut self.model, key, map),
            "range_resolution_mm" => set_num(&mut self.range_resolution_mm, key, map),
            "angle_step_deg" => set_num(&mut self.angle_step_deg, key, map),
            _ => keep(&mut self.extra, key, map),
        }
    }
}

impl Object for RailInfo {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "model" => set_text(&mut self.model, key, map),
            "axis" => set_text(&mut self.axis, key, map),
            _ => keep(&mut self.extra, key, map),
        }
    }
}

fn set_text<'de, A: MapAccess<'de>>(
    slot: &mut Option<String>,
    key: &str,
    map: &mut A,
) -> Result<(), A::Error> {
    let mut t: Option<Text> = slot.take().map(Text);
    let r = set(&mut t, key, map);
    *slot = t.map(|t| t.0);
    r
}

fn set_num<'de, A: MapAccess<'de>>(
    slot: &mut Option<f64>,
    key: &str,
    map: &mut A,
) -> Result<(), A::Error> {
    let mut n: Option<fde::Num> = slot.take().map(fde::Num);
    let r = set(&mut n, key, map);
    *slot = n.map(|n| n.0);
    r
}

/// Reads the `lidar` object of a session file (unknown fields go to `extra`).
impl<'de> Deserialize<'de> for LidarInfo {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

/// Reads the `rail` object of a session file (unknown fields go to `extra`).
impl<'de> Deserialize<'de> for RailInfo {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

impl RawSession {
    fn into_session(self) -> Result<Session, Invalid> {
        if self.format.is_none() {
            return Err(Invalid::new(
                "format",
                format!("missing: not a railcal file (expected \"format\": \"{SESSION_FORMAT}\")"),
            ));
        }
        if self.version.is_none() {
            return Err(Invalid::new("version", "missing"));
        }
        let Some(SeqOf(raw_stops)) = self.stops else {
            return Err(Invalid::new(
                "stops",
                "missing: a session needs at least one stop",
            ));
        };
        let mut stops = Vec::with_capacity(raw_stops.len());
        for (k, raw) in raw_stops.into_iter().enumerate() {
            let Some(fde::Num(rail_mm)) = raw.rail_mm else {
                return Err(Invalid::new(format!("stops[{k}].rail_mm"), "missing"));
            };
            let Some(SeqOf(raw_scans)) = raw.scans else {
                return Err(Invalid::new(format!("stops[{k}].scans"), "missing"));
            };
            let mut scans = Vec::with_capacity(raw_scans.len());
            for (j, scan) in raw_scans.into_iter().enumerate() {
                let Some(NumVec(angle_deg)) = scan.angle_deg else {
                    return Err(Invalid::new(
                        format!("stops[{k}].scans[{j}].angle_deg"),
                        "missing",
                    ));
                };
                let Some(NumVec(range_mm)) = scan.range_mm else {
                    return Err(Invalid::new(
                        format!("stops[{k}].scans[{j}].range_mm"),
                        "missing",
                    ));
                };
                scans.push(Scan {
                    angle_deg,
                    range_mm,
                    intensity: scan.intensity.map(|v| v.0),
                    t_s: scan.t_s.map(|v| v.0),
                });
            }
            stops.push(Stop { rail_mm, scans });
        }
        let rail_track = match self.rail_track {
            None => None,
            Some(raw) => {
                let Some(NumVec(t_s)) = raw.t_s else {
                    return Err(Invalid::new("rail_track.t_s", "missing"));
                };
                let Some(NumVec(rail_mm)) = raw.rail_mm else {
                    return Err(Invalid::new("rail_track.rail_mm", "missing"));
                };
                Some(RailTrack { t_s, rail_mm })
            }
        };
        Ok(Session {
            sphere_radius_mm: self.sphere_radius_mm.map(|n| n.0),
            rail_toward: self.rail_toward.map(|t| t.0).unwrap_or_default(),
            lidar: self.lidar,
            rail: self.rail,
            notes: self.notes.map(|t| t.0),
            captured_utc: self.captured_utc.map(|t| t.0),
            motion: self.motion.map(|m| m.0).unwrap_or_default(),
            rail_track,
            stops,
        })
    }
}

/// The contract's checks on a session (read or about to be written). Returns warnings.
pub(crate) fn check_session(s: &Session) -> Result<Vec<String>, Invalid> {
    let mut warnings = Vec::new();
    if let Some(r) = s.sphere_radius_mm
        && !(r.is_finite() && r > 0.0)
    {
        return Err(Invalid::new(
            "sphere_radius_mm",
            format!("must be a positive number of mm, found {r}"),
        ));
    }
    if let Some(lidar) = &s.lidar {
        for (name, v) in [
            ("range_resolution_mm", lidar.range_resolution_mm),
            ("angle_step_deg", lidar.angle_step_deg),
        ] {
            if let Some(v) = v
                && !v.is_finite()
            {
                return Err(Invalid::new(
                    format!("lidar.{name}"),
                    format!("not finite ({v})"),
                ));
            }
        }
    }
    if s.stops.is_empty() {
        return Err(Invalid::new(
            "stops",
            "empty: a session needs at least one stop",
        ));
    }
    let mut total_valid = 0usize;
    let mut negative = 0usize;
    let mut first_negative: Option<(String, f64)> = None;
    for (k, stop) in s.stops.iter().enumerate() {
        let r = stop.rail_mm;
        if !r.is_finite() {
            return Err(Invalid::new(
                format!("stops[{k}].rail_mm"),
                format!("not finite ({r})"),
            ));
        }
        if r.abs() > MAX_ABS_RAIL_MM {
            return Err(Invalid::new(
                format!("stops[{k}].rail_mm"),
                format!("{r} is out of range (|rail_mm| must be at most {MAX_ABS_RAIL_MM:e} mm)"),
            ));
        }
        if stop.scans.is_empty() {
            return Err(Invalid::new(
                format!("stops[{k}].scans"),
                "empty: a stop needs at least one scan",
            ));
        }
        let mut stop_valid = 0usize;
        let mut stop_returns = 0usize;
        for (j, scan) in stop.scans.iter().enumerate() {
            let (na, nr) = (scan.angle_deg.len(), scan.range_mm.len());
            if na != nr {
                return Err(Invalid::new(
                    format!("stops[{k}].scans[{j}]"),
                    format!(
                        "angle_deg has {na} values but range_mm has {nr}: they must be parallel"
                    ),
                ));
            }
            if let Some(intensity) = &scan.intensity
                && intensity.len() != na
            {
                return Err(Invalid::new(
                    format!("stops[{k}].scans[{j}].intensity"),
                    format!(
                        "has {} values but angle_deg has {na}: they must be parallel",
                        intensity.len()
                    ),
                ));
            }
            if let Some(t_s) = &scan.t_s {
                check_scan_times(&format!("stops[{k}].scans[{j}].t_s"), t_s, na)?;
            } else if s.motion == Motion::Continuous {
                return Err(Invalid::new(
                    format!("stops[{k}].scans[{j}].t_s"),
                    "missing: every scan of a continuous session needs the time of each return",
                ));
            }
            if let Some(i) = scan.angle_deg.iter().position(|a| !a.is_finite()) {
                return Err(Invalid::new(
                    format!("stops[{k}].scans[{j}].angle_deg[{i}]"),
                    format!("not finite ({})", scan.angle_deg[i]),
                ));
            }
            if let Some(intensity) = &scan.intensity
                && let Some(i) = intensity.iter().position(|a| !a.is_finite())
            {
                return Err(Invalid::new(
                    format!("stops[{k}].scans[{j}].intensity[{i}]"),
                    format!("not finite ({})", intensity[i]),
                ));
            }
            for (i, &r) in scan.range_mm.iter().enumerate() {
                if r.is_finite() && r > 0.0 {
                    stop_valid += 1;
                } else if r < 0.0 {
                    negative += 1;
                    if first_negative.is_none() {
                        first_negative = Some((format!("stops[{k}].scans[{j}].range_mm[{i}]"), r));
                    }
                }
            }
            stop_returns += nr;
        }
        if stop_valid == 0 {
            warnings.push(format!(
                "stops[{k}]: no valid return (all {stop_returns} ranges are 0 or invalid); the stop is kept but contributes nothing"
            ));
        }
        total_valid += stop_valid;
    }
    if let Some((path, r)) = first_negative {
        warnings.push(format!(
            "{path}: negative range {r} treated as an invalid return ({negative} negative range{} in the session)",
            if negative == 1 { "" } else { "s" }
        ));
    }
    if total_valid == 0 {
        warnings.push(
            "stops: no valid return in the whole session (every range is 0, negative or not finite): a covered or still-starting lidar? The session is kept, but nothing can be solved from it"
                .to_owned(),
        );
    }
    match &s.rail_track {
        Some(track) => check_track(track, s)?,
        None if s.motion == Motion::Continuous => {
            return Err(Invalid::new(
                "rail_track",
                "missing: a continuous session needs the rail's reported positions and their times",
            ));
        }
        None => {}
    }
    Ok(warnings)
}

/// How far the rail track may fall short of the scans' times at either end, seconds: the
/// largest lidar-rail time offset the contract allows for ("covering every scan's returns
/// to within the latency"). The solver extends the track's end intervals beyond it.
pub const MAX_TRACK_SHORTFALL_S: f64 = 0.5;

/// A scan's `t_s`: as many values as returns, finite, non-decreasing.
fn check_scan_times(path: &str, t_s: &[f64], returns: usize) -> Result<(), Invalid> {
    if t_s.len() != returns {
        return Err(Invalid::new(
            path,
            format!(
                "has {} values but angle_deg has {returns}: they must be parallel",
                t_s.len()
            ),
        ));
    }
    if let Some(i) = t_s.iter().position(|t| !t.is_finite()) {
        return Err(Invalid::new(
            format!("{path}[{i}]"),
            format!("not finite ({})", t_s[i]),
        ));
    }
    if let Some(i) = t_s.windows(2).position(|w| w[1] < w[0]) {
        return Err(Invalid::new(
            format!("{path}[{}]", i + 1),
            format!(
                "{} s comes after {} s: the times within a scan must not decrease",
                t_s[i + 1],
                t_s[i]
            ),
        ));
    }
    Ok(())
}

/// The rail track: parallel arrays, at least two reports, finite, times strictly
/// increasing, and covering every scan's returns to within [`MAX_TRACK_SHORTFALL_S`].
fn check_track(track: &RailTrack, s: &Session) -> Result<(), Invalid> {
    let (nt, nx) = (track.t_s.len(), track.rail_mm.len());
    if nt != nx {
        return Err(Invalid::new(
            "rail_track",
            format!("t_s has {nt} values but rail_mm has {nx}: they must be parallel"),
        ));
    }
    if nt < 2 {
        return Err(Invalid::new(
            "rail_track.t_s",
            format!("{nt} report(s): a track needs at least two to interpolate"),
        ));
    }
    if let Some(i) = track.t_s.iter().position(|t| !t.is_finite()) {
        return Err(Invalid::new(
            format!("rail_track.t_s[{i}]"),
            format!("not finite ({})", track.t_s[i]),
        ));
    }
    if let Some(i) = track
        .rail_mm
        .iter()
        .position(|x| !x.is_finite() || x.abs() > MAX_ABS_RAIL_MM)
    {
        return Err(Invalid::new(
            format!("rail_track.rail_mm[{i}]"),
            format!(
                "{} is not finite or out of range (|rail_mm| must be at most {MAX_ABS_RAIL_MM:e} mm)",
                track.rail_mm[i]
            ),
        ));
    }
    if let Some(i) = track.t_s.windows(2).position(|w| w[1] <= w[0]) {
        return Err(Invalid::new(
            format!("rail_track.t_s[{}]", i + 1),
            format!(
                "{} s does not come after {} s: the track's times must be strictly increasing",
                track.t_s[i + 1],
                track.t_s[i]
            ),
        ));
    }
    let (first, last) = (track.t_s[0], track.t_s[nt - 1]);
    for (k, stop) in s.stops.iter().enumerate() {
        for (j, scan) in stop.scans.iter().enumerate() {
            let Some(t_s) = &scan.t_s else { continue };
            let (Some(&t0), Some(&t1)) = (t_s.first(), t_s.last()) else {
                continue;
            };
            let outside = if t0 < first - MAX_TRACK_SHORTFALL_S {
                Some((0, t0))
            } else if t1 > last + MAX_TRACK_SHORTFALL_S {
                Some((t_s.len() - 1, t1))
            } else {
                None
            };
            if let Some((i, t)) = outside {
                return Err(Invalid::new(
                    "rail_track.t_s",
                    format!(
                        "the track covers {first} s to {last} s but stops[{k}].scans[{j}].t_s[{i}] is at {t} s (more than {MAX_TRACK_SHORTFALL_S} s outside it)"
                    ),
                ));
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Writing.

/// Known fields first, then `extra` (skipping any key that would duplicate a known one).
impl Serialize for LidarInfo {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let l = self;
        let mut m = ser.serialize_map(None)?;
        if let Some(v) = &l.model {
            m.serialize_entry("model", v)?;
        }
        if let Some(v) = &l.range_resolution_mm {
            m.serialize_entry("range_resolution_mm", v)?;
        }
        if let Some(v) = &l.angle_step_deg {
            m.serialize_entry("angle_step_deg", v)?;
        }
        for (k, v) in &l.extra {
            if !matches!(
                k.as_str(),
                "model" | "range_resolution_mm" | "angle_step_deg"
            ) {
                m.serialize_entry(k, v)?;
            }
        }
        m.end()
    }
}

/// Known fields first, then `extra` (skipping any key that would duplicate a known one).
impl Serialize for RailInfo {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let r = self;
        let mut m = ser.serialize_map(None)?;
        if let Some(v) = &r.model {
            m.serialize_entry("model", v)?;
        }
        if let Some(v) = &r.axis {
            m.serialize_entry("axis", v)?;
        }
        for (k, v) in &r.extra {
            if !matches!(k.as_str(), "model" | "axis") {
                m.serialize_entry(k, v)?;
            }
        }
        m.end()
    }
}

struct StopOut<'a>(&'a Stop);

impl Serialize for StopOut<'_> {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let mut st = ser.serialize_struct("Stop", 2)?;
        st.serialize_field("rail_mm", &self.0.rail_mm)?;
        let scans: Vec<ScanOut<'_>> = self.0.scans.iter().map(ScanOut).collect();
        st.serialize_field("scans", &scans)?;
        st.end()
    }
}

struct ScanOut<'a>(&'a Scan);

impl Serialize for ScanOut<'_> {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let s = self.0;
        let n = 2 + usize::from(s.intensity.is_some()) + usize::from(s.t_s.is_some());
        let mut st = ser.serialize_struct("Scan", n)?;
        st.serialize_field("angle_deg", &s.angle_deg)?;
        st.serialize_field("range_mm", &RangesOut(&s.range_mm))?;
        if let Some(i) = &s.intensity {
            st.serialize_field("intensity", i)?;
        }
        if let Some(t) = &s.t_s {
            st.serialize_field("t_s", t)?;
        }
        st.end()
    }
}

/// Ranges with every non-finite value written as 0 (JSON has no NaN; both are invalid).
struct RangesOut<'a>(&'a [f64]);

impl Serialize for RangesOut<'_> {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        if self.0.iter().all(|r| r.is_finite()) {
            self.0.serialize(ser)
        } else {
            ser.collect_seq(self.0.iter().map(|&r| if r.is_finite() { r } else { 0.0 }))
        }
    }
}

/// A session serializes as its version-1 file form (`format` and `version` first).
impl Serialize for Session {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let mut m = ser.serialize_map(None)?;
        m.serialize_entry("format", SESSION_FORMAT)?;
        m.serialize_entry("version", &VERSION)?;
        if let Some(r) = &self.sphere_radius_mm {
            m.serialize_entry("sphere_radius_mm", r)?;
        }
        m.serialize_entry("rail_toward", self.rail_toward.as_str())?;
        if let Some(t) = &self.captured_utc {
            m.serialize_entry("captured_utc", t)?;
        }
        if let Some(l) = &self.lidar {
            m.serialize_entry("lidar", l)?;
        }
        if let Some(r) = &self.rail {
            m.serialize_entry("rail", r)?;
        }
        if let Some(n) = &self.notes {
            m.serialize_entry("notes", n)?;
        }
        if self.motion != Motion::StopAndGo {
            m.serialize_entry("motion", self.motion.as_str())?;
        }
        if let Some(t) = &self.rail_track {
            m.serialize_entry("rail_track", t)?;
        }
        let stops: Vec<StopOut<'_>> = self.stops.iter().map(StopOut).collect();
        m.serialize_entry("stops", &stops)?;
        m.end()
    }
}

/// A session deserializes from its version-1 file form, with the same checks as
/// [`parse_session`] (warnings are dropped).
impl<'de> Deserialize<'de> for Session {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = RawSession::deserialize(d)?;
        let s = raw.into_session().map_err(de::Error::custom)?;
        check_session(&s).map_err(de::Error::custom)?;
        Ok(s)
    }
}
