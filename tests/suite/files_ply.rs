//! PLY export: both encodings round-trip through the reader, the header is what standard
//! readers expect, and bad points are refused.

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use railcal::files::FileError;
use railcal::files::ply::{PlyPoint, ply_bytes, read_ply, write_ply};

fn cloud() -> Vec<PlyPoint> {
    (0..500u32)
        .map(|i| {
            let t = f64::from(i) * 0.01;
            PlyPoint {
                xyz_mm: [812.25 * t.cos(), -600.0 + 3.5 * t, 1e-3 * f64::from(i)],
                intensity: (i % 256) as f32,
                stop: i / 100,
            }
        })
        .collect()
}

/// What the file should hold: the points with coordinates rounded to f32.
fn as_stored(points: &[PlyPoint]) -> Vec<PlyPoint> {
    points
        .iter()
        .map(|p| PlyPoint {
            xyz_mm: p.xyz_mm.map(|c| f64::from(c as f32)),
            ..*p
        })
        .collect()
}

const HEADER_TAIL: &str = "comment railcal point cloud, x y z in mm\nelement vertex 500\n\
property float x\nproperty float y\nproperty float z\nproperty float intensity\n\
property uint stop\nend_header\n";

#[test]
fn files_ply_ascii_round_trip() {
    let pts = cloud();
    let bytes = ply_bytes(&pts, false);
    let text = std::str::from_utf8(&bytes).unwrap();
    assert!(
        text.starts_with(&format!("ply\nformat ascii 1.0\n{HEADER_TAIL}")),
        "{}",
        &text[..300]
    );
    assert_eq!(text.lines().count(), 10 + pts.len());
    assert_eq!(read_ply(&bytes, "c.ply").unwrap(), as_stored(&pts));
    let first_vertex = text.lines().nth(10).unwrap();
    assert_eq!(first_vertex, "812.25 -600 0 0 0");
}

#[test]
fn files_ply_binary_round_trip() {
    let pts = cloud();
    let bytes = ply_bytes(&pts, true);
    let head = format!("ply\nformat binary_little_endian 1.0\n{HEADER_TAIL}");
    assert!(bytes.starts_with(head.as_bytes()));
    assert_eq!(
        bytes.len(),
        head.len() + 20 * pts.len(),
        "4 floats + 1 uint per vertex"
    );
    // The last vertex, decoded by hand: little-endian f32 x, y, z, intensity, u32 stop.
    let last = &bytes[bytes.len() - 20..];
    let f = |i: usize| f32::from_le_bytes(last[4 * i..4 * i + 4].try_into().unwrap());
    let p = pts[499];
    assert_eq!(
        [f(0), f(1), f(2), f(3)],
        [
            p.xyz_mm[0] as f32,
            p.xyz_mm[1] as f32,
            p.xyz_mm[2] as f32,
            p.intensity
        ]
    );
    assert_eq!(u32::from_le_bytes(last[16..20].try_into().unwrap()), 4);
    assert_eq!(read_ply(&bytes, "c.ply").unwrap(), as_stored(&pts));
}

#[test]
fn files_ply_write_is_atomic_and_refuses_non_finite() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cloud.ply");
    for binary in [false, true] {
        write_ply(&path, &cloud(), binary).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes, ply_bytes(&cloud(), binary));
    }
    let before = std::fs::read(&path).unwrap();
    let mut bad = cloud();
    bad[7].xyz_mm[1] = f64::NAN;
    let e = write_ply(&path, &bad, true).unwrap_err();
    assert!(
        e.to_string().contains("point 7 (stop 0) is not finite"),
        "{e}"
    );
    bad[7].xyz_mm[1] = 1e300; // finite in f64, infinite in f32
    assert!(write_ply(&path, &bad, false).is_err());
    assert_eq!(std::fs::read(&path).unwrap(), before, "old file untouched");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no temp file left"
    );
}

#[test]
fn files_ply_empty_cloud() {
    for binary in [false, true] {
        let bytes = ply_bytes(&[], binary);
        assert!(String::from_utf8_lossy(&bytes).contains("element vertex 0\n"));
        assert!(read_ply(&bytes, "e.ply").unwrap().is_empty());
    }
}

#[test]
fn files_ply_reader_rejects_malformed() {
    let good = ply_bytes(&cloud(), true);
    for (bytes, needle) in [
        (b"hello".to_vec(), "no 'end_header'"),
        (good[..good.len() - 3].to_vec(), "vertex 499: file ends before stop"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n".to_vec(), "lack x, y or z"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 abc\n".to_vec(), "vertex 0: z: not a PLY float value: \"abc\""),
    ] {
        let e = read_ply(&bytes, "bad.ply").unwrap_err();
        assert!(matches!(e, FileError::Cloud { .. }), "{e}");
        assert!(e.to_string().starts_with("bad.ply: "), "{e}");
        assert!(e.to_string().contains(needle), "{e} should contain {needle}");
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 1000, ..Default::default() })]

    /// The reader never panics: random bytes, and written files with random edits.
    #[test]
    fn files_ply_reader_never_panics(
        noise in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200),
        edits in proptest::collection::vec((proptest::prelude::any::<usize>(), proptest::prelude::any::<u8>()), 0..4),
        binary in proptest::prelude::any::<bool>(),
    ) {
        read_ply(&noise, "noise.ply").ok(); // Ok or Err are both fine: no panic is the point.
        let mut bytes = ply_bytes(&cloud()[..5], binary);
        for (at, b) in edits {
            let n = bytes.len();
            bytes[at % n] = b;
        }
        if let Ok(points) = read_ply(&bytes, "edited.ply") {
            proptest::prop_assert!(points.len() <= 5 || !binary);
        }
    }
}
