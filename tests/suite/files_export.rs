//! Exports read back: PCD clouds (ASCII and binary, mm and m) hold the same points as the
//! PLY of the same assembly; the URDF joint and the static transform put v on the rail's z.
#![allow(clippy::unwrap_used)]

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Rotation3, Vector3};

use crate::common::cli::{asset, railcal, solved_paper_like};

/// A PCD reader written from PCL's format description, independent of railcal's writer:
/// any field order, F/U/I of size 4, ascii or binary. Returns the columns by field name.
fn read_pcd(bytes: &[u8]) -> HashMap<String, Vec<f64>> {
    let mut pos = 0;
    let mut head: HashMap<String, Vec<String>> = HashMap::new();
    loop {
        let end = pos + bytes[pos..].iter().position(|&b| b == b'\n').unwrap();
        let line = std::str::from_utf8(&bytes[pos..end]).unwrap().trim();
        pos = end + 1;
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        let mut words = line.split_whitespace().map(str::to_owned);
        let key = words.next().unwrap();
        let done = key == "DATA";
        head.insert(key, words.collect());
        if done {
            break;
        }
    }
    let fields = &head["FIELDS"];
    let types = &head["TYPE"];
    assert!(head["SIZE"].iter().all(|s| s == "4"));
    assert!(head["COUNT"].iter().all(|s| s == "1"));
    assert_eq!(head["HEIGHT"], ["1"]);
    let n: usize = head["POINTS"][0].parse().unwrap();
    assert_eq!(head["WIDTH"][0].parse::<usize>().unwrap(), n);
    let mut cols: HashMap<String, Vec<f64>> = HashMap::new();
    let body = &bytes[pos..];
    match head["DATA"][0].as_str() {
        "ascii" => {
            let text = std::str::from_utf8(body).unwrap();
            let rows: Vec<&str> = text.lines().collect();
            assert_eq!(rows.len(), n);
            for row in rows {
                for (f, w) in fields.iter().zip(row.split_whitespace()) {
                    cols.entry(f.clone()).or_default().push(w.parse().unwrap());
                }
            }
        }
        "binary" => {
            let stride = 4 * fields.len();
            assert_eq!(body.len(), n * stride);
            for rec in body.chunks_exact(stride) {
                for (i, (f, t)) in fields.iter().zip(types).enumerate() {
                    let b: [u8; 4] = rec[4 * i..4 * i + 4].try_into().unwrap();
                    let v = match t.as_str() {
                        "F" => f64::from(f32::from_le_bytes(b)),
                        "U" => f64::from(u32::from_le_bytes(b)),
                        "I" => f64::from(i32::from_le_bytes(b)),
                        other => panic!("type {other}"),
                    };
                    cols.entry(f.clone()).or_default().push(v);
                }
            }
        }
        other => panic!("DATA {other}"),
    }
    cols
}

#[test]
fn pcd_holds_the_same_points_as_ply_in_every_encoding_and_unit() {
    let dir = tempfile::tempdir().unwrap();
    let (session, calib) = solved_paper_like(dir.path());
    let assemble = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "assemble",
            session.to_str().unwrap(),
            "--calib",
            calib.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let (code, stdout, stderr) = railcal(&args);
        assert_eq!(code, 0, "{stderr}");
        stdout
    };
    let ply = dir.path().join("cloud.ply");
    assemble(&ply, &["--binary"]);
    let reference =
        railcal::files::ply::read_ply(&std::fs::read(&ply).unwrap(), "cloud.ply").unwrap();
    assert!(reference.len() > 10_000);
    for (name, extra, scale) in [
        ("a.pcd", &[][..], 1.0),
        ("b.pcd", &["--binary"][..], 1.0),
        ("c.pcd", &["--units", "m"][..], 1e-3),
        ("d.pcd", &["--binary", "--units", "m"][..], 1e-3),
        ("e.cloud", &["--format", "pcd"][..], 1.0),
    ] {
        let out = dir.path().join(name);
        let said = assemble(&out, extra);
        assert!(said.contains("PCD"), "{said}");
        let cols = read_pcd(&std::fs::read(&out).unwrap());
        assert_eq!(cols["x"].len(), reference.len(), "{name}");
        for (i, p) in reference.iter().enumerate() {
            for (axis, c) in ["x", "y", "z"].iter().enumerate() {
                let want = p.xyz_mm[axis] * scale;
                let got = cols[*c][i];
                // Both are f32: equal to f32 rounding of the scaled value.
                assert!(
                    (got - want).abs() <= 1e-6 * want.abs().max(1e-3 * scale),
                    "{name} point {i} {c}: {got} vs {want}"
                );
            }
            assert_eq!(cols["intensity"][i], f64::from(p.intensity), "{name}");
            assert_eq!(cols["stop"][i], f64::from(p.stop), "{name}");
        }
    }
    // PLY is mm only.
    let (code, _, stderr) = railcal(&[
        "assemble",
        session.to_str().unwrap(),
        "--calib",
        calib.to_str().unwrap(),
        "--out",
        dir.path().join("x.ply").to_str().unwrap(),
        "--units",
        "m",
    ]);
    assert_eq!(code, 2);
    assert!(stderr.contains("--format pcd"), "{stderr}");
}

/// The value of attribute `name` of the first `<tag ...>` in `xml`.
fn attr<'a>(xml: &'a str, tag: &str, name: &str) -> &'a str {
    let start = xml.find(&format!("<{tag} ")).unwrap();
    let elem = &xml[start..start + xml[start..].find('>').unwrap()];
    let key = format!("{name}=\"");
    let a = elem.find(&key).unwrap() + key.len();
    &elem[a..a + elem[a..].find('"').unwrap()]
}

fn numbers(s: &str) -> Vec<f64> {
    s.split_whitespace().map(|w| w.parse().unwrap()).collect()
}

#[test]
fn urdf_joint_and_static_transform_put_v_on_the_rails_z() {
    let dir = tempfile::tempdir().unwrap();
    let calib = asset("box_validation.calib.json");
    let session = asset("box_validation.session.json");
    let urdf = dir.path().join("rig.urdf");
    let (code, stdout, stderr) = railcal(&[
        "export-ros",
        calib.to_str().unwrap(),
        "--session",
        session.to_str().unwrap(),
        "--urdf",
        urdf.to_str().unwrap(),
        "--lidar-frame",
        "laser",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let c = railcal::files::read_calibration(&calib).unwrap();
    let v = Vector3::from(c.direction).normalize();
    let xml = std::fs::read_to_string(&urdf).unwrap();
    assert_eq!(attr(&xml, "joint", "type"), "prismatic");
    assert_eq!(attr(&xml, "parent", "link"), "rail");
    assert_eq!(attr(&xml, "child", "link"), "laser");
    let axis = Vector3::from_vec(numbers(attr(&xml, "axis", "xyz")));
    assert!((axis - v).norm() < 1e-9, "{axis} vs {v}");
    let rpy = numbers(attr(&xml, "origin", "rpy"));
    let rail_from_lidar = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
    assert!((rail_from_lidar * v - Vector3::z()).norm() < 1e-9);
    // The joint's travel is the session's span of stops, in metres.
    let s = railcal::files::read_session(&session).unwrap().session;
    let travel = s.travel_mm();
    let hi = travel.iter().copied().fold(f64::MIN, f64::max);
    assert!((numbers(attr(&xml, "limit", "upper"))[0] - hi / 1000.0).abs() < 1e-6);
    assert!(xml.contains(&format!("rail_mm - {}", s.stops[0].rail_mm)));

    // The printed static transform is the same rotation.
    let line = stdout
        .lines()
        .find(|l| l.contains("static_transform_publisher"))
        .unwrap();
    let arg = |flag: &str| -> f64 {
        let mut w = line.split_whitespace();
        w.find(|x| *x == flag).unwrap();
        w.next().unwrap().parse().unwrap()
    };
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        arg("--qw"),
        arg("--qx"),
        arg("--qy"),
        arg("--qz"),
    ));
    assert!((q * v - Vector3::z()).norm() < 1e-9);
    assert!(
        line.ends_with("--frame-id rail --child-frame-id laser"),
        "{line}"
    );

    // Without a session the travel must be given.
    let (code, _, stderr) = railcal(&["export-ros", calib.to_str().unwrap()]);
    assert_eq!(code, 2, "{stderr}");
    let (code, stdout, _) = railcal(&[
        "export-ros",
        calib.to_str().unwrap(),
        "--travel-mm",
        "-100:400",
    ]);
    assert_eq!(code, 0);
    assert!(stdout.contains("travel -0.100..0.400 m"), "{stdout}");
}
