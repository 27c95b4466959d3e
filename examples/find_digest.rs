//! Prints a digest of what the sphere finder selects and the v solved from it, for every
//! sample session (tests/data, assets, and the directories given as arguments) and every
//! named scenario (seed 11), plus two dense scenes: one line per case with the stops
//! found, the points, a hash of the selected (stop, scan, return) keys, a hash of the
//! stops' fitted circles to the last bit, and v to the last bit. Run it before and after a
//! change to the finder and `diff` the outputs: equal lines mean the same returns were
//! found, the same circles fitted and the same v solved.
//!
//! ```sh
//! cargo run --release --example find_digest -- /work/shared/data > before.txt
//! ```
//!
//! `--write DIR` writes the simulated sessions to DIR instead (NAME.session.json), so that
//! a build of the finder from before a change can digest the same sessions (pass DIR).

use std::hash::{DefaultHasher, Hash, Hasher};
use std::path::{Path, PathBuf};

use railcal::files::{read_session, write_session};
use railcal::model::Session;
use railcal::pipeline::{self, CalibrateOptions};
use railcal::sim::{SCENARIOS, densified, scenario, simulate};

fn digest(name: &str, session: &Session) -> String {
    let Some(radius_mm) = session.sphere_radius_mm else {
        return format!("{name}: no sphere radius");
    };
    let opts = CalibrateOptions::default();
    let det = match pipeline::find(session, radius_mm, &opts) {
        Ok(d) => d,
        Err(e) => return format!("{name}: find error: {e}"),
    };
    let mut hasher = DefaultHasher::new();
    let mut circles = DefaultHasher::new();
    let mut points = 0;
    for s in &det.stops {
        for &(scan, i) in &s.returns {
            (s.stop_index, scan, i).hash(&mut hasher);
            points += 1;
        }
        if let Some(fit) = &s.circle {
            let c = &fit.circle;
            (
                c.center_mm.x.to_bits(),
                c.center_mm.y.to_bits(),
                c.radius_mm.to_bits(),
            )
                .hash(&mut circles);
        }
    }
    let stops = det.stop_points();
    let v = match pipeline::solve(session, &stops, radius_mm, &opts, None, &mut |_| {}) {
        Ok(sol) => format!("{:?}", [sol.direction.x, sol.direction.y, sol.direction.z]),
        Err(e) => format!("solve error: {e}"),
    };
    format!(
        "{name}: stops {} points {points} keys {:016x} circles {:016x} v {v} warnings {}",
        det.stops_found(),
        hasher.finish(),
        circles.finish(),
        det.warnings.len()
    )
}

fn sessions_in(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(".session.json"))
        .collect();
    files.sort();
    files
}

/// The simulated cases: every named scenario (seed 11), and two dense cluttered scenes.
fn simulated() -> Vec<(String, Session)> {
    let mut out = Vec::new();
    for (name, _) in SCENARIOS {
        let Some(cfg) = scenario(name) else { continue };
        out.push((name.to_string(), simulate(&cfg, 11).0));
    }
    for name in ["room-pole", "poles-legs"] {
        let Some(cfg) = scenario(name) else { continue };
        let cfg = densified(&cfg, 300, 2000);
        out.push((cfg.name.replace(' ', "-"), simulate(&cfg, 11).0));
    }
    out
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let [flag, dir] = &args[..]
        && flag == "--write"
    {
        for (name, session) in simulated() {
            let path = Path::new(dir).join(format!("{name}.session.json"));
            if let Err(e) = write_session(&path, &session) {
                eprintln!("find_digest: {e}");
                std::process::exit(1);
            }
        }
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut dirs = vec![root.join("tests/data"), root.join("assets")];
    dirs.extend(args.iter().map(PathBuf::from));
    for dir in &dirs {
        for path in sessions_in(dir) {
            let name = path.display().to_string();
            match read_session(&path) {
                Ok(loaded) => println!("{}", digest(&name, &loaded.session)),
                Err(e) => println!("{name}: read error: {e}"),
            }
        }
    }
    for (name, session) in simulated() {
        println!("{}", digest(&name, &session));
    }
}
