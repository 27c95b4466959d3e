//! rosbag2 in and out: bags written here from simulated rigs, in the layouts
//! `ros2 bag record` writes (MCAP, and sqlite3 as Foxy and Jazzy lay it out, compressed or
//! not), import to the sessions they encode (stop-and-go and continuous), the same session
//! from either storage, and calibrate to the truth; missing topics say what the bag holds;
//! bad sqlite3 rows are named; an exported PointCloud2 reads back.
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

/// How a test stores its bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Storage {
    /// MCAP, as `ros2 bag record -s mcap` writes it (the default since Iron).
    Mcap,
    /// sqlite3 as Foxy wrote it: `topics` without `type_description_hash`, no other tables.
    Db3Foxy,
    /// sqlite3 as Jazzy writes it: the `schema`, `metadata` and `message_definitions`
    /// tables, `topics.type_description_hash`, and topic ids that are not 1, 2, 3.
    Db3Jazzy,
}

impl Storage {
    fn extension(self) -> &'static str {
        match self {
            Storage::Mcap => "mcap",
            Storage::Db3Foxy | Storage::Db3Jazzy => "db3",
        }
    }
}

/// The topic id of topic index `i` in a written sqlite3 bag.
fn db3_topic_id(storage: Storage, i: usize) -> i64 {
    match storage {
        Storage::Db3Jazzy => 10 * (i as i64 + 1) + 3,
        _ => i as i64 + 1,
    }
}

/// Writes `messages` of `topics` as one rosbag2 sqlite3 file at `path`, with rosbag2's
/// schema for `storage` (`sqlite_storage.cpp` of the Foxy and Jazzy releases).
fn write_db3(
    path: &Path,
    storage: Storage,
    topics: &[(&str, &str)],
    messages: &[(usize, u64, Vec<u8>)],
) {
    let mut db = rusqlite::Connection::open(path).unwrap();
    let jazzy = storage == Storage::Db3Jazzy;
    let hash = if jazzy {
        ", type_description_hash TEXT NOT NULL"
    } else {
        ""
    };
    db.execute_batch(&format!(
        "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, \
         serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL{hash});
         CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, \
         timestamp INTEGER NOT NULL, data BLOB NOT NULL);
         CREATE INDEX timestamp_idx ON messages (timestamp ASC);"
    ))
    .unwrap();
    if jazzy {
        db.execute_batch(
            "CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
             INSERT INTO schema VALUES (4, 'jazzy');
             CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, \
             metadata TEXT NOT NULL);
             INSERT INTO metadata (metadata_version, metadata) VALUES (9, 'version: 9');
             CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, \
             encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL, \
             type_description_hash TEXT NOT NULL);",
        )
        .unwrap();
    }
    let tx = db.transaction().unwrap();
    for (i, (name, type_name)) in topics.iter().enumerate() {
        let id = db3_topic_id(storage, i);
        let qos = "- history: 3\n  depth: 0\n";
        if jazzy {
            tx.execute(
                "INSERT INTO topics VALUES (?1, ?2, ?3, 'cdr', ?4, 'RIHS01_00')",
                rusqlite::params![id, name, type_name, qos],
            )
        } else {
            tx.execute(
                "INSERT INTO topics VALUES (?1, ?2, ?3, 'cdr', ?4)",
                rusqlite::params![id, name, type_name, qos],
            )
        }
        .unwrap();
    }
    for (topic, log_time_ns, data) in messages {
        tx.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES (?1, ?2, ?3)",
            rusqlite::params![
                db3_topic_id(storage, *topic),
                i64::try_from(*log_time_ns).unwrap(),
                data
            ],
        )
        .unwrap();
    }
    tx.commit().unwrap();
}

/// A rosbag2 folder `dir/rig` as `ros2 bag record -s STORAGE -o rig` makes it; returns
/// (the folder, its storage file).
fn write_bag(
    dir: &Path,
    storage: Storage,
    messages: &[(usize, u64, Vec<u8>)],
) -> (std::path::PathBuf, std::path::PathBuf) {
    let bag = dir.join("rig");
    std::fs::create_dir_all(&bag).unwrap();
    let file = bag.join(format!("rig_0.{}", storage.extension()));
    match storage {
        Storage::Mcap => {
            let out = std::fs::File::create(&file).unwrap();
            write_mcap(std::io::BufWriter::new(out), &TOPICS, messages).unwrap();
        }
        Storage::Db3Foxy | Storage::Db3Jazzy => write_db3(&file, storage, &TOPICS, messages),
    }
    std::fs::write(
        bag.join("metadata.yaml"),
        format!(
            "rosbag2_bagfile_information:\n  storage_identifier: {}\n",
            if storage == Storage::Mcap {
                "mcap"
            } else {
                "sqlite3"
            }
        ),
    )
    .unwrap();
    (bag, file)
}

/// `file` compressed as `ros2 bag record --compression-mode file --compression-format
/// zstd` leaves it: `file.zstd`, one zstd frame.
fn zstd_file(file: &Path) -> std::path::PathBuf {
    let out = file.with_file_name(format!(
        "{}.zstd",
        file.file_name().unwrap().to_str().unwrap()
    ));
    let bytes = std::fs::read(file).unwrap();
    std::fs::write(&out, zstd::encode_all(&bytes[..], 3).unwrap()).unwrap();
    out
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

/// What `import-bag` said about the bag, without the bag's name.
fn summary(stdout: &str) -> &str {
    let first = stdout.lines().next().unwrap_or_default();
    first.split_once(": ").map_or(first, |(_, rest)| rest)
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
    // The bag folder in MCAP and in sqlite3 storage: the same session from either.
    let mut bags = Vec::new();
    for storage in [Storage::Mcap, Storage::Db3Jazzy] {
        let (bag, _) = write_bag(&dir.path().join(storage.extension()), storage, &messages);
        bags.push(bag);
    }
    let out = dir.path().join("imported.session.json");
    let stdout = import_ok(&bags[1], &["--joint", "rail"], &out);
    assert!(stdout.contains("stop-and-go"), "{stdout}");
    let from_mcap = dir.path().join("from_mcap.session.json");
    let mcap_stdout = import_ok(&bags[0], &["--joint", "rail"], &from_mcap);
    assert_eq!(summary(&mcap_stdout), summary(&stdout));
    assert_eq!(
        std::fs::read_to_string(&from_mcap).unwrap(),
        std::fs::read_to_string(&out).unwrap()
    );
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

    for bag in &bags {
        // Two joints and no --joint: the error names them.
        let (code, _, stderr) = railcal(&[
            "import-bag",
            bag.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 2);
        assert!(stderr.contains("\"gripper\", \"rail\""), "{stderr}");
        // A missing topic: the error shows what the bag holds, with every topic's count.
        let (code, _, stderr) = railcal(&[
            "import-bag",
            bag.to_str().unwrap(),
            "--scan-topic",
            "/lidar/scan",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 2);
        let stops = want.stops.len();
        for line in [
            "no scan topic \"/lidar/scan\"".to_owned(),
            format!("/scan  sensor_msgs/msg/LaserScan  {} messages", 2 * stops),
            format!(
                "/joint_states  sensor_msgs/msg/JointState  {} messages",
                26 * stops
            ),
            format!("/battery  std_msgs/msg/Float64  {stops} messages"),
        ] {
            assert!(stderr.contains(&line), "{line}: {stderr}");
        }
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
    // The storage file itself, of either storage, plain or file-compressed: one session.
    let mut files = Vec::new();
    for storage in [Storage::Mcap, Storage::Db3Foxy] {
        let (_, file) = write_bag(&dir.path().join(storage.extension()), storage, &messages);
        files.push(zstd_file(&file));
        files.push(file);
    }
    let out = dir.path().join("sweep.session.json");
    let stdout = import_ok(files.last().unwrap(), &["--joint", "rail"], &out);
    assert!(stdout.contains("continuous"), "{stdout}");
    for (i, file) in files.iter().enumerate() {
        let other = dir.path().join(format!("other{i}.session.json"));
        let other_stdout = import_ok(file, &["--joint", "rail"], &other);
        assert_eq!(
            summary(&other_stdout),
            summary(&stdout),
            "{}",
            file.display()
        );
        assert_eq!(
            std::fs::read_to_string(&other).unwrap(),
            std::fs::read_to_string(&out).unwrap(),
            "{}",
            file.display()
        );
    }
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
fn garbage_and_truncated_bags_fail_cleanly_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("old");
    std::fs::create_dir_all(&folder).unwrap();
    // A header and nothing else; then plain junk.
    std::fs::write(folder.join("old_0.db3"), b"SQLite format 3\0").unwrap();
    let err = read_bag(&folder, &[]).unwrap_err().to_string();
    assert!(err.contains("old_0.db3"), "{err}");
    std::fs::write(folder.join("old_0.db3"), b"definitely not a database").unwrap();
    let err = read_bag(&folder, &[]).unwrap_err().to_string();
    assert!(
        err.contains("old_0.db3") && err.contains("not an SQLite database"),
        "{err}"
    );
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(empty.join("metadata.yaml"), "").unwrap();
    let err = read_bag(&empty, &[]).unwrap_err().to_string();
    assert!(err.contains("no .mcap or .db3 file"), "{err}");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"definitely not an mcap file").unwrap();
    let err = read_bag(&junk, &[]).unwrap_err().to_string();
    assert!(err.contains("junk.mcap"), "{err}");
    let zst = dir.path().join("junk.db3.zstd");
    std::fs::write(&zst, b"\x28\xb5\x2f\xfd not really").unwrap();
    let err = read_bag(&zst, &[]).unwrap_err().to_string();
    assert!(
        err.contains("junk.db3.zstd") && err.contains("decompress"),
        "{err}"
    );
    // Truncated bags fail cleanly at every length: either an error or fewer messages,
    // never a panic.
    let scan = LaserScan {
        ranges: vec![1.0; 50],
        ..LaserScan::default()
    };
    let messages: Vec<(usize, u64, Vec<u8>)> = (0..40)
        .map(|i| (0, 1 + i, scan.encode(Encoding::CDR_LE)))
        .collect();
    for storage in [Storage::Mcap, Storage::Db3Jazzy] {
        let (_, file) = write_bag(&dir.path().join(storage.extension()), storage, &messages);
        let full = std::fs::read(&file).unwrap();
        let cut_file = dir.path().join(format!("cut.{}", storage.extension()));
        let mut cuts = 0;
        for cut in (0..full.len()).step_by(full.len() / 97 + 1) {
            std::fs::write(&cut_file, &full[..cut]).unwrap();
            match read_bag(&cut_file, &["/scan"]) {
                Ok(bag) => assert!(bag.messages.len() <= messages.len()),
                Err(e) => assert!(e.to_string().contains("cut."), "{e}"),
            }
            cuts += 1;
        }
        assert!(cuts > 90, "{cuts} cuts");
        assert_eq!(read_bag(&file, &["/scan"]).unwrap().messages.len(), 40);
    }
}

/// A small sqlite3 bag of two LaserScans (rows 1 and 2) and a Float64 (row 3), spoiled
/// by `sql`; the error `read_bag` gives for it.
fn spoiled_db3(sql: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.db3");
    let scan = LaserScan::default().encode(Encoding::CDR_LE);
    let messages = [
        (0, 10, scan.clone()),
        (0, 20, scan),
        (2, 30, encode_float64(1.0, Encoding::CDR_LE)),
    ];
    write_db3(&file, Storage::Db3Foxy, &TOPICS, &messages);
    rusqlite::Connection::open(&file)
        .unwrap()
        .execute_batch(sql)
        .unwrap();
    let err = read_bag(&file, &["/scan"]).unwrap_err().to_string();
    assert!(err.contains("bad.db3"), "{err}");
    err
}

#[test]
fn a_db3_with_bad_rows_is_refused_naming_the_table_row_and_column() {
    for (sql, want) in [
        (
            "UPDATE messages SET timestamp = 'soon' WHERE id = 2",
            "table messages, row 2: timestamp is text, not an integer",
        ),
        (
            "UPDATE messages SET timestamp = -5 WHERE id = 1",
            "table messages, row 1: timestamp -5 is negative",
        ),
        (
            "UPDATE messages SET data = 'abc' WHERE id = 2",
            "table messages, row 2: data is text, not a blob",
        ),
        (
            "UPDATE messages SET topic_id = 99 WHERE id = 3",
            "table messages, row 3: topic_id 99 is not in table topics",
        ),
        (
            "UPDATE topics SET name = x'00ff' WHERE id = 2",
            "table topics, row 2: name is a blob, not text",
        ),
        (
            "INSERT INTO topics VALUES (7, '/scan2', x'01', 'cdr', '')",
            "table topics, row 7: type is a blob, not text",
        ),
        (
            "ALTER TABLE topics RENAME COLUMN type TO kind",
            "table topics has no column type (its columns: id, name, kind,",
        ),
        (
            "ALTER TABLE messages RENAME COLUMN data TO payload",
            "table messages has no column data",
        ),
        (
            "DROP TABLE topics",
            "no table topics: not a rosbag2 sqlite3 bag (its tables: messages)",
        ),
        (
            "UPDATE messages SET data = x'28b52ffd00' WHERE id = 1",
            "table messages, row 1: its zstd-compressed data does not decompress",
        ),
    ] {
        let err = spoiled_db3(sql);
        assert!(err.contains(want), "{sql}: {err}");
    }
    // Rows of topics not asked for are counted, not read: a bad blob there is harmless.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("ok.db3");
    write_db3(
        &file,
        Storage::Db3Foxy,
        &TOPICS,
        &[(2, 30, encode_float64(1.0, Encoding::CDR_LE))],
    );
    rusqlite::Connection::open(&file)
        .unwrap()
        .execute_batch("UPDATE messages SET data = 'abc'")
        .unwrap();
    let bag = read_bag(&file, &["/scan"]).unwrap();
    assert_eq!(bag.topics[bag.topic("/battery").unwrap()].count, 1);
    assert!(bag.messages.is_empty());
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
/// ROS 2 writers, and the `rosbags` package's rosbag2 writer, independent of railcal) and
/// their truth.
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

#[test]
fn bags_written_by_rosbags_in_sqlite3_import_to_the_sessions_of_their_mcap_twins() {
    // The same messages, by two independent writers: Foxglove's single MCAP files and
    // rosbags' bag folders in sqlite3 storage (the sweep's messages zstd-compressed).
    let dir = tempfile::tempdir().unwrap();
    let stop_and_go: &[&str] = &["--joint", "rail"];
    let sweep: &[&str] = &["--rail-topic", "/rail/position", "--rail-unit", "mm"];
    for (name, args, motion, compressed) in [
        ("stop_and_go", stop_and_go, "stop-and-go", false),
        ("sweep", sweep, "continuous", true),
    ] {
        let folder = fixture(&format!("{name}_db3"));
        let db3 = folder.join(format!("{name}_db3.db3"));
        // What the fixture is: rosbags' Jazzy-like layout, compressed as documented.
        let db =
            rusqlite::Connection::open_with_flags(&db3, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
                .unwrap();
        let distro: String = db
            .query_row("SELECT ros_distro FROM schema", [], |r| r.get(0))
            .unwrap();
        assert_eq!(distro, "rosbags");
        let first: Vec<u8> = db
            .query_row("SELECT data FROM messages ORDER BY id LIMIT 1", [], |r| {
                r.get(0)
            })
            .unwrap();
        assert_eq!(
            first.starts_with(&[0x28, 0xB5, 0x2F, 0xFD]),
            compressed,
            "{name}"
        );
        let from_mcap = dir.path().join(format!("{name}.mcap.session.json"));
        let from_db3 = dir.path().join(format!("{name}.db3.session.json"));
        let mcap_stdout = import_ok(&fixture(&format!("{name}.mcap")), args, &from_mcap);
        let db3_stdout = import_ok(&folder, args, &from_db3);
        assert!(db3_stdout.contains(motion), "{db3_stdout}");
        assert_eq!(summary(&db3_stdout), summary(&mcap_stdout));
        assert_eq!(
            std::fs::read_to_string(&from_db3).unwrap(),
            std::fs::read_to_string(&from_mcap).unwrap(),
            "{name}"
        );
    }
}
