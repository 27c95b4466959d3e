//! Where the workbench keeps its settings and autosaved captures when `$HOME` is unset or
//! empty (common on Windows, and for services): the user's home folder as the OS knows it
//! (on Unix the user database), never the working directory.
//!
//! The paths are read from the environment, which a test must not change in its own
//! process (other tests' threads read it): the test runs this binary again, for the one
//! ignored test [`paths_of_this_environment`], in a child process with the environment and
//! the working directory it wants.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use railcal::ui::settings::{default_capture_dir, default_settings_path};

/// The child's marker: the ignored test prints its paths only when it is set.
const CHILD: &str = "RAILCAL_TEST_SETTINGS_PATHS_CHILD";

/// Run by [`no_home_falls_back_to_the_users_home_not_the_working_directory`] in a child
/// process; prints the two paths.
#[test]
#[ignore = "run in a child process by no_home_falls_back_to_the_users_home_not_the_working_directory"]
fn paths_of_this_environment() {
    assert!(
        std::env::var_os(CHILD).is_some(),
        "run by its parent test, with {CHILD} set"
    );
    println!("settings={}", default_settings_path().display());
    println!("captures={}", default_capture_dir().display());
}

/// The current user's home folder in the user database (/etc/passwd), found from the uid
/// in /proc/self/status: independent of `$HOME` and of the code under test.
fn passwd_home() -> PathBuf {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let uid = status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .and_then(|rest| rest.split_whitespace().next())
        .unwrap()
        .to_owned();
    let passwd = std::fs::read_to_string("/etc/passwd").unwrap();
    let home = passwd
        .lines()
        .map(|l| l.split(':').collect::<Vec<_>>())
        .find(|f| f.len() > 5 && f[2] == uid)
        .map(|f| f[5].to_owned())
        .unwrap_or_else(|| panic!("uid {uid} is not in /etc/passwd"));
    PathBuf::from(home)
}

/// The (settings, captures) paths the child prints in the working directory `cwd`, with
/// none of the configuration variables but those of `set`.
fn child_paths(set: &[(&str, &str)], cwd: &Path) -> (PathBuf, PathBuf) {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([
        "--exact",
        "ui_settings_paths::paths_of_this_environment",
        "--ignored",
        "--nocapture",
        "--test-threads",
        "1",
    ])
    .current_dir(cwd)
    .env(CHILD, "1");
    for var in ["HOME", "XDG_CONFIG_HOME", "RAILCAL_CONFIG_DIR", "APPDATA"] {
        cmd.env_remove(var);
    }
    for (var, value) in set {
        cmd.env(var, value);
    }
    let out = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let value = |key: &str| {
        stdout
            .lines()
            // libtest writes "test NAME ... " before the first line printed.
            .find_map(|l| l.split_once(key).map(|(_, rest)| rest))
            .map(PathBuf::from)
            .unwrap_or_else(|| panic!("no {key} in {stdout}"))
    };
    (value("settings="), value("captures="))
}

#[test]
fn no_home_falls_back_to_the_users_home_not_the_working_directory() {
    let cwd = tempfile::tempdir().unwrap();
    let cwd = cwd.path().canonicalize().unwrap();
    let home = passwd_home();
    let unset: &[(&str, &str)] = &[];
    for env in [unset, &[("HOME", "")]] {
        let (settings, captures) = child_paths(env, &cwd);
        for p in [&settings, &captures] {
            assert!(p.is_absolute(), "{env:?}: {} is relative", p.display());
            assert!(
                !p.starts_with(&cwd),
                "{env:?}: {} is in the working directory",
                p.display()
            );
        }
        assert_eq!(
            settings,
            home.join(".config/railcal/settings.json"),
            "{env:?}"
        );
        assert_eq!(captures, home.join("railcal-captures"), "{env:?}");
    }
    // The variables, when set, come first, as documented.
    let (settings, _) = child_paths(&[("XDG_CONFIG_HOME", "/xdg/config")], &cwd);
    assert_eq!(settings, Path::new("/xdg/config/railcal/settings.json"));
    let both = [
        ("XDG_CONFIG_HOME", "/xdg/config"),
        ("RAILCAL_CONFIG_DIR", "/rc"),
    ];
    let (settings, _) = child_paths(&both, &cwd);
    assert_eq!(settings, Path::new("/rc/settings.json"));
}
