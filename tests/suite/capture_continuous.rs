//! `railcal capture --continuous` on the simulated rig: the session it writes, the solve
//! of it, and kill -9 at random moments followed by reruns that resume.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use railcal::device::sequencer::{SweepPlan, completed_passes};
use railcal::files::{self, journal_path};
use railcal::model::{Motion, Session};
use rand::{Rng, SeedableRng};

use crate::common::cli::railcal;

const RAILCAL: &str = env!("CARGO_BIN_EXE_railcal");

fn sweep_args(out: &Path) -> Vec<String> {
    [
        "capture",
        "--continuous",
        "--sweep",
        "0:100",
        "--sweep-feed",
        "1200,600",
        "--passes",
        "4",
        "--dwell-s",
        "0.3",
        "--sim-speed",
        "8",
        "--out",
    ]
    .iter()
    .map(ToString::to_string)
    .chain([out.to_string_lossy().into_owned()])
    .collect()
}

/// First-return times of every stop, in file order.
fn first_times(s: &Session) -> Vec<f64> {
    s.stops
        .iter()
        .map(|st| st.scans[0].t_s.as_ref().unwrap()[0])
        .collect()
}

#[test]
fn a_continuous_capture_writes_a_session_that_solves_with_the_offset() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep.json");
    let args = sweep_args(&out);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, _, err) = railcal(&args);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("revolutions into"), "{err}");
    assert!(!journal_path(&out).exists());
    let s = files::read_session(&out).unwrap().session;
    assert_eq!(s.motion, Motion::Continuous);
    let plan = SweepPlan::new(0.0, 100.0, vec![1200.0, 600.0], 4).unwrap();
    assert_eq!(completed_passes(s.rail_track.as_ref().unwrap(), &plan), 4);
    // 4 passes of 100 mm at 20 and 10 mm/s: 30 s of motion, ~10 revolutions a second.
    assert!(s.stops.len() > 250, "{}", s.stops.len());
    let times = first_times(&s);
    assert!(
        times.windows(2).all(|w| w[1] > w[0]),
        "revolutions out of order"
    );
    // The simulated rail's reports are 20 ms late: the solve finds it within 4σ.
    let (code, stdout, err) = railcal(&["solve", out.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let cal: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let (tau, sigma) = (
        cal["time_offset_s"].as_f64().unwrap(),
        cal["time_offset_uncertainty_s"].as_f64().unwrap(),
    );
    eprintln!(
        "sim sweep: τ = {:.2} ± {:.2} ms (truth 20 ms)",
        tau * 1e3,
        sigma * 1e3
    );
    assert!((tau - 0.020).abs() < 4.0 * sigma, "τ {tau} ± {sigma}");
    assert!(sigma < 0.005, "σ(τ) {sigma}");
}

#[test]
fn a_kill_at_any_moment_leaves_a_readable_file_and_reruns_resume_with_nothing_lost_or_repeated() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("killed.json");
    let args = sweep_args(&out);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let mut snapshots: Vec<Session> = Vec::new();
    for k in 0..5 {
        let mut child = Command::new(RAILCAL)
            .args(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Anywhere from start-up (journal being created) to well into a pass.
        let wait = Duration::from_millis(rng.random_range(30..1500));
        std::thread::sleep(wait);
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        // Whatever is on disk is readable: the session file (if any) as it is, and the
        // journal folded into it, as the next run does first.
        if out.exists() {
            files::read_session(&out).unwrap_or_else(|e| panic!("kill {k} after {wait:?}: {e}"));
        }
        files::recover(&out).unwrap_or_else(|e| panic!("kill {k} after {wait:?}: {e}"));
        if out.exists() {
            snapshots.push(files::read_session(&out).unwrap().session);
        }
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, _, err) = railcal(&args);
    assert_eq!(code, 0, "{err}");
    let last = files::read_session(&out).unwrap().session;
    let plan = SweepPlan::new(0.0, 100.0, vec![1200.0, 600.0], 4).unwrap();
    assert_eq!(
        completed_passes(last.rail_track.as_ref().unwrap(), &plan),
        4
    );
    // Nothing lost: every snapshot is a prefix of the final file (stops and track).
    for (k, snap) in snapshots.iter().enumerate() {
        assert!(snap.stops.len() <= last.stops.len(), "snapshot {k}");
        assert_eq!(
            snap.stops[..],
            last.stops[..snap.stops.len()],
            "snapshot {k}"
        );
        let (a, b) = (
            snap.rail_track.as_ref().unwrap(),
            last.rail_track.as_ref().unwrap(),
        );
        assert_eq!(a.t_s[..], b.t_s[..a.t_s.len()], "snapshot {k}");
    }
    // Nothing repeated: revolutions strictly in time order across the runs.
    let times = first_times(&last);
    assert!(times.windows(2).all(|w| w[1] > w[0]), "a revolution twice");
    eprintln!(
        "kill -9 x5: {} snapshots ({:?} stops), final {} stops",
        snapshots.len(),
        snapshots.iter().map(|s| s.stops.len()).collect::<Vec<_>>(),
        last.stops.len()
    );
    assert!(
        !snapshots.is_empty(),
        "no kill landed after the first revolution"
    );
}
