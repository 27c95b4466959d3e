//! PCD point clouds (the Point Cloud Library's format, v0.7, as read by PCL, ROS's
//! `pcl_ros`, Open3D and CloudCompare): fields `x y z intensity stop`, `x y z intensity` as
//! 32-bit floats and `stop` (the index of the stop the point came from) as a 32-bit
//! unsigned integer, one unorganised row (`HEIGHT 1`), `DATA ascii` or `DATA binary`
//! (little-endian, packed). Coordinates are in the frame of stop 0, in millimetres or
//! metres (ROS and PCL expect metres); the header's first comment says which.
//!
//! Reference: PCL's "The PCD (Point Cloud Data) file format" (pointclouds.org,
//! `pcl/io/src/pcd_io.cpp`).

use std::path::Path;

use super::atomic::write_atomic;
use super::error::FileError;
use super::ply::{PlyPoint, check_finite};

/// How the points are stored after the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    /// One text line per point.
    Ascii,
    /// Packed little-endian records of 20 bytes.
    Binary,
}

/// The unit of the written coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LengthUnit {
    /// Millimetres, as railcal computes them.
    Millimetres,
    /// Metres, as ROS and PCL expect.
    Metres,
}

impl LengthUnit {
    /// Factor from millimetres to this unit.
    #[must_use]
    pub fn per_mm(self) -> f64 {
        match self {
            LengthUnit::Millimetres => 1.0,
            LengthUnit::Metres => 1e-3,
        }
    }

    /// The unit's symbol, `mm` or `m`.
    #[must_use]
    pub fn symbol(self) -> &'static str {
        match self {
            LengthUnit::Millimetres => "mm",
            LengthUnit::Metres => "m",
        }
    }
}

/// Bytes per point in `DATA binary`: four `F 4` and one `U 4`.
pub const BINARY_POINT_BYTES: usize = 5 * 4;

/// The PCD header for `n` points.
fn header(n: usize, encoding: PcdEncoding, unit: LengthUnit) -> String {
    let data = match encoding {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
    };
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\n\
         # railcal point cloud, x y z in {} in the frame of stop 0\n\
         VERSION 0.7\nFIELDS x y z intensity stop\nSIZE 4 4 4 4 4\nTYPE F F F F U\n\
         COUNT 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n",
        unit.symbol()
    )
}

/// The cloud as PCD bytes (coordinates as 32-bit floats in `unit`). Values are written as
/// given: see [`write_pcd`] for the check that they are finite.
#[must_use]
pub fn pcd_bytes(points: &[PlyPoint], encoding: PcdEncoding, unit: LengthUnit) -> Vec<u8> {
    let head = header(points.len(), encoding, unit);
    let scale = unit.per_mm();
    let xyz = |p: &PlyPoint| p.xyz_mm.map(|c| (c * scale) as f32);
    match encoding {
        PcdEncoding::Binary => {
            let mut out = Vec::with_capacity(head.len() + points.len() * BINARY_POINT_BYTES);
            out.extend_from_slice(head.as_bytes());
            for p in points {
                for c in xyz(p) {
                    out.extend_from_slice(&c.to_le_bytes());
                }
                out.extend_from_slice(&p.intensity.to_le_bytes());
                out.extend_from_slice(&p.stop.to_le_bytes());
            }
            out
        }
        PcdEncoding::Ascii => {
            let mut out = String::with_capacity(head.len() + points.len() * 40);
            out.push_str(&head);
            for p in points {
                let [x, y, z] = xyz(p);
                // Display of f32 is the shortest text that reads back to the same f32.
                out.push_str(&format!("{x} {y} {z} {} {}\n", p.intensity, p.stop));
            }
            out.into_bytes()
        }
    }
}

/// Writes the cloud as a PCD file, atomically.
///
/// # Errors
/// A point whose coordinates or intensity are not finite as 32-bit floats, or the OS error.
pub fn write_pcd(
    path: &Path,
    points: &[PlyPoint],
    encoding: PcdEncoding,
    unit: LengthUnit,
) -> Result<(), FileError> {
    check_finite(points, &path.display().to_string())?;
    write_atomic(path, &pcd_bytes(points, encoding, unit))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<PlyPoint> {
        vec![
            PlyPoint {
                xyz_mm: [1.5, -2.25, 1000.0],
                intensity: 7.0,
                stop: 0,
            },
            PlyPoint {
                xyz_mm: [0.001, 250.0, -3.0],
                intensity: 0.0,
                stop: 41,
            },
        ]
    }

    #[test]
    fn ascii_header_and_rows() {
        let text = String::from_utf8(pcd_bytes(&cloud(), PcdEncoding::Ascii, LengthUnit::Metres))
            .unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[3], "FIELDS x y z intensity stop");
        assert_eq!(lines[5], "TYPE F F F F U");
        assert_eq!(lines[6], "COUNT 1 1 1 1 1");
        assert_eq!(lines[7], "WIDTH 2");
        assert_eq!(lines[10], "POINTS 2");
        assert_eq!(lines[11], "DATA ascii");
        assert_eq!(lines[12], "0.0015 -0.00225 1 7 0");
        assert_eq!(lines[13], "0.000001 0.25 -0.003 0 41");
        assert_eq!(lines.len(), 14);
    }

    #[test]
    fn binary_records_are_packed_little_endian() {
        let bytes = pcd_bytes(&cloud(), PcdEncoding::Binary, LengthUnit::Millimetres);
        let head = header(2, PcdEncoding::Binary, LengthUnit::Millimetres);
        assert!(bytes.starts_with(head.as_bytes()));
        let body = &bytes[head.len()..];
        assert_eq!(body.len(), 2 * BINARY_POINT_BYTES);
        let f = |i: usize| f32::from_le_bytes([body[i], body[i + 1], body[i + 2], body[i + 3]]);
        assert_eq!((f(0), f(4), f(8), f(12)), (1.5, -2.25, 1000.0, 7.0));
        assert_eq!(
            u32::from_le_bytes([body[36], body[37], body[38], body[39]]),
            41
        );
    }
}
