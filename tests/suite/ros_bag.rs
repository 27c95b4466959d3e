//! rosbag2 (MCAP) in and out: bags written here from simulated rigs, in the layout
//! `ros2 bag record` writes, import to the sessions they encode (stop-and-go and
//! continuous) and calibrate to the truth; missing topics say what the bag holds; an
//! exported PointCloud2 reads back.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use railcal::files::ros::bag::{read_bag, write_mcap};
use railcal::files::ros::cdr::Encoding;
use railcal::files::ros::msgs::{
    Header, JointState, LaserScan, PointCloud2, Time, encode_float64, types,
};
use railcal::model::{Scan, Session};
use railcal::sim::continuous::{continuous_scenario, try_simulate_continuous};
use railcal::sim::{scenario, simulate};

use crate::common::cli::{data, railcal, solved_paper_like};

fn time(t_s: f64) -> Time {
    Time::from_nanos((t_s * 1e9).round() as u64)
}

/// A railcal scan with uniform angles as a LaserScan stamped `t0_s`, returns `dt_s` apart.
fn laser_scan(scan: &Scan, t0_s: f64, dt_s: f64, step_deg: f64) -> LaserScan {
    let a0 = scan.angle_deg[0];
    for (i, a) in scan.angle_deg.iter().enumerate() {
        assert!(
            (a - (a0 + i as f64 * step_deg)).abs() < 1e-9,
            "the simulated scan's angles are not uniform"
        );
    }
    LaserScan {
        header: Header {
            stamp: time(t0_s),
            frame_id: "laser".into(),
        },
        angle_min: a0.to_radians() as f32,
        angle_max: (a0 + (scan.angle_deg.len() - 1) as f64 * step_deg).to_radians() as f32,
        angle_increment: step_deg.to_radians() as f32,
        time_increment: dt_s as f32,
        scan_time: 0.1,
        range_min: 0.07,
        range_max: 8.0,
        ranges: scan.range_mm.iter().map(|r| (r / 1000.0) as f32).collect(),
        intensities: scan
            .intensity
            .as_ref()
            .map(|v| v.iter().map(|&x| x as f32).collect())
            .unwrap_or_default(),
    }
}

fn joint_state(t_s: f64, rail_mm: f64) -> JointState {
    JointState {
        header: Header {
            stamp: time(t_s),
            frame_id: String::new(),
        },
        name: vec!["gripper".into(), "rail".into()],
        position: vec![0.01, rail_mm / 1000.0],
        velocity: vec![],
        effort: vec![],
    }
}

/// Topics of the written bags.
const TOPICS: [(&str, &str); 3] = [
    ("/scan", types::LASER_SCAN),
    ("/joint_states", types::JOINT_STATE),
    ("/battery", types::FLOAT64),
];

fn write_bag(dir: &Path, messages: &[(usize, u64, Vec<u8>)]) -> std::path::PathBuf {
    // A rosbag2 folder, as `ros2 bag record -s mcap -o rig` makes it.
    let bag = dir.join("rig");
    std::fs::create_dir_all(&bag).unwrap();
    let file = std::fs::File::create(bag.join("rig_0.mcap")).unwrap();
    write_mcap(std::io::BufWriter::new(file), &TOPICS, messages).unwrap();
    std::fs::write(
        bag.join("metadata.yaml"),
        "rosbag2_bagfile_information: {}\n",
    )
    .unwrap();
    bag
}

/// `railcal import-bag BAG ARGS.. --sphere-radius-mm 114 --out OUT`, which must succeed;
/// returns what it printed.
pub(crate) fn import_ok(bag: &Path, args: &[&str], out: &Path) -> String {
    let mut argv = vec!["import-bag", bag.to_str().unwrap()];
    argv.extend_from_slice(args);
    argv.extend_from_slice(&["--sphere-radius-mm", "114", "--out", out.to_str().unwrap()]);
    let (code, stdout, stderr) = railcal(&argv);
    assert_eq!(code, 0, "{stderr}");
    stdout
}

fn ns(t_s: f64) -> u64 {
    (t_s * 1e9).round() as u64
}

fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    dot.clamp(-1.0, 1.0).acos().to_degrees()
}

fn solve(session: &Path) -> railcal::model::Calibration {
    let (code, out, err) = railcal(&["solve", session.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    railcal::files::parse_calibration(out.as_bytes(), "solve").unwrap()
}

#[test]
fn a_stop_and_go_bag_imports_to_its_session_and_calibrates() {
    let mut cfg = scenario("paper-like").unwrap();
    cfg.lidar.random_start = false;
    cfg.lidar.angle_resolution_deg = 0.0;
    cfg.revolutions_per_stop = 2;
    let step_deg = cfg.lidar.angle_step_deg;
    let (want, truth) = simulate(&cfg, 11);
    // The rail moves for 1 s between stops (reports at 20 Hz), then stands while the lidar
    // turns twice at 10 rev/s; the recorder logs each message 3 ms after its stamp.
    let mut messages = Vec::new();
    let mut t = 0.0;
    let mut x_prev = want.stops[0].rail_mm;
    for stop in &want.stops {
        for i in 0..20 {
            let x = x_prev + (stop.rail_mm - x_prev) * f64::from(i) / 20.0;
            messages.push((1, ns(t + 0.003), joint_state(t, x).encode(Encoding::CDR_LE)));
            t += 0.05;
        }
        for j in 0..6 {
            let tj = t + 0.05 * f64::from(j);
            let js = joint_state(tj, stop.rail_mm);
            messages.push((1, ns(tj + 0.003), js.encode(Encoding::CDR_LE)));
        }
        for (j, scan) in stop.scans.iter().enumerate() {
            let t0 = t + 0.05 + 0.1 * j as f64;
            let n = scan.range_mm.len() as f64;
            let msg = laser_scan(scan, t0, 0.1 / n, step_deg);
            messages.push((0, ns(t0 + 0.003), msg.encode(Encoding::CDR_LE)));
        }
        messages.push((2, ns(t), encode_float64(12.0, Encoding::CDR_LE)));
        t += 0.3;
        x_prev = stop.rail_mm;
    }
    messages.sort_by_key(|m| m.1);
    let dir = tempfile::tempdir().unwrap();
    let bag = write_bag(dir.path(), &messages);

    let out = dir.path().join("imported.session.json");
    let stdout = import_ok(&bag, &["--joint", "rail"], &out);
    assert!(stdout.contains("stop-and-go"), "{stdout}");
    let got: Session = railcal::files::read_session(&out).unwrap().session;
    assert_eq!(got.stops.len(), want.stops.len(), "{stdout}");
    for (k, (g, w)) in got.stops.iter().zip(&want.stops).enumerate() {
        assert!((g.rail_mm - w.rail_mm).abs() < 1e-9, "stop {k}");
        assert_eq!(g.scans.len(), w.scans.len(), "stop {k}");
        for (gs, ws) in g.scans.iter().zip(&w.scans) {
            assert_eq!(gs.range_mm.len(), ws.range_mm.len());
            for (ga, wa) in gs.angle_deg.iter().zip(&ws.angle_deg) {
                assert!((ga - wa).abs() < 1e-4, "stop {k}: angle {ga} vs {wa}");
            }
            for (gr, wr) in gs.range_mm.iter().zip(&ws.range_mm) {
                // Valid ranges survive as f32 metres; invalid ones stay invalid.
                assert!(
                    (gr - wr).abs() < 1e-3 || (*wr <= 0.0 && *gr == 0.0),
                    "stop {k}: {gr} vs {wr}"
                );
            }
        }
    }
    let calib = solve(&out);
    let err = angle_deg(calib.direction, truth.direction);
    assert!(
        err < 3.0 * calib.direction_uncertainty_deg,
        "v off by {err}° (sigma {}°)",
        calib.direction_uncertainty_deg
    );

    // Two joints and no --joint: the error names them.
    let (code, _, stderr) = railcal(&[
        "import-bag",
        bag.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(stderr.contains("\"gripper\", \"rail\""), "{stderr}");
    // A missing topic: the error shows what the bag holds.
    let (code, _, stderr) = railcal(&[
        "import-bag",
        bag.to_str().unwrap(),
        "--scan-topic",
        "/lidar/scan",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    for line in [
        "no scan topic \"/lidar/scan\"",
        "/scan  sensor_msgs/msg/LaserScan",
        "/battery  std_msgs/msg/Float64",
    ] {
        assert!(stderr.contains(line), "{stderr}");
    }
}

#[test]
fn a_continuous_bag_imports_with_its_times_and_track_and_recovers_the_offset() {
    let mut cfg = continuous_scenario("continuous").unwrap();
    cfg.base.lidar.random_start = false;
    cfg.base.lidar.angle_resolution_deg = 0.0;
    let step_deg = cfg.base.lidar.angle_step_deg;
    let (want, truth) = try_simulate_continuous(&cfg, 5).unwrap();
    let track = want.rail_track.clone().unwrap();
    // The bag's clock starts at 1000 s (a ROS time), the session's at 0.
    let t_base = 1000.0;
    let mut messages = Vec::new();
    for (t, x) in track.t_s.iter().zip(&track.rail_mm) {
        let js = joint_state(t_base + t, *x);
        messages.push((1, ns(t_base + t + 0.001), js.encode(Encoding::CDR_LE)));
    }
    for stop in &want.stops {
        for scan in &stop.scans {
            let ts = scan.t_s.as_ref().unwrap();
            let dt = (ts[ts.len() - 1] - ts[0]) / (ts.len() - 1) as f64;
            let msg = laser_scan(scan, t_base + ts[0], dt, step_deg);
            // XCDR2 from this "driver": the reader takes either.
            let enc = Encoding {
                little_endian: true,
                max_align: 4,
            };
            messages.push((0, ns(t_base + ts[0] + 0.002), msg.encode(enc)));
        }
    }
    messages.sort_by_key(|m| m.1);
    let dir = tempfile::tempdir().unwrap();
    let bag = write_bag(dir.path(), &messages);
    let out = dir.path().join("sweep.session.json");
    let stdout = import_ok(&bag.join("rig_0.mcap"), &["--joint", "rail"], &out);
    assert!(stdout.contains("continuous"), "{stdout}");
    let got = railcal::files::read_session(&out).unwrap().session;
    assert_eq!(got.motion, railcal::model::Motion::Continuous);
    let got_track = got.rail_track.as_ref().unwrap();
    assert_eq!(got_track.t_s.len(), track.t_s.len());
    // Times keep their differences (the origin moves to the first message).
    let shift = got_track.t_s[0] - track.t_s[0];
    for (g, w) in got_track.t_s.iter().zip(&track.t_s) {
        assert!((g - w - shift).abs() < 1e-6, "{g} vs {w}");
    }
    assert_eq!(got.stops.len(), want.stops.len());
    for (g, w) in got.stops.iter().zip(&want.stops) {
        let (gt, wt) = (
            g.scans[0].t_s.as_ref().unwrap(),
            w.scans[0].t_s.as_ref().unwrap(),
        );
        for (a, b) in gt.iter().zip(wt) {
            assert!((a - b - shift).abs() < 1e-6);
        }
        assert!((g.rail_mm - w.rail_mm).abs() < 1e-6);
    }
    let calib = solve(&out);
    let err = angle_deg(calib.direction, truth.direction);
    assert!(
        err < 3.0 * calib.direction_uncertainty_deg,
        "v off by {err}°"
    );
    let offset = calib.time_offset.unwrap();
    let true_offset = truth.continuous.unwrap().time_offset_s;
    let sigma = offset.uncertainty_s.unwrap();
    assert!(
        (offset.offset_s - true_offset).abs() < 3.0 * sigma,
        "offset {} vs {true_offset} (sigma {sigma})",
        offset.offset_s
    );
}

#[test]
fn a_db3_bag_or_garbage_is_refused_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let db3 = dir.path().join("old");
    std::fs::create_dir_all(&db3).unwrap();
    std::fs::write(db3.join("old_0.db3"), b"SQLite format 3\0").unwrap();
    let err = read_bag(&db3, &[]).unwrap_err().to_string();
    assert!(err.contains("ros2 bag convert"), "{err}");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"definitely not an mcap file").unwrap();
    let err = read_bag(&junk, &[]).unwrap_err().to_string();
    assert!(err.contains("junk.mcap"), "{err}");
    // Truncated bags fail cleanly at every length.
    let mut bytes = std::io::Cursor::new(Vec::new());
    let scan = LaserScan {
        ranges: vec![1.0; 50],
        ..LaserScan::default()
    };
    write_mcap(
        &mut bytes,
        &TOPICS[..1],
        &[(0, 1, scan.encode(Encoding::CDR_LE))],
    )
    .unwrap();
    let full = bytes.into_inner();
    for cut in (0..full.len()).step_by(7) {
        std::fs::write(&junk, &full[..cut]).unwrap();
        // Either an error or fewer messages: never a panic.
        if let Ok(bag) = read_bag(&junk, &["/scan"]) {
            assert!(bag.messages.len() <= 1);
        }
    }
}

#[test]
fn an_assembled_cloud_exports_as_a_point_cloud2_that_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let (session, calib) = solved_paper_like(dir.path());
    let ply = dir.path().join("cloud.ply");
    let mcap = dir.path().join("cloud.mcap");
    for out in [&ply, &mcap] {
        let (code, _, stderr) = railcal(&[
            "assemble",
            session.to_str().unwrap(),
            "--calib",
            calib.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{stderr}");
    }
    let points = railcal::files::ply::read_ply(&std::fs::read(&ply).unwrap(), "ply").unwrap();
    let bag = read_bag(&mcap, &["/railcal/cloud"]).unwrap();
    assert_eq!(bag.topics[0].type_name, types::POINT_CLOUD2);
    assert_eq!(bag.topics[0].encoding, "cdr");
    assert_eq!(bag.messages.len(), 1);
    let cloud = PointCloud2::decode(&bag.messages[0].data).unwrap();
    assert_eq!(cloud.header.frame_id, "railcal_stop0");
    assert_eq!(cloud.width as usize, points.len());
    assert_eq!(cloud.data.len(), points.len() * cloud.point_step as usize);
    let names: Vec<&str> = cloud.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["x", "y", "z", "intensity", "stop"]);
    let f32_at = |i: usize, off: usize| {
        let at = i * cloud.point_step as usize + off;
        f32::from_le_bytes(cloud.data[at..at + 4].try_into().unwrap())
    };
    for (i, p) in points.iter().enumerate().step_by(97) {
        for axis in 0..3 {
            let want = (p.xyz_mm[axis] * 1e-3) as f32;
            assert!((f32_at(i, 4 * axis) - want).abs() <= 1e-6 * want.abs().max(1e-3));
        }
        assert_eq!(f32_at(i, 12), p.intensity);
    }
}

/// The fixtures written by `tests/data/bags/make_bags.py` (Foxglove's Python MCAP and
/// ROS 2 writers, independent of railcal) and their truth.
fn fixture(name: &str) -> std::path::PathBuf {
    data(&format!("bags/{name}"))
}

fn fixture_truth() -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(fixture("truth.json")).unwrap()).unwrap()
}

fn truth_direction(truth: &serde_json::Value) -> [f64; 3] {
    let v: Vec<f64> = truth["direction"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    [v[0], v[1], v[2]]
}

#[test]
fn an_independently_written_stop_and_go_bag_calibrates_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let stdout = import_ok(&fixture("stop_and_go.mcap"), &["--joint", "rail"], &out);
    assert!(stdout.contains("stop-and-go"), "{stdout}");
    let session = railcal::files::read_session(&out).unwrap().session;
    assert_eq!(session.stops.len(), 13, "{stdout}");
    for (k, stop) in session.stops.iter().enumerate() {
        assert!((stop.rail_mm - 10.0 * k as f64).abs() < 1e-9);
        assert_eq!(stop.scans.len(), 2);
        assert_eq!(stop.scans[0].range_mm.len(), 360);
    }
    let calib = solve(&out);
    let truth = fixture_truth();
    // Noise-free ranges, exact to float32: v to well under a millidegree.
    let err = angle_deg(calib.direction, truth_direction(&truth));
    assert!(err < 1e-3, "v off by {err}°");
}

#[test]
fn an_independently_written_sweep_bag_recovers_the_time_offset() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep.json");
    let stdout = import_ok(
        &fixture("sweep.mcap"),
        &["--rail-topic", "/rail/position", "--rail-unit", "mm"],
        &out,
    );
    assert!(stdout.contains("continuous"), "{stdout}");
    let calib = solve(&out);
    let truth = fixture_truth();
    let err = angle_deg(calib.direction, truth_direction(&truth));
    assert!(err < 1e-3, "v off by {err}°");
    let offset = calib.time_offset.unwrap();
    assert!(offset.estimated);
    let want = truth["sweep_time_offset_s"].as_f64().unwrap();
    assert!(
        (offset.offset_s - want).abs() < 1e-5,
        "offset {} s vs {want} s",
        offset.offset_s
    );
}
