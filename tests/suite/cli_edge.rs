//! The binary's edge: exit codes, Ctrl-C in a capture, progress without a terminal, shell
//! completions, the manual page, the desktop entry and the window icon.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::cli::railcal;

/// The `railcal` binary cargo built for these tests.
const RAILCAL: &str = env!("CARGO_BIN_EXE_railcal");

#[test]
fn progress_without_a_terminal_is_plain_lines() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let (code, _, stderr) = railcal(&[
        "capture",
        "--plan",
        "0:60:20",
        "--out",
        out.to_str().unwrap(),
        "--sim-speed",
        "50",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        !stderr.contains('\r'),
        "carriage returns in a log: {stderr:?}"
    );
    let progress: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("railcal: capture ["))
        .collect();
    // One line per stop done (0, 1, 2, 3, 4 of 4), none repeated.
    assert_eq!(progress.len(), 5, "{stderr}");
    assert!(progress[4].contains("stop 4 of 4"), "{stderr}");
}

/// Sends SIGINT to a child process.
fn interrupt(pid: u32) {
    let status = Command::new("kill")
        .args(["-INT", &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn stops_in(path: &Path) -> usize {
    railcal::files::read_session(path)
        .map(|l| l.session.stops.len())
        .unwrap_or(0)
}

#[test]
fn ctrl_c_keeps_every_finished_stop_exits_130_and_the_rerun_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.json");
    let args = [
        "capture",
        "--plan",
        "0:200:10",
        "--out",
        out.to_str().unwrap(),
        "--sim-speed",
        "2",
    ];
    let child = Command::new(RAILCAL)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until two stops are on disk (in the capture's journal), then press Ctrl-C.
    let start = Instant::now();
    while railcal::files::journal_stop_count(&out) < 2 {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no stops were captured"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    interrupt(child.id());
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("run the same command again to resume"),
        "{stderr}"
    );
    let kept = stops_in(&out);
    assert!((2..21).contains(&kept), "{kept} stops kept: {stderr}");
    assert!(stderr.contains(&format!("{kept} stops are in")), "{stderr}");

    // The same command again completes the file without repeating a stop.
    let (code, _, stderr) = railcal(&[
        "capture",
        "--plan",
        "0:200:10",
        "--out",
        out.to_str().unwrap(),
        "--sim-speed",
        "50",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stderr.contains(&format!("{kept} of 21 stops already captured")),
        "{stderr}"
    );
    let session = railcal::files::read_session(&out).unwrap().session;
    let rails: Vec<f64> = session.stops.iter().map(|s| s.rail_mm).collect();
    let want: Vec<f64> = (0..21).map(|i| f64::from(i) * 10.0).collect();
    assert_eq!(rails.len(), want.len());
    for (got, want) in rails.iter().zip(&want) {
        assert!((got - want).abs() < 1e-6, "{rails:?}");
    }
}

#[test]
fn a_usage_error_exits_2_from_the_real_binary() {
    let output = Command::new(RAILCAL)
        .args(["solve", "--no-such-flag"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let output = Command::new(RAILCAL).arg("--version").output().unwrap();
    assert_eq!(output.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&output.stdout).starts_with("railcal "));
}

#[test]
fn completions_cover_every_subcommand() {
    let (code, script, stderr) = railcal(&["completions", "bash"]);
    assert_eq!(code, 0, "{stderr}");
    for sub in ["solve", "simulate", "capture", "measure", "report", "man"] {
        assert!(script.contains(sub), "bash completion lacks {sub}");
    }
    for shell in ["zsh", "fish", "elvish", "powershell"] {
        let (code, script, _) = railcal(&["completions", shell]);
        assert_eq!(code, 0, "{shell}");
        assert!(script.contains("railcal"), "{shell}");
    }
    let (code, _, _) = railcal(&["completions", "tcsh"]);
    assert_eq!(code, 2);
}

#[test]
fn the_manual_documents_every_subcommand() {
    let (code, page, stderr) = railcal(&["man"]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        page.starts_with(".ie") || page.contains(".TH railcal 1"),
        "{page}"
    );
    assert!(page.contains("solve"));
    let dir = tempfile::tempdir().unwrap();
    let (code, _, stderr) = railcal(&["man", "--out-dir", dir.path().to_str().unwrap()]);
    assert_eq!(code, 0, "{stderr}");
    for page in ["railcal.1", "railcal-solve.1", "railcal-capture.1"] {
        let text = std::fs::read_to_string(dir.path().join(page)).unwrap();
        assert!(text.contains(".TH"), "{page}");
    }
    let sub = std::fs::read_to_string(dir.path().join("railcal-solve.1")).unwrap();
    assert!(sub.contains("\\-\\-method"), "solve's page lacks --method");
}

#[test]
fn the_desktop_entry_and_icon_match_the_app_id() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let desktop =
        std::fs::read_to_string(root.join(format!("{}.desktop", railcal::ui::APP_ID))).unwrap();
    let value = |key: &str| {
        desktop
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{key}=")))
            .unwrap_or_else(|| panic!("no {key} in the desktop entry"))
    };
    assert_eq!(value("Type"), "Application");
    assert_eq!(value("Icon"), railcal::ui::APP_ID);
    assert_eq!(value("StartupWMClass"), railcal::ui::APP_ID);
    assert!(value("Exec").starts_with("railcal "));
    assert!(root.join(format!("{}.svg", railcal::ui::APP_ID)).exists());
    let icon = railcal::ui::window_icon();
    assert_eq!((icon.width, icon.height), (256, 256));
    assert_eq!(icon.rgba.len(), 256 * 256 * 4);
    // Not blank: the picture has opaque pixels of several colours.
    let opaque: std::collections::BTreeSet<&[u8]> =
        icon.rgba.chunks_exact(4).filter(|p| p[3] == 255).collect();
    assert!(opaque.len() > 8, "{} colours", opaque.len());
}
