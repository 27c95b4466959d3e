//! PLY point clouds (Turk's format, as read by CloudCompare, MeshLab, Open3D and plyfile):
//! one `vertex` element with `float x, float y, float z` (mm), `float intensity` and
//! `uint stop` (the index of the stop the point came from), in `ascii 1.0` or
//! `binary_little_endian 1.0`.

use std::path::Path;

use super::atomic::write_atomic;
use super::error::FileError;

/// One point of an assembled cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlyPoint {
    /// Position in the frame of stop 0, mm.
    pub xyz_mm: [f64; 3],
    /// Return intensity (0 when the session has none).
    pub intensity: f32,
    /// Index of the stop the point came from.
    pub stop: u32,
}

/// The PLY vertices of an assembled cloud.
#[must_use]
pub fn ply_points(cloud: &[crate::solver::assemble::AssembledPoint]) -> Vec<PlyPoint> {
    cloud
        .iter()
        .map(|p| PlyPoint {
            xyz_mm: [p.position_mm.x, p.position_mm.y, p.position_mm.z],
            intensity: p.intensity as f32,
            stop: u32::try_from(p.stop_index).unwrap_or(u32::MAX),
        })
        .collect()
}

/// Bytes per vertex in the binary encoding: 4 floats and one uint.
const BINARY_VERTEX_BYTES: usize = 5 * 4;

/// The PLY header for `n` vertices.
fn header(n: usize, binary: bool) -> String {
    let format = if binary {
        "binary_little_endian"
    } else {
        "ascii"
    };
    format!(
        "ply\nformat {format} 1.0\ncomment railcal point cloud, x y z in mm\nelement vertex {n}\n\
         property float x\nproperty float y\nproperty float z\nproperty float intensity\n\
         property uint stop\nend_header\n"
    )
}

/// The cloud as a PLY file. Coordinates are stored as 32-bit floats (PLY `float`), which
/// keeps about 0.1 µm at 1 m. Values are written as given: see [`write_ply`] for the
/// check that they are finite.
pub fn ply_bytes(points: &[PlyPoint], binary: bool) -> Vec<u8> {
    let head = header(points.len(), binary);
    if binary {
        let mut out = Vec::with_capacity(head.len() + points.len() * BINARY_VERTEX_BYTES);
        out.extend_from_slice(head.as_bytes());
        for p in points {
            for c in p.xyz_mm {
                out.extend_from_slice(&(c as f32).to_le_bytes());
            }
            out.extend_from_slice(&p.intensity.to_le_bytes());
            out.extend_from_slice(&p.stop.to_le_bytes());
        }
        out
    } else {
        let mut out = String::with_capacity(head.len() + points.len() * 40);
        out.push_str(&head);
        for p in points {
            let [x, y, z] = p.xyz_mm.map(|c| c as f32);
            // Display of f32 is the shortest text that reads back to the same f32.
            out.push_str(&format!("{x} {y} {z} {} {}\n", p.intensity, p.stop));
        }
        out.into_bytes()
    }
}

/// Writes the cloud as a PLY file, atomically.
///
/// # Errors
/// A point whose coordinates or intensity are not finite as 32-bit floats (standard
/// readers cannot take them), or the OS error.
pub fn write_ply(path: &Path, points: &[PlyPoint], binary: bool) -> Result<(), FileError> {
    check_finite(points, &path.display().to_string())?;
    write_atomic(path, &ply_bytes(points, binary))
}

/// Refuses a point whose coordinates or intensity are not finite as 32-bit floats: the
/// standard readers of PLY and PCD cannot take them.
///
/// # Errors
/// A [`FileError::Cloud`] naming `file`, the point and its stop.
pub(crate) fn check_finite(points: &[PlyPoint], file: &str) -> Result<(), FileError> {
    for (i, p) in points.iter().enumerate() {
        if !(p.xyz_mm.iter().all(|c| (*c as f32).is_finite()) && p.intensity.is_finite()) {
            return Err(FileError::Cloud {
                file: file.to_owned(),
                message: format!(
                    "point {i} (stop {}) is not finite as a 32-bit float: xyz_mm = {:?}, intensity = {}",
                    p.stop, p.xyz_mm, p.intensity
                ),
            });
        }
    }
    Ok(())
}

/// Reads a PLY file holding one `vertex` element with at least `x`, `y`, `z` (any scalar
/// type, ascii or binary little/big endian); `intensity` and `stop` are read when present
/// (0 otherwise). Other elements must come after the vertices. Meant for checking what
/// [`write_ply`] wrote and for simple clouds from other tools.
///
/// # Errors
/// A [`FileError::Cloud`] naming what is malformed.
pub fn read_ply(bytes: &[u8], source: &str) -> Result<Vec<PlyPoint>, FileError> {
    let err = |message: String| FileError::Cloud {
        file: source.to_owned(),
        message,
    };
    let Some(end) = find(bytes, b"end_header\n") else {
        return Err(err(
            "no 'end_header' line: not a PLY file, or a truncated header".to_owned(),
        ));
    };
    let body = &bytes[end + b"end_header\n".len()..];
    let head =
        std::str::from_utf8(&bytes[..end]).map_err(|_| err("header is not text".to_owned()))?;
    let mut lines = head.lines();
    if lines.next().map(str::trim_end) != Some("ply") {
        return Err(err("does not start with 'ply'".to_owned()));
    }
    let mut encoding = None;
    let mut vertex_count: Option<usize> = None;
    let mut in_vertex = false;
    let mut seen_vertex = false;
    let mut props: Vec<(String, Scalar)> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", enc, "1.0"] => {
                encoding = Some(match *enc {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Little,
                    "binary_big_endian" => Encoding::Big,
                    other => return Err(err(format!("unknown format {other:?}"))),
                });
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => {
                if seen_vertex && *name == "vertex" {
                    return Err(err("two vertex elements".to_owned()));
                }
                if !seen_vertex && *name != "vertex" {
                    return Err(err(format!("element {name:?} before the vertices")));
                }
                in_vertex = *name == "vertex";
                if in_vertex {
                    seen_vertex = true;
                    vertex_count = Some(
                        count
                            .parse()
                            .map_err(|_| err(format!("bad vertex count {count:?}")))?,
                    );
                }
            }
            ["property", "list", ..] if in_vertex => {
                return Err(err(
                    "list properties in vertices are not supported".to_owned()
                ));
            }
            ["property", ty, name] => {
                if in_vertex {
                    let ty =
                        Scalar::parse(ty).ok_or_else(|| err(format!("unknown type {ty:?}")))?;
                    props.push(((*name).to_owned(), ty));
                }
            }
            ["property", ..] => {}
            _ => return Err(err(format!("unexpected header line {line:?}"))),
        }
    }
    let encoding = encoding.ok_or_else(|| err("no 'format' line".to_owned()))?;
    let n = vertex_count.ok_or_else(|| err("no vertex element".to_owned()))?;
    let index = |name: &str| props.iter().position(|(p, _)| p == name);
    let (Some(ix), Some(iy), Some(iz)) = (index("x"), index("y"), index("z")) else {
        return Err(err("vertices lack x, y or z".to_owned()));
    };
    let (ii, is) = (index("intensity"), index("stop"));
    let mut values = vec![0.0f64; props.len()];
    let mut points = Vec::with_capacity(n.min(1 << 20));
    let mut text = match encoding {
        Encoding::Ascii => Some(
            std::str::from_utf8(body)
                .map_err(|_| err("ascii body is not text".to_owned()))?
                .split_ascii_whitespace(),
        ),
        _ => None,
    };
    let mut offset = 0usize;
    for v in 0..n {
        for (slot, (name, ty)) in values.iter_mut().zip(&props) {
            *slot = match &mut text {
                Some(words) => {
                    let w = words
                        .next()
                        .ok_or_else(|| err(format!("vertex {v}: ends before {name}")))?;
                    ty.parse_text(w).ok_or_else(|| {
                        err(format!(
                            "vertex {v}: {name}: not a PLY {} value: {w:?}",
                            ty.name()
                        ))
                    })?
                }
                None => {
                    let size = ty.size();
                    let raw = body
                        .get(offset..offset + size)
                        .ok_or_else(|| err(format!("vertex {v}: file ends before {name}")))?;
                    offset += size;
                    ty.decode(raw, encoding == Encoding::Little)
                }
            };
        }
        let stop = match is {
            Some(i) if values[i] >= 0.0 && values[i] <= f64::from(u32::MAX) => values[i] as u32,
            Some(i) => return Err(err(format!("vertex {v}: stop {} is not a u32", values[i]))),
            None => 0,
        };
        points.push(PlyPoint {
            xyz_mm: [values[ix], values[iy], values[iz]],
            intensity: ii.map_or(0.0, |i| values[i] as f32),
            stop,
        });
    }
    Ok(points)
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

#[derive(Debug, Clone, Copy)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// The PLY type name.
    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }

    /// Parses an ascii value as this type would hold it (so a float reads as an f32).
    fn parse_text(self, w: &str) -> Option<f64> {
        match self {
            Scalar::F32 => w.parse::<f32>().ok().map(f64::from),
            Scalar::F64 => w.parse::<f64>().ok(),
            Scalar::I8 => w.parse::<i8>().ok().map(f64::from),
            Scalar::U8 => w.parse::<u8>().ok().map(f64::from),
            Scalar::I16 => w.parse::<i16>().ok().map(f64::from),
            Scalar::U16 => w.parse::<u16>().ok().map(f64::from),
            Scalar::I32 => w.parse::<i32>().ok().map(f64::from),
            Scalar::U32 => w.parse::<u32>().ok().map(f64::from),
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    /// Decodes `raw`, which holds exactly `self.size()` bytes.
    fn decode(self, raw: &[u8], little: bool) -> f64 {
        fn arr<const N: usize>(raw: &[u8], little: bool) -> [u8; N] {
            let mut a = [0u8; N];
            for (d, s) in a.iter_mut().zip(raw) {
                *d = *s;
            }
            if !little {
                a.reverse();
            }
            a
        }
        match self {
            Scalar::I8 => f64::from(i8::from_le_bytes(arr(raw, little))),
            Scalar::U8 => f64::from(u8::from_le_bytes(arr(raw, little))),
            Scalar::I16 => f64::from(i16::from_le_bytes(arr(raw, little))),
            Scalar::U16 => f64::from(u16::from_le_bytes(arr(raw, little))),
            Scalar::I32 => f64::from(i32::from_le_bytes(arr(raw, little))),
            Scalar::U32 => f64::from(u32::from_le_bytes(arr(raw, little))),
            Scalar::F32 => f64::from(f32::from_le_bytes(arr(raw, little))),
            Scalar::F64 => f64::from_le_bytes(arr(raw, little)),
        }
    }
}
