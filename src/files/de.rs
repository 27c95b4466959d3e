//! Typed deserialization helpers shared by the session and calibration readers.
//!
//! Every visitor here goes through `deserialize_any`, so that a value of the wrong type
//! reaches our own `visit_*` method and gets a plain message ("expected a number, found a
//! string \"abc\"") instead of serde's "invalid type: …". `serde_path_to_error` wraps the
//! deserializer and records the JSON path of whatever failed.

use std::fmt;
use std::marker::PhantomData;

use serde::Deserialize;
use serde::de::{
    self, DeserializeSeed, Deserializer, Expected, IgnoredAny, MapAccess, SeqAccess, Visitor,
};

use super::error::FileError;

/// Longest string quoted back in an error message, in characters.
const MAX_QUOTED_CHARS: usize = 40;

/// "a string \"abc\"", shortened when long.
pub(crate) fn found_string(s: &str) -> String {
    if s.chars().count() > MAX_QUOTED_CHARS {
        let head: String = s.chars().take(MAX_QUOTED_CHARS).collect();
        format!("a string {head:?}…")
    } else {
        format!("a string {s:?}")
    }
}

/// The error "expected {what the visitor expects}, found {found}".
pub(crate) fn mismatch<E: de::Error>(expected: &dyn Expected, found: impl fmt::Display) -> E {
    E::custom(format_args!("expected {expected}, found {found}"))
}

/// Implements the `visit_*` methods a visitor does not accept, each with a plain message.
/// Kinds: `bool num str null seq map`.
macro_rules! reject {
    ($($kind:ident)*) => { $( reject!(@ $kind); )* };
    (@ bool) => {
        fn visit_bool<E: serde::de::Error>(self, v: bool) -> Result<Self::Value, E> {
            Err($crate::files::de::mismatch(&self, format_args!("a boolean ({v})")))
        }
    };
    (@ num) => {
        fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Self::Value, E> {
            Err($crate::files::de::mismatch(&self, format_args!("the number {v}")))
        }
        fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
            Err($crate::files::de::mismatch(&self, format_args!("the number {v}")))
        }
        fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Self::Value, E> {
            Err($crate::files::de::mismatch(&self, format_args!("the number {v}")))
        }
    };
    (@ str) => {
        fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
            Err($crate::files::de::mismatch(&self, $crate::files::de::found_string(v)))
        }
    };
    (@ null) => {
        fn visit_unit<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Err($crate::files::de::mismatch(&self, "null"))
        }
        fn visit_none<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Err($crate::files::de::mismatch(&self, "null"))
        }
    };
    (@ seq) => {
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, _seq: A) -> Result<Self::Value, A::Error> {
            Err($crate::files::de::mismatch(&self, "an array"))
        }
    };
    (@ map) => {
        fn visit_map<A: serde::de::MapAccess<'de>>(self, _map: A) -> Result<Self::Value, A::Error> {
            Err($crate::files::de::mismatch(&self, "an object"))
        }
    };
}
pub(crate) use reject;

/// A JSON number (integer or float) as `f64`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Num(pub f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(NumVisitor)
    }
}

struct NumVisitor;

impl<'de> Visitor<'de> for NumVisitor {
    type Value = Num;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a number")
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Num, E> {
        Ok(Num(v))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Num, E> {
        Ok(Num(v as f64))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Num, E> {
        Ok(Num(v as f64))
    }
    reject!(bool str null seq map);
}

/// A JSON array of numbers.
#[derive(Debug, Clone, Default)]
pub(crate) struct NumVec(pub Vec<f64>);

impl<'de> Deserialize<'de> for NumVec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(NumVecVisitor)
    }
}

struct NumVecVisitor;

/// Largest capacity reserved up front from a size hint (a hint is not a promise).
const MAX_RESERVE: usize = 1 << 16;

impl<'de> Visitor<'de> for NumVecVisitor {
    type Value = NumVec;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of numbers")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<NumVec, A::Error> {
        let mut v = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(MAX_RESERVE));
        while let Some(Num(x)) = seq.next_element()? {
            v.push(x);
        }
        Ok(NumVec(v))
    }
    reject!(bool num str null map);
}

/// Exactly three numbers: `[x, y, z]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Vec3(pub [f64; 3]);

impl<'de> Deserialize<'de> for Vec3 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(Vec3Visitor)
    }
}

struct Vec3Visitor;

impl<'de> Visitor<'de> for Vec3Visitor {
    type Value = Vec3;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of 3 numbers")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec3, A::Error> {
        let mut out = [0.0; 3];
        for (i, slot) in out.iter_mut().enumerate() {
            match seq.next_element::<Num>()? {
                Some(Num(x)) => *slot = x,
                None => return Err(mismatch(&self, format_args!("an array of {i}"))),
            }
        }
        let mut n = 3;
        while seq.next_element::<IgnoredAny>()?.is_some() {
            n += 1;
        }
        if n > 3 {
            return Err(mismatch(&self, format_args!("an array of {n}")));
        }
        Ok(Vec3(out))
    }
    reject!(bool num str null map);
}

/// A non-negative integer (`35` or `35.0`) that fits a `usize`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct UInt(pub usize);

impl<'de> Deserialize<'de> for UInt {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UIntVisitor)
    }
}

struct UIntVisitor;

/// Largest integer an f64 holds exactly (2^53).
const MAX_EXACT_F64_INT: f64 = 9_007_199_254_740_992.0;

impl<'de> Visitor<'de> for UIntVisitor {
    type Value = UInt;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a non-negative integer")
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<UInt, E> {
        usize::try_from(v)
            .map(UInt)
            .map_err(|_| mismatch(&self, format_args!("the number {v}, too large")))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<UInt, E> {
        match u64::try_from(v) {
            Ok(u) => self.visit_u64(u),
            Err(_) => Err(mismatch(&self, format_args!("the number {v}"))),
        }
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<UInt, E> {
        if v.fract() == 0.0 && (0.0..=MAX_EXACT_F64_INT).contains(&v) {
            // Exact: v is a whole number below 2^53.
            self.visit_u64(v as u64)
        } else {
            Err(mismatch(&self, format_args!("the number {v}")))
        }
    }
    reject!(bool str null seq map);
}

/// A JSON string.
#[derive(Debug, Clone, Default)]
pub(crate) struct Text(pub String);

impl<'de> Deserialize<'de> for Text {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(TextVisitor)
    }
}

struct TextVisitor;

impl<'de> Visitor<'de> for TextVisitor {
    type Value = Text;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a string")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<Text, E> {
        Ok(Text(v.to_owned()))
    }
    fn visit_string<E: de::Error>(self, v: String) -> Result<Text, E> {
        Ok(Text(v))
    }
    reject!(bool num null seq map);
}

/// A JSON boolean.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Bool(pub bool);

impl<'de> Deserialize<'de> for Bool {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(BoolVisitor)
    }
}

struct BoolVisitor;

impl<'de> Visitor<'de> for BoolVisitor {
    type Value = Bool;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("true or false")
    }
    fn visit_bool<E: de::Error>(self, v: bool) -> Result<Bool, E> {
        Ok(Bool(v))
    }
    reject!(num str null seq map);
}

/// A JSON array whose elements are read as `T`.
#[derive(Debug, Clone)]
pub(crate) struct SeqOf<T>(pub Vec<T>);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for SeqOf<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(SeqOfVisitor(PhantomData))
    }
}

struct SeqOfVisitor<T>(PhantomData<T>);

impl<'de, T: Deserialize<'de>> Visitor<'de> for SeqOfVisitor<T> {
    type Value = SeqOf<T>;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<SeqOf<T>, A::Error> {
        let mut v = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(MAX_RESERVE));
        while let Some(x) = seq.next_element()? {
            v.push(x);
        }
        Ok(SeqOf(v))
    }
    reject!(bool num str null map);
}

/// A JSON object read field by field into `Self` (which starts as `Default`).
pub(crate) trait Object: Default {
    /// Reads the value of `key` from `map` (or skips it when unknown). Known keys use
    /// [`set`], which rejects duplicates.
    fn field<'de, A: MapAccess<'de>>(&mut self, key: &str, map: &mut A) -> Result<(), A::Error>;
}

/// Deserializes an [`Object`] from a JSON object, and nothing else.
pub(crate) fn deserialize_object<'de, T: Object, D: Deserializer<'de>>(
    d: D,
) -> Result<T, D::Error> {
    d.deserialize_any(ObjectVisitor(PhantomData))
}

struct ObjectVisitor<T>(PhantomData<T>);

impl<'de, T: Object> Visitor<'de> for ObjectVisitor<T> {
    type Value = T;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an object")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<T, A::Error> {
        let mut out = T::default();
        while let Some(Text(key)) = map.next_key()? {
            out.field(&key, &mut map)?;
        }
        Ok(out)
    }
    reject!(bool num str null seq);
}

/// Reads the value of a known field into `slot`, rejecting a second occurrence.
pub(crate) fn set<'de, A: MapAccess<'de>, T: Deserialize<'de>>(
    slot: &mut Option<T>,
    key: &str,
    map: &mut A,
) -> Result<(), A::Error> {
    if slot.is_some() {
        return Err(de::Error::custom(format_args!("duplicate field {key:?}")));
    }
    *slot = Some(map.next_value()?);
    Ok(())
}

/// Reads a field whose value a seed checks (e.g. `format`, `version`) into `slot`,
/// rejecting a second occurrence.
pub(crate) fn set_seeded<'de, A: MapAccess<'de>, S: DeserializeSeed<'de>>(
    slot: &mut Option<S::Value>,
    key: &str,
    seed: S,
    map: &mut A,
) -> Result<(), A::Error> {
    if slot.is_some() {
        return Err(de::Error::custom(format_args!("duplicate field {key:?}")));
    }
    *slot = Some(map.next_value_seed(seed)?);
    Ok(())
}

/// Skips the value of an unknown field.
pub(crate) fn skip<'de, A: MapAccess<'de>>(map: &mut A) -> Result<(), A::Error> {
    map.next_value::<IgnoredAny>().map(|_| ())
}

/// Stores the value of an unknown field in `extra` (kept for a lossless round trip).
pub(crate) fn keep<'de, A: MapAccess<'de>>(
    extra: &mut serde_json::Map<String, serde_json::Value>,
    key: &str,
    map: &mut A,
) -> Result<(), A::Error> {
    if extra.contains_key(key) {
        return Err(de::Error::custom(format_args!("duplicate field {key:?}")));
    }
    let value: serde_json::Value = map.next_value()?;
    extra.insert(key.to_owned(), value);
    Ok(())
}

/// The two railcal file kinds, named by their `format` tag.
pub(crate) const SESSION_FORMAT: &str = "railcal-session";
/// See [`SESSION_FORMAT`].
pub(crate) const CALIBRATION_FORMAT: &str = "railcal-calibration";
/// The only version this reader understands.
pub(crate) const VERSION: u64 = 1;

/// Checks the `format` tag against the expected kind while reading it, so a calibration
/// given as a session is named plainly.
pub(crate) struct ExpectFormat(pub &'static str);

impl<'de> DeserializeSeed<'de> for ExpectFormat {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for ExpectFormat {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.0)
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<(), E> {
        if v == self.0 {
            Ok(())
        } else if v == SESSION_FORMAT || v == CALIBRATION_FORMAT {
            Err(E::custom(format_args!(
                "this is a {v} file, expected a {}",
                self.0
            )))
        } else {
            Err(mismatch(&self, found_string(v)))
        }
    }
    reject!(bool num null seq map);
}

/// Checks the `version` while reading it.
pub(crate) struct ExpectVersion;

impl<'de> DeserializeSeed<'de> for ExpectVersion {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for ExpectVersion {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "the number {VERSION}")
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<(), E> {
        if v == VERSION {
            Ok(())
        } else {
            Err(E::custom(format_args!(
                "{v} is not supported: this reader understands version {VERSION} only"
            )))
        }
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<(), E> {
        match u64::try_from(v) {
            Ok(u) => self.visit_u64(u),
            Err(_) => self.visit_f64(v as f64),
        }
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<(), E> {
        if v == VERSION as f64 {
            Ok(())
        } else {
            Err(E::custom(format_args!(
                "{v} is not supported: this reader understands version {VERSION} only"
            )))
        }
    }
    reject!(bool str null seq map);
}

/// `rail_toward`: "+z" or "-z".
#[derive(Debug, Clone, Copy)]
pub(crate) struct Toward(pub crate::model::RailToward);

impl<'de> Deserialize<'de> for Toward {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(TowardVisitor)
    }
}

struct TowardVisitor;

impl<'de> Visitor<'de> for TowardVisitor {
    type Value = Toward;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("\"+z\" or \"-z\"")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<Toward, E> {
        use crate::model::RailToward;
        match v {
            "+z" => Ok(Toward(RailToward::PlusZ)),
            "-z" => Ok(Toward(RailToward::MinusZ)),
            _ => Err(mismatch(&self, found_string(v))),
        }
    }
    reject!(bool num null seq map);
}

/// `motion`: "stop-and-go" or "continuous".
pub(crate) struct MotionTag(pub crate::model::Motion);

impl<'de> Deserialize<'de> for MotionTag {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(MotionVisitor)
    }
}

struct MotionVisitor;

impl<'de> Visitor<'de> for MotionVisitor {
    type Value = MotionTag;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("\"stop-and-go\" or \"continuous\"")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<MotionTag, E> {
        use crate::model::Motion;
        match v {
            "stop-and-go" => Ok(MotionTag(Motion::StopAndGo)),
            "continuous" => Ok(MotionTag(Motion::Continuous)),
            _ => Err(mismatch(&self, found_string(v))),
        }
    }
    reject!(bool num null seq map);
}

/// Turns a serde_json error (with the path where it happened) into a [`FileError`].
pub(crate) fn json_error(
    file: &str,
    e: serde_path_to_error::Error<serde_json::Error>,
) -> FileError {
    let path = path_string(e.path());
    let inner = e.into_inner();
    json_error_at(file, path, &inner)
}

/// Like [`json_error`] with the path already known.
pub(crate) fn json_error_at(file: &str, path: String, inner: &serde_json::Error) -> FileError {
    let (line, column) = (inner.line(), inner.column());
    let full = inner.to_string();
    let suffix = format!(" at line {line} column {column}");
    let message = full.strip_suffix(&suffix).unwrap_or(&full).to_owned();
    match inner.classify() {
        serde_json::error::Category::Data => FileError::Invalid {
            file: file.to_owned(),
            path,
            message,
            position: (line > 0).then_some((line, column)),
        },
        serde_json::error::Category::Eof => FileError::Syntax {
            file: file.to_owned(),
            line,
            column,
            message: match message.strip_prefix("EOF while parsing ") {
                Some(what) => format!("the file ends in the middle of {what}: is it truncated?"),
                None => format!("the file ends too early: is it truncated? ({message})"),
            },
            path: Some(path),
        },
        serde_json::error::Category::Syntax | serde_json::error::Category::Io => {
            let message = match message.as_str() {
                "expected value" => "expected a JSON value".to_owned(),
                m => m.replace('`', "'"),
            };
            FileError::Syntax {
                file: file.to_owned(),
                line,
                column,
                message,
                path: Some(path),
            }
        }
    }
}

/// `stops[2].scans[0].range_mm[5]` (empty for the top level).
pub(crate) fn path_string(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => out.push_str(&format!("[{index}]")),
            Segment::Map { key } | Segment::Enum { variant: key } => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(key);
            }
            // A key not read yet (e.g. a syntax error inside it): the path stops at its map.
            Segment::Unknown => {}
        }
    }
    out
}

/// Strips a UTF-8 byte-order mark and rejects empty and non-JSON input before parsing.
pub(crate) fn precheck<'a>(bytes: &'a [u8], file: &str) -> Result<&'a [u8], FileError> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let Some(&first) = bytes.iter().find(|b| !b.is_ascii_whitespace()) else {
        return Err(FileError::Empty {
            file: file.to_owned(),
        });
    };
    if !matches!(
        first,
        b'{' | b'[' | b'"' | b'-' | b'0'..=b'9' | b't' | b'f' | b'n'
    ) {
        let shown = if first.is_ascii_graphic() {
            format!("'{}'", first as char)
        } else {
            format!("byte 0x{first:02x}")
        };
        return Err(FileError::Invalid {
            file: file.to_owned(),
            path: String::new(),
            message: format!("not a JSON file: it starts with {shown}, expected '{{'"),
            position: None,
        });
    }
    Ok(bytes)
}

/// Parses `bytes` as one JSON document into `T`; rejects trailing characters.
///
/// The first pass runs without path tracking (it costs about a quarter of the parse time
/// on big sessions); only when it fails is the input parsed again under
/// `serde_path_to_error` to find the JSON path of the error. Parsing is deterministic, so
/// the second pass fails at the same place.
pub(crate) fn parse_json<'de, T: Deserialize<'de>>(
    bytes: &'de [u8],
    file: &str,
) -> Result<T, FileError> {
    let bytes = precheck(bytes, file)?;
    let mut de = serde_json::Deserializer::from_slice(bytes);
    match T::deserialize(&mut de).and_then(|v| de.end().map(|()| v)) {
        Ok(v) => Ok(v),
        Err(fast_err) => Err(top_level_wording(locate_error::<T>(bytes, file, &fast_err))),
    }
}

/// The error of [`parse_json`], with its JSON path found by a second, tracked parse.
fn locate_error<'de, T: Deserialize<'de>>(
    bytes: &'de [u8],
    file: &str,
    fast_err: &serde_json::Error,
) -> FileError {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    match serde_path_to_error::deserialize::<_, T>(&mut de) {
        Err(e) => json_error(file, e),
        Ok(_) => match de.end() {
            Err(e) => json_error_at(file, String::new(), &e),
            // Not reached (the same input gives the same result); report the first error.
            Ok(()) => json_error_at(file, String::new(), fast_err),
        },
    }
}

/// "the top level must be a JSON object" instead of "expected an object".
fn top_level_wording(e: FileError) -> FileError {
    match e {
        FileError::Invalid {
            file,
            path,
            message,
            position,
        } if path.is_empty() && message.starts_with("expected an object, found ") => {
            let found = message.trim_start_matches("expected an object, found ");
            FileError::Invalid {
                file,
                path,
                message: format!("the top level must be a JSON object, found {found}"),
                position,
            }
        }
        other => other,
    }
}
