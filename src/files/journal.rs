//! The capture journal: an append-only log beside a session file that a capture writes
//! as it goes, so that saving a revolution costs the same whether it is the first or the
//! two-thousandth, and so that a kill at any moment loses nothing that was written.
//!
//! Rewriting the whole session after every stop, as an atomic save must, is quadratic over
//! a long capture. Instead a capture [creates](CaptureJournal::create) `<session>.journal`
//! holding everything the session already has, [appends](CaptureJournal::append_stop) one
//! line per stop (and per chunk of rail track), and at the end
//! [compacts](CaptureJournal::compact) it into the session file (one atomic write) and
//! removes it. A later run that finds a journal [recovers](recover) it first: the journal
//! is self-contained, so recovery is "write what it holds as the session", which is
//! idempotent (a kill between the compaction's rename and the journal's removal only means
//! the same content is written again).
//!
//! Why a kill cannot corrupt it:
//! - The journal is created whole by an atomic write ([`write_atomic`]): it either exists
//!   with its header and base, or not at all.
//! - Each record is one `write` of one line ending in `\n`, to a file opened for append. A
//!   process killed inside that `write` leaves at most a prefix of the last line, without
//!   its newline: [`recover`] drops a last line that has no newline (and says so). Every
//!   earlier line was completed before the next was started.
//! - The session file itself is only ever replaced atomically.
//!
//! The data is flushed to the disk ([`std::fs::File::sync_data`]) at most every
//! [`SYNC_INTERVAL`], so a power cut may lose the last second; a killed process loses
//! nothing it wrote (the kernel holds it).
//!
//! Format (JSON Lines, ours, not part of the contract in `docs/formats.md`): line 1
//! `{"format":"railcal-journal","version":1,"session":{…}}` (the session's fields without
//! `stops` and `rail_track`), then lines `{"stop":{…}}` (a stop as in a session file) and
//! `{"track":{"t_s":[…],"rail_mm":[…]}}` (rail reports, in order; chunks concatenate).

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::atomic::write_atomic;
use super::error::{FileError, Invalid, IoOp};
use super::session::{parse_session, session_to_json, stop_to_json, write_session};
use crate::model::{RailTrack, Session, Stop};

/// The `format` of a journal's first line.
pub const JOURNAL_FORMAT: &str = "railcal-journal";
/// Longest time between flushes of the journal to the disk.
pub const SYNC_INTERVAL: Duration = Duration::from_secs(1);

const STOP_PREFIX: &str = "{\"stop\":";
const TRACK_PREFIX: &str = "{\"track\":";

/// The journal of the session file `out`: `out` with `.journal` appended.
///
/// ```
/// use railcal::files::journal_path;
/// assert_eq!(journal_path("run/s.json".as_ref()), std::path::Path::new("run/s.json.journal"));
/// ```
#[must_use]
pub fn journal_path(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".journal");
    PathBuf::from(name)
}

/// An open capture journal (see the module docs).
#[derive(Debug)]
pub struct CaptureJournal {
    path: PathBuf,
    file: File,
    last_sync: Instant,
    line: String,
}

impl CaptureJournal {
    /// Creates the journal of `out` holding `session` (its stops and track may be empty).
    /// An existing journal is replaced: [`recover`] it first.
    ///
    /// # Errors
    /// The OS error, naming the journal.
    pub fn create(out: &Path, session: &Session) -> Result<Self, FileError> {
        let path = journal_path(out);
        let name = path.display().to_string();
        let mut text = header_line(session);
        for stop in &session.stops {
            text.push_str(STOP_PREFIX);
            text.push_str(&stop_to_json(stop));
            text.push_str("}\n");
        }
        if let Some(track) = &session.rail_track
            && !track.t_s.is_empty()
        {
            push_track_line(&mut text, &track.t_s, &track.rail_mm);
        }
        write_atomic(&path, text.as_bytes())?;
        let file = OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| FileError::io(&name, IoOp::Write, e))?;
        Ok(Self {
            path,
            file,
            last_sync: Instant::now(),
            line: String::new(),
        })
    }

    /// The journal's path.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one stop (one line, one `write`).
    ///
    /// # Errors
    /// The OS error (e.g. the disk is full), naming the journal.
    pub fn append_stop(&mut self, stop: &Stop) -> Result<(), FileError> {
        self.line.clear();
        self.line.push_str(STOP_PREFIX);
        self.line.push_str(&stop_to_json(stop));
        self.line.push_str("}\n");
        self.write_line()
    }

    /// Appends rail reports (received at `t_s`, at `rail_mm`; parallel, in order, later
    /// than every report appended before). Nothing is written for none.
    ///
    /// # Errors
    /// As [`append_stop`](Self::append_stop).
    pub fn append_track(&mut self, t_s: &[f64], rail_mm: &[f64]) -> Result<(), FileError> {
        if t_s.is_empty() {
            return Ok(());
        }
        self.line.clear();
        push_track_line(&mut self.line, t_s, rail_mm);
        self.write_line()
    }

    fn write_line(&mut self) -> Result<(), FileError> {
        let name = || self.path.display().to_string();
        self.file
            .write_all(self.line.as_bytes())
            .map_err(|e| FileError::io(&name(), IoOp::Write, e))?;
        if self.last_sync.elapsed() >= SYNC_INTERVAL {
            self.file
                .sync_data()
                .map_err(|e| FileError::io(&name(), IoOp::Sync, e))?;
            self.last_sync = Instant::now();
        }
        Ok(())
    }

    /// Writes `session` (what the journal holds, kept in memory by the writer) as the
    /// session file `out`, atomically, then removes the journal.
    ///
    /// # Errors
    /// The session breaks the contract, or the OS error. The journal is left in place
    /// (with everything in it) when the session file could not be written.
    pub fn compact(self, out: &Path, session: &Session) -> Result<(), FileError> {
        write_session(out, session)?;
        drop(self.file);
        std::fs::remove_file(&self.path)
            .map_err(|e| FileError::io(&self.path.display().to_string(), IoOp::Write, e))
    }
}

/// What [`recover`] folded into the session file.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    /// Stops in the session file now.
    pub stops: usize,
    /// Rail reports in its track now.
    pub track_reports: usize,
    /// Whether a last line cut short by the kill was dropped.
    pub dropped_torn_line: bool,
}

/// Folds the journal of an interrupted capture into the session file `out` (atomically)
/// and removes it. `Ok(None)` when there is no journal, or when it holds no stop (it is
/// removed then, and `out` is left alone).
///
/// # Errors
/// A journal that is not one (first line), a record that breaks the session contract
/// (naming the journal and the field), or the OS error. The journal is kept on error.
pub fn recover(out: &Path) -> Result<Option<Recovered>, FileError> {
    let path = journal_path(out);
    let name = path.display().to_string();
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(FileError::io(&name, IoOp::Read, e)),
    };
    let text = String::from_utf8_lossy(&bytes);
    let dropped_torn_line = !text.is_empty() && !text.ends_with('\n');
    let mut lines = text.split_inclusive('\n').filter(|l| l.ends_with('\n'));
    let header = lines.next().unwrap_or_default();
    let mut session_json = parse_header(header, &name)?;
    let mut stops = Vec::new();
    let mut track = RailTrack::default();
    for (k, line) in lines.enumerate() {
        let line = line.trim_end();
        let line_no = k + 2;
        if let Some(stop) = line
            .strip_prefix(STOP_PREFIX)
            .and_then(|s| s.strip_suffix('}'))
        {
            stops.push(stop);
        } else if let Some(t) = line
            .strip_prefix(TRACK_PREFIX)
            .and_then(|s| s.strip_suffix('}'))
        {
            let chunk: RailTrack = serde_json::from_str(t).map_err(|e| {
                Invalid::new(
                    format!("line {line_no}"),
                    format!("a bad track record: {e}"),
                )
                .in_file(&name)
            })?;
            track.t_s.extend(chunk.t_s);
            track.rail_mm.extend(chunk.rail_mm);
        } else {
            return Err(Invalid::new(
                format!("line {line_no}"),
                "neither a stop nor a track record",
            )
            .in_file(&name));
        }
    }
    if stops.is_empty() {
        std::fs::remove_file(&path).map_err(|e| FileError::io(&name, IoOp::Write, e))?;
        return Ok(None);
    }
    // The session document: the header's fields, the track, the stops as written.
    session_json.pop(); // the header object's closing brace
    if !track.t_s.is_empty() {
        session_json.push_str(",\"rail_track\":");
        session_json.push_str(&serde_json::to_string(&track).unwrap_or_default());
    }
    session_json.push_str(",\"stops\":[");
    session_json.push_str(&stops.join(","));
    session_json.push_str("]}");
    let loaded = parse_session(session_json.as_bytes(), &name)?;
    write_session(out, &loaded.session)?;
    std::fs::remove_file(&path).map_err(|e| FileError::io(&name, IoOp::Write, e))?;
    Ok(Some(Recovered {
        stops: loaded.session.stops.len(),
        track_reports: track.t_s.len(),
        dropped_torn_line,
    }))
}

/// Stops held by the journal of `out` (complete lines only; 0 when there is none): what a
/// capture in progress has on disk.
#[must_use]
pub fn journal_stop_count(out: &Path) -> usize {
    std::fs::read(journal_path(out)).map_or(0, |bytes| {
        bytes
            .split_inclusive(|&b| b == b'\n')
            .filter(|l| l.ends_with(b"\n") && l.starts_with(STOP_PREFIX.as_bytes()))
            .count()
    })
}

/// The journal's first line: the session's fields without its stops and track.
fn header_line(session: &Session) -> String {
    let meta = Session {
        stops: Vec::new(),
        rail_track: None,
        ..session.clone()
    };
    let mut fields: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&session_to_json(&meta)).unwrap_or_default();
    fields.remove("stops");
    let mut header = serde_json::Map::new();
    header.insert("format".into(), JOURNAL_FORMAT.into());
    header.insert("version".into(), 1.into());
    header.insert("session".into(), fields.into());
    let mut line = serde_json::Value::Object(header).to_string();
    line.push('\n');
    line
}

/// The session object of a header line, as compact JSON text.
fn parse_header(line: &str, name: &str) -> Result<String, FileError> {
    let bad = |m: &str| Invalid::new("line 1", m.to_owned()).in_file(name);
    let mut header: serde_json::Map<String, serde_json::Value> = serde_json::from_str(line)
        .map_err(|_| bad("not a railcal capture journal (its first line is not a header)"))?;
    if header.get("format").and_then(|f| f.as_str()) != Some(JOURNAL_FORMAT) {
        return Err(bad("not a railcal capture journal (format)"));
    }
    if header.get("version").and_then(serde_json::Value::as_u64) != Some(1) {
        return Err(bad("a capture journal of another version"));
    }
    match header.remove("session") {
        Some(s @ serde_json::Value::Object(_)) => Ok(s.to_string()),
        _ => Err(bad("the header has no session")),
    }
}

fn push_track_line(out: &mut String, t_s: &[f64], rail_mm: &[f64]) {
    out.push_str(TRACK_PREFIX);
    out.push_str("{\"t_s\":");
    out.push_str(&serde_json::to_string(t_s).unwrap_or_default());
    out.push_str(",\"rail_mm\":");
    out.push_str(&serde_json::to_string(rail_mm).unwrap_or_default());
    out.push_str("}}\n");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Motion, RailToward, Scan};

    fn stop(rail_mm: f64, t0: f64) -> Stop {
        Stop {
            rail_mm,
            scans: vec![Scan {
                angle_deg: vec![0.0, 90.0, 180.0],
                range_mm: vec![800.0, 0.0, 812.5],
                intensity: None,
                t_s: Some(vec![t0, t0 + 0.025, t0 + 0.05]),
            }],
        }
    }

    fn session() -> Session {
        Session {
            sphere_radius_mm: Some(114.0),
            rail_toward: RailToward::PlusZ,
            lidar: None,
            rail: None,
            notes: Some("journal test".into()),
            captured_utc: Some("2026-12-18T16:20:05Z".into()),
            motion: Motion::Continuous,
            rail_track: None,
            stops: Vec::new(),
        }
    }

    #[test]
    fn a_journal_recovers_to_the_session_it_logged() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s.json");
        let mut s = session();
        let mut j = CaptureJournal::create(&out, &s).unwrap();
        for k in 0..3 {
            let t = [k as f64 * 0.1, k as f64 * 0.1 + 0.05];
            let x = [k as f64, k as f64 + 0.5];
            j.append_track(&t, &x).unwrap();
            let st = stop(k as f64, k as f64 * 0.1);
            j.append_stop(&st).unwrap();
            s.stops.push(st);
            let tr = s.rail_track.get_or_insert_with(RailTrack::default);
            tr.t_s.extend(t);
            tr.rail_mm.extend(x);
        }
        drop(j); // killed: never compacted
        assert!(!out.exists());
        let r = recover(&out).unwrap().unwrap();
        assert_eq!(
            (r.stops, r.track_reports, r.dropped_torn_line),
            (3, 6, false)
        );
        assert!(!journal_path(&out).exists());
        let back = crate::files::read_session(&out).unwrap().session;
        assert_eq!(back, s);
        // Nothing left to recover.
        assert!(recover(&out).unwrap().is_none());
    }

    #[test]
    fn a_torn_last_line_is_dropped_and_everything_before_it_kept() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s.json");
        let mut s = session();
        s.motion = Motion::StopAndGo;
        for t in [0.0, 1.0] {
            s.stops.push(stop(t, t));
        }
        // Stop-and-go scans carry no times.
        for st in &mut s.stops {
            st.scans[0].t_s = None;
        }
        let mut j = CaptureJournal::create(&out, &s).unwrap();
        let mut third = stop(2.0, 2.0);
        third.scans[0].t_s = None;
        j.append_stop(&third).unwrap();
        drop(j);
        let path = journal_path(&out);
        let full = std::fs::read(&path).unwrap();
        // Cut the last record at every byte: never unreadable, never more than it had.
        let last_start = full[..full.len() - 1]
            .iter()
            .rposition(|&b| b == b'\n')
            .unwrap()
            + 1;
        for cut in last_start..full.len() {
            std::fs::write(&path, &full[..cut]).unwrap();
            let r = recover(&out).unwrap().unwrap();
            assert_eq!(r.stops, 2, "cut at {cut}");
            assert_eq!(r.dropped_torn_line, cut > last_start);
        }
        std::fs::write(&path, &full).unwrap();
        assert_eq!(recover(&out).unwrap().unwrap().stops, 3);
    }

    #[test]
    fn a_journal_that_breaks_the_contract_is_named_and_kept() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s.json");
        let mut s = session();
        s.motion = Motion::StopAndGo;
        let mut j = CaptureJournal::create(&out, &s).unwrap();
        let mut bad = stop(0.0, 0.0);
        bad.scans[0].t_s = Some(vec![0.0]); // not parallel to angle_deg
        j.append_stop(&bad).unwrap();
        drop(j);
        let e = recover(&out).unwrap_err().to_string();
        assert!(e.contains("s.json.journal") && e.contains("t_s"), "{e}");
        assert!(journal_path(&out).exists());
        std::fs::write(journal_path(&out), "hello\n").unwrap();
        let e = recover(&out).unwrap_err().to_string();
        assert!(
            e.contains("line 1") && e.contains("not a railcal capture journal"),
            "{e}"
        );
    }
}
