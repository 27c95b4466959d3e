//! Test support for the command line, shared by the CLI test files (included by `#[path]`):
//! run `railcal` in-process and find the sample files.
#![allow(dead_code)] // each test file uses some of these

use std::path::{Path, PathBuf};

use railcal::cli::{Output, run};

/// A file of `tests/data`.
pub fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// A file of `assets`.
pub fn asset(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets")
        .join(name)
}

/// Runs a command line in-process; returns (exit code, stdout, stderr).
pub fn railcal(args: &[&str]) -> (i32, String, String) {
    let mut out = Vec::new();
    let mut err = Vec::new();
    let argv = std::iter::once("railcal").chain(args.iter().copied());
    let code = run(
        argv,
        &mut Output {
            out: &mut out,
            err: &mut err,
            err_is_terminal: false,
        },
    );
    (
        code,
        String::from_utf8_lossy(&out).into_owned(),
        String::from_utf8_lossy(&err).into_owned(),
    )
}

/// Solves the paper-like sample into `dir/calib.json`; returns (session, calibration) paths.
pub fn solved_paper_like(dir: &Path) -> (PathBuf, PathBuf) {
    let session = data("paper_like.session.json");
    let calib = dir.join("calib.json");
    let (code, _, stderr) = railcal(&[
        "solve",
        session.to_str().expect("UTF-8 path"),
        "--out",
        calib.to_str().expect("UTF-8 path"),
    ]);
    assert_eq!(code, 0, "{stderr}");
    (session, calib)
}
