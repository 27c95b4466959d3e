//! The `railcal-calibration` file: reading with the contract's checks, and writing (pretty,
//! `format` and `version` first, one iteration record per line).

use std::fmt;
use std::path::Path;

use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};

use super::atomic::write_atomic;
use super::de::{
    self as fde, Bool, CALIBRATION_FORMAT, ExpectFormat, ExpectVersion, Num, Object, SeqOf, Toward,
    UInt, VERSION, Vec3, deserialize_object, keep, mismatch, reject, set, set_seeded, skip,
};
use super::error::{FileError, Invalid, IoOp};
use crate::model::{Calibration, IterationRecord, Method, Provenance, TimeOffset};

/// How far from 1 the norm of a stored direction may be: |‖v‖ − 1| ≤ this. Loose enough for
/// a hand-written file with 4 decimals, tight enough to catch a vector that is not a
/// direction at all. Directions read are normalised.
pub const UNIT_NORM_TOLERANCE: f64 = 1e-3;

/// Fields of the file that the model stores outside `extra`; never copied from or to it.
const KNOWN_FIELDS: [&str; 19] = [
    "provenance",
    "format",
    "version",
    "direction",
    "rail_toward",
    "angle_from_scan_normal_deg",
    "sphere_center_mm",
    "sphere_radius_mm",
    "radius_estimated",
    "method",
    "mean_abs_residual_mm",
    "rms_residual_mm",
    "direction_uncertainty_deg",
    "stops_used",
    "points_used",
    "iterations",
    "time_offset_s",
    "time_offset_uncertainty_s",
    "time_offset_estimated",
];

/// Reads and checks a calibration file. The direction is normalised to unit length.
///
/// # Errors
/// A [`FileError`] naming the file and the offending field, or the OS error.
pub fn read_calibration(path: &Path) -> Result<Calibration, FileError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| FileError::io(&name, IoOp::Read, e))?;
    parse_calibration(&bytes, &name)
}

/// Parses and checks calibration bytes; `source` names them in messages.
///
/// # Errors
/// See [`read_calibration`].
pub fn parse_calibration(bytes: &[u8], source: &str) -> Result<Calibration, FileError> {
    let raw: RawCalibration = fde::parse_json(bytes, source)?;
    let mut c = raw.into_calibration().map_err(|e| e.in_file(source))?;
    check_calibration(&c).map_err(|e| e.in_file(source))?;
    normalise(&mut c.direction);
    Ok(c)
}

/// Writes a calibration file atomically, after checking it against the contract.
///
/// # Errors
/// A contract violation (e.g. a direction that is not a unit vector), or the OS error.
pub fn write_calibration(path: &Path, c: &Calibration) -> Result<(), FileError> {
    let name = path.display().to_string();
    check_calibration(c).map_err(|e| e.in_file(&name))?;
    write_atomic(path, calibration_to_json(c).as_bytes())
}

/// Checks a calibration built in memory, as [`write_calibration`] does.
///
/// # Errors
/// The first violation, with its JSON path; `source` names the calibration in the message.
pub fn validate_calibration(c: &Calibration, source: &str) -> Result<(), FileError> {
    check_calibration(c).map_err(|e| e.in_file(source))
}

/// The calibration as a pretty version-1 file (what `railcal solve --json` prints): one
/// field per line, `format` and `version` first, then the order of `docs/formats.md`, then
/// unknown fields kept in `extra`. Does not check the calibration.
pub fn calibration_to_json(c: &Calibration) -> String {
    let mut fields: Vec<(&str, String)> = vec![
        ("format", compact(CALIBRATION_FORMAT)),
        ("version", VERSION.to_string()),
        ("direction", compact(&c.direction)),
        ("rail_toward", compact(c.rail_toward.as_str())),
        (
            "angle_from_scan_normal_deg",
            compact(&c.angle_from_scan_normal_deg),
        ),
        ("sphere_center_mm", compact(&c.sphere_center_mm)),
        ("sphere_radius_mm", compact(&c.sphere_radius_mm)),
        ("radius_estimated", compact(&c.radius_estimated)),
        ("method", compact(c.method.as_str())),
        ("mean_abs_residual_mm", compact(&c.mean_abs_residual_mm)),
        ("rms_residual_mm", compact(&c.rms_residual_mm)),
        (
            "direction_uncertainty_deg",
            compact(&c.direction_uncertainty_deg),
        ),
        ("stops_used", c.stops_used.to_string()),
        ("points_used", c.points_used.to_string()),
    ];
    if let Some(t) = &c.time_offset {
        for (k, v) in time_offset_fields(t) {
            fields.push((k, compact(&v)));
        }
    }
    if let Some(p) = &c.provenance {
        fields.push(("provenance", compact(p)));
    }
    let mut iterations = String::from("[");
    for (i, it) in c.iterations.iter().enumerate() {
        iterations.push_str(if i == 0 { "\n    " } else { ",\n    " });
        iterations.push_str(&compact(&IterationOut(it)));
    }
    iterations.push_str(if c.iterations.is_empty() {
        "]"
    } else {
        "\n  ]"
    });
    fields.push(("iterations", iterations));
    let extra: Vec<(&str, String)> = c
        .extra
        .iter()
        .filter(|(k, _)| !KNOWN_FIELDS.contains(&k.as_str()))
        .map(|(k, v)| (k.as_str(), compact(v)))
        .collect();
    let mut out = String::from("{\n");
    let n = fields.len() + extra.len();
    for (i, (k, v)) in fields.iter().chain(extra.iter()).enumerate() {
        out.push_str("  ");
        out.push_str(&compact(*k));
        out.push_str(": ");
        out.push_str(v);
        out.push_str(if i + 1 < n { ",\n" } else { "\n" });
    }
    out.push_str("}\n");
    out
}

/// The time-offset fields of a continuous calibration, in file order (after `points_used`,
/// before `iterations`): `time_offset_s` and
/// `time_offset_uncertainty_s` when the offset was estimated (`time_offset_s` also when a
/// non-zero offset was held), then `time_offset_estimated`.
fn time_offset_fields(t: &TimeOffset) -> Vec<(&'static str, serde_json::Value)> {
    let mut out = Vec::with_capacity(3);
    if t.estimated || t.offset_s != 0.0 {
        out.push(("time_offset_s", serde_json::Value::from(t.offset_s)));
    }
    if let Some(u) = t.uncertainty_s {
        out.push(("time_offset_uncertainty_s", serde_json::Value::from(u)));
    }
    out.push((
        "time_offset_estimated",
        serde_json::Value::from(t.estimated),
    ));
    out
}

/// Compact JSON of a value that cannot fail to serialize (no maps with non-string keys).
fn compact<T: Serialize + ?Sized>(v: &T) -> String {
    // Infallible: these types have only string map keys and no failing Serialize impl, and
    // writing into a String does no I/O.
    serde_json::to_string(v).expect("plain data serializes to a String")
}

fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Rescales a vector already checked to be within [`UNIT_NORM_TOLERANCE`] of unit length;
/// leaves vectors already unit to within rounding untouched, so a round trip is exact.
fn normalise(v: &mut [f64; 3]) {
    let n = norm(v);
    if (n - 1.0).abs() > 4.0 * f64::EPSILON {
        for x in v.iter_mut() {
            *x /= n;
        }
    }
}

fn check_unit(path: &str, v: &[f64; 3]) -> Result<(), Invalid> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Invalid::new(
            format!("{path}[{i}]"),
            format!("not finite ({})", v[i]),
        ));
    }
    let n = norm(v);
    if (n - 1.0).abs() > UNIT_NORM_TOLERANCE {
        return Err(Invalid::new(
            path,
            format!("not a unit vector: its norm is {n}, expected 1 within {UNIT_NORM_TOLERANCE}"),
        ));
    }
    Ok(())
}

fn check_non_negative(path: &str, x: f64) -> Result<(), Invalid> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(
            path,
            format!("must be a finite number >= 0, found {x}"),
        ))
    }
}

/// The contract's checks on a calibration (read or about to be written).
pub(crate) fn check_calibration(c: &Calibration) -> Result<(), Invalid> {
    check_unit("direction", &c.direction)?;
    let vz = c.direction[2];
    if vz * c.rail_toward.sign() < 0.0 {
        return Err(Invalid::new(
            "direction",
            format!(
                "v_z = {vz} contradicts rail_toward \"{}\" (v_z must be {} 0)",
                c.rail_toward.as_str(),
                if c.rail_toward.sign() > 0.0 {
                    ">="
                } else {
                    "<="
                }
            ),
        ));
    }
    let a = c.angle_from_scan_normal_deg;
    if !(a.is_finite() && (0.0..=180.0).contains(&a)) {
        return Err(Invalid::new(
            "angle_from_scan_normal_deg",
            format!("must be between 0 and 180 degrees, found {a}"),
        ));
    }
    if let Some(i) = c.sphere_center_mm.iter().position(|x| !x.is_finite()) {
        return Err(Invalid::new(
            format!("sphere_center_mm[{i}]"),
            format!("not finite ({})", c.sphere_center_mm[i]),
        ));
    }
    let r = c.sphere_radius_mm;
    if !(r.is_finite() && r > 0.0) {
        return Err(Invalid::new(
            "sphere_radius_mm",
            format!("must be a positive number of mm, found {r}"),
        ));
    }
    check_non_negative("mean_abs_residual_mm", c.mean_abs_residual_mm)?;
    check_non_negative("rms_residual_mm", c.rms_residual_mm)?;
    check_non_negative("direction_uncertainty_deg", c.direction_uncertainty_deg)?;
    if let Some(t) = &c.time_offset {
        if !t.offset_s.is_finite() {
            return Err(Invalid::new(
                "time_offset_s",
                format!("not finite ({})", t.offset_s),
            ));
        }
        match t.uncertainty_s {
            Some(u) => check_non_negative("time_offset_uncertainty_s", u)?,
            None if t.estimated => {
                return Err(Invalid::new(
                    "time_offset_uncertainty_s",
                    "missing: an estimated time offset needs its 1-sigma uncertainty",
                ));
            }
            None => {}
        }
    }
    for (i, it) in c.iterations.iter().enumerate() {
        check_non_negative(
            &format!("iterations[{i}].mean_abs_residual_mm"),
            it.mean_abs_residual_mm,
        )?;
        check_unit(&format!("iterations[{i}].direction"), &it.direction)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Reading.

#[derive(Default)]
struct RawCalibration {
    format: Option<()>,
    version: Option<()>,
    direction: Option<Vec3>,
    rail_toward: Option<Toward>,
    angle_from_scan_normal_deg: Option<Num>,
    sphere_center_mm: Option<Vec3>,
    sphere_radius_mm: Option<Num>,
    radius_estimated: Option<Bool>,
    method: Option<MethodTag>,
    mean_abs_residual_mm: Option<Num>,
    rms_residual_mm: Option<Num>,
    direction_uncertainty_deg: Option<Num>,
    stops_used: Option<UInt>,
    points_used: Option<UInt>,
    iterations: Option<SeqOf<RawIteration>>,
    time_offset_s: Option<Num>,
    time_offset_uncertainty_s: Option<Num>,
    time_offset_estimated: Option<Bool>,
    provenance: Option<Provenance>,
    extra: serde_json::Map<String, serde_json::Value>,
}

impl Object for RawCalibration {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "format" => set_seeded(&mut self.format, key, ExpectFormat(CALIBRATION_FORMAT), map),
            "version" => set_seeded(&mut self.version, key, ExpectVersion, map),
            "direction" => set(&mut self.direction, key, map),
            "rail_toward" => set(&mut self.rail_toward, key, map),
            "angle_from_scan_normal_deg" => set(&mut self.angle_from_scan_normal_deg, key, map),
            "sphere_center_mm" => set(&mut self.sphere_center_mm, key, map),
            "sphere_radius_mm" => set(&mut self.sphere_radius_mm, key, map),
            "radius_estimated" => set(&mut self.radius_estimated, key, map),
            "method" => set(&mut self.method, key, map),
            "mean_abs_residual_mm" => set(&mut self.mean_abs_residual_mm, key, map),
            "rms_residual_mm" => set(&mut self.rms_residual_mm, key, map),
            "direction_uncertainty_deg" => set(&mut self.direction_uncertainty_deg, key, map),
            "stops_used" => set(&mut self.stops_used, key, map),
            "points_used" => set(&mut self.points_used, key, map),
            "iterations" => set(&mut self.iterations, key, map),
            "time_offset_s" => set(&mut self.time_offset_s, key, map),
            "time_offset_uncertainty_s" => set(&mut self.time_offset_uncertainty_s, key, map),
            "time_offset_estimated" => set(&mut self.time_offset_estimated, key, map),
            "provenance" => set(&mut self.provenance, key, map),
            _ => keep(&mut self.extra, key, map),
        }
    }
}

impl<'de> Deserialize<'de> for RawCalibration {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

#[derive(Default)]
struct RawIteration {
    m: Option<UInt>,
    mean_abs_residual_mm: Option<Num>,
    direction: Option<Vec3>,
}

impl Object for RawIteration {
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error> {
        match key {
            "m" => set(&mut self.m, key, map),
            "mean_abs_residual_mm" => set(&mut self.mean_abs_residual_mm, key, map),
            "direction" => set(&mut self.direction, key, map),
            _ => skip(map),
        }
    }
}

impl<'de> Deserialize<'de> for RawIteration {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        deserialize_object(d)
    }
}

/// `method`: "joint" or "paper".
struct MethodTag(Method);

impl<'de> Deserialize<'de> for MethodTag {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(MethodVisitor)
    }
}

struct MethodVisitor;

impl<'de> Visitor<'de> for MethodVisitor {
    type Value = MethodTag;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("\"joint\" or \"paper\"")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<MethodTag, E> {
        match v {
            "joint" => Ok(MethodTag(Method::Joint)),
            "paper" => Ok(MethodTag(Method::Paper)),
            _ => Err(mismatch(&self, fde::found_string(v))),
        }
    }
    reject!(bool num null seq map);
}

fn missing(field: &str) -> Invalid {
    Invalid::new(field, "missing")
}

impl RawCalibration {
    fn into_calibration(self) -> Result<Calibration, Invalid> {
        if self.format.is_none() {
            return Err(Invalid::new(
                "format",
                format!(
                    "missing: not a railcal file (expected \"format\": \"{CALIBRATION_FORMAT}\")"
                ),
            ));
        }
        if self.version.is_none() {
            return Err(missing("version"));
        }
        let time_offset = self.time_offset()?;
        let mut iterations = Vec::new();
        for (i, it) in self
            .iterations
            .ok_or_else(|| missing("iterations"))?
            .0
            .into_iter()
            .enumerate()
        {
            iterations.push(IterationRecord {
                m: it
                    .m
                    .ok_or_else(|| missing(&format!("iterations[{i}].m")))?
                    .0,
                mean_abs_residual_mm: it
                    .mean_abs_residual_mm
                    .ok_or_else(|| missing(&format!("iterations[{i}].mean_abs_residual_mm")))?
                    .0,
                direction: it
                    .direction
                    .ok_or_else(|| missing(&format!("iterations[{i}].direction")))?
                    .0,
            });
        }
        Ok(Calibration {
            direction: self.direction.ok_or_else(|| missing("direction"))?.0,
            rail_toward: self.rail_toward.ok_or_else(|| missing("rail_toward"))?.0,
            angle_from_scan_normal_deg: self
                .angle_from_scan_normal_deg
                .ok_or_else(|| missing("angle_from_scan_normal_deg"))?
                .0,
            sphere_center_mm: self
                .sphere_center_mm
                .ok_or_else(|| missing("sphere_center_mm"))?
                .0,
            sphere_radius_mm: self
                .sphere_radius_mm
                .ok_or_else(|| missing("sphere_radius_mm"))?
                .0,
            radius_estimated: self
                .radius_estimated
                .ok_or_else(|| missing("radius_estimated"))?
                .0,
            method: self.method.ok_or_else(|| missing("method"))?.0,
            mean_abs_residual_mm: self
                .mean_abs_residual_mm
                .ok_or_else(|| missing("mean_abs_residual_mm"))?
                .0,
            rms_residual_mm: self
                .rms_residual_mm
                .ok_or_else(|| missing("rms_residual_mm"))?
                .0,
            direction_uncertainty_deg: self
                .direction_uncertainty_deg
                .ok_or_else(|| missing("direction_uncertainty_deg"))?
                .0,
            stops_used: self.stops_used.ok_or_else(|| missing("stops_used"))?.0,
            points_used: self.points_used.ok_or_else(|| missing("points_used"))?.0,
            iterations,
            time_offset,
            provenance: self.provenance,
            extra: self.extra,
        })
    }

    /// The time offset of a continuous calibration: present when `time_offset_estimated`
    /// is; `time_offset_s` and its uncertainty are required when it is true, and the
    /// offset is 0 when it is false and `time_offset_s` is absent.
    fn time_offset(&self) -> Result<Option<TimeOffset>, Invalid> {
        let Some(Bool(estimated)) = self.time_offset_estimated else {
            if self.time_offset_s.is_some() || self.time_offset_uncertainty_s.is_some() {
                return Err(Invalid::new(
                    "time_offset_estimated",
                    "missing: a calibration with a time offset must say whether it was estimated",
                ));
            }
            return Ok(None);
        };
        let offset_s = match self.time_offset_s {
            Some(Num(t)) => t,
            None if estimated => return Err(missing("time_offset_s")),
            None => 0.0,
        };
        Ok(Some(TimeOffset {
            offset_s,
            uncertainty_s: self.time_offset_uncertainty_s.map(|n| n.0),
            estimated,
        }))
    }
}

// ---------------------------------------------------------------------------------------
// Writing.

struct IterationOut<'a>(&'a IterationRecord);

impl Serialize for IterationOut<'_> {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let mut m = ser.serialize_map(Some(3))?;
        m.serialize_entry("m", &self.0.m)?;
        m.serialize_entry("mean_abs_residual_mm", &self.0.mean_abs_residual_mm)?;
        m.serialize_entry("direction", &self.0.direction)?;
        m.end()
    }
}

/// A calibration serializes as its version-1 file form: `format` and `version` first,
/// then the known fields, then `extra` (minus any key that would duplicate a known one).
impl Serialize for Calibration {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        let mut m = ser.serialize_map(None)?;
        m.serialize_entry("format", CALIBRATION_FORMAT)?;
        m.serialize_entry("version", &VERSION)?;
        m.serialize_entry("direction", &self.direction)?;
        m.serialize_entry("rail_toward", self.rail_toward.as_str())?;
        m.serialize_entry(
            "angle_from_scan_normal_deg",
            &self.angle_from_scan_normal_deg,
        )?;
        m.serialize_entry("sphere_center_mm", &self.sphere_center_mm)?;
        m.serialize_entry("sphere_radius_mm", &self.sphere_radius_mm)?;
        m.serialize_entry("radius_estimated", &self.radius_estimated)?;
        m.serialize_entry("method", self.method.as_str())?;
        m.serialize_entry("mean_abs_residual_mm", &self.mean_abs_residual_mm)?;
        m.serialize_entry("rms_residual_mm", &self.rms_residual_mm)?;
        m.serialize_entry("direction_uncertainty_deg", &self.direction_uncertainty_deg)?;
        m.serialize_entry("stops_used", &self.stops_used)?;
        m.serialize_entry("points_used", &self.points_used)?;
        if let Some(t) = &self.time_offset {
            for (k, v) in time_offset_fields(t) {
                m.serialize_entry(k, &v)?;
            }
        }
        let its: Vec<IterationOut<'_>> = self.iterations.iter().map(IterationOut).collect();
        m.serialize_entry("iterations", &its)?;
        for (k, v) in &self.extra {
            if !KNOWN_FIELDS.contains(&k.as_str()) {
                m.serialize_entry(k, v)?;
            }
        }
        m.end()
    }
}

/// A calibration deserializes from its version-1 file form, with the same checks as
/// [`parse_calibration`]; `format` and `version` never land in `extra`.
impl<'de> Deserialize<'de> for Calibration {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = RawCalibration::deserialize(d)?;
        let mut c = raw.into_calibration().map_err(de::Error::custom)?;
        check_calibration(&c).map_err(de::Error::custom)?;
        normalise(&mut c.direction);
        Ok(c)
    }
}
