//! The calibration report: the HTML rendered from a library calibration of the paper-like
//! sample (content, self-containedness, escaping, excluded stops) and `railcal report` end
//! to end (diagnostics, the other method's curve, the box validation, bad input).
#![allow(clippy::unwrap_used)] // test helpers may panic on bad fixtures

use crate::common::cli as common_cli;
use common_cli::*;

use railcal::files;
use railcal::model::Method;
use railcal::model::{Calibration, IterationRecord, Session};
use railcal::pipeline::{self, CalibrateOptions};
use railcal::report::{self, ReportInput, civil_from_days, format_utc};
use railcal::solver::Solution;
use railcal::solver::sphere_find::SphereDetection;

const DATE: &str = "2026-12-13 01:01:01 UTC";

/// The paper-like sample, the sphere found in it and a solve of `method` on the stops
/// `included` keeps.
fn solved(method: Method, included: &[bool]) -> (Session, SphereDetection, Solution) {
    let session = files::read_session(&data("paper_like.session.json"))
        .unwrap()
        .session;
    let opts = CalibrateOptions {
        method,
        ..CalibrateOptions::default()
    };
    let r = session.sphere_radius_mm.unwrap();
    let detection = pipeline::find(&session, r, &opts).unwrap();
    let stops = pipeline::included_points(&detection, Some(included));
    let solution = pipeline::solve(&session, &stops, r, &opts, None, &mut |_| {}).unwrap();
    (session, detection, solution)
}

/// The report as the workbench would make it: stop 3 unticked (its residual recomputed
/// under the solution so its bar shows, greyed), both methods' curves.
fn render(
    session: &Session,
    detection: &SphereDetection,
    joint: &Solution,
    paper: &Solution,
) -> String {
    let mut included = vec![true; session.stops.len()];
    included[3] = false;
    let calibration: Calibration = joint.to_calibration();
    let all = railcal::solver::solution::stop_residuals(&detection.stop_points(), &joint.model());
    let curves: Vec<(&str, &[IterationRecord])> = vec![
        ("joint", joint.iterations.as_slice()),
        ("paper", paper.iterations.as_slice()),
    ];
    report::render_html(&ReportInput {
        session_source: "tests/data/paper_like.session.json",
        session,
        calibration_source: "solved in the workbench",
        calibration: &calibration,
        radius_sigma_mm: joint.radius_sigma_mm,
        detection: Some(detection),
        stop_residuals: &all,
        included: &included,
        iterations: &curves,
        diagnostics: None,
        validation: None,
        notes: joint.warnings.iter().map(|w| w.to_string()).collect(),
        software_version: env!("CARGO_PKG_VERSION"),
        generated_at: DATE.to_owned(),
    })
}

fn assert_self_contained(html: &str) {
    let lower = html.to_lowercase();
    for banned in [
        "<script", "http://", "https://", "<img", "<link", "@import", "url(",
    ] {
        assert!(!lower.contains(banned), "the report holds {banned:?}");
    }
}

#[test]
fn report_holds_results_charts_stops_version_and_date() {
    let mut included = vec![true; 35];
    included[3] = false;
    let (session, detection, joint) = solved(Method::Joint, &included);
    let (_, _, paper) = solved(Method::Paper, &included);
    assert_eq!(session.stops.len(), 35);
    let html = render(&session, &detection, &joint, &paper);
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(html.trim_end().ends_with("</html>"));
    let v = joint.direction;
    for digits in [
        format!("[{:.6}, {:.6}, {:.6}]", v.x, v.y, v.z),
        format!("{:.4}°", joint.direction_sigma_deg),
        format!("{:.4}°", joint.angle_from_scan_normal_deg()),
        format!("{:.4} mm", joint.mean_abs_residual_mm),
    ] {
        assert!(html.contains(&digits), "{digits} missing");
    }
    for i in 0..35 {
        assert!(
            html.contains(&format!("id=\"stop-{i}\"")),
            "stop {i} missing"
        );
    }
    assert!(html.contains("<tr class=\"excluded\" id=\"stop-3\">"));
    assert!(html.contains("left out of the calibration"));
    assert!(html.contains("stop 3 (excluded)"), "the grey bar of stop 3");
    assert!(html.contains("34 of 35 stops used"));
    let charts = html.matches("<svg").count();
    assert!(charts >= 2, "{charts} charts");
    assert_eq!(html.matches("<figcaption>").count(), charts);
    assert!(html.contains("as in the paper's Fig. 4"));
    assert!(html.contains("The RMS distance of each stop's sphere points"));
    // Both curves and the legend.
    assert!(html.contains("joint: E_0 = ") && html.contains("paper: E_0 = "));
    assert!(html.contains(">paper</text>") && html.contains(">joint</text>"));
    // Setup and conventions.
    assert!(html.contains("railref-sim") && html.contains("P(0) = P(k) + d<sub>k</sub> v"));
    assert!(html.contains("114.000 mm (stated in the session)"));
    assert!(html.contains(&format!("railcal {}", env!("CARGO_PKG_VERSION"))));
    assert!(html.contains(DATE));
    assert!(!html.contains("id=\"diagnostics\"") && !html.contains("id=\"validation\""));
    assert_self_contained(&html);
}

#[test]
fn text_from_files_is_escaped() {
    let included = vec![true; 35];
    let (mut session, detection, joint) = solved(Method::Joint, &included);
    session.notes = Some("<script>alert('x')</script> & <b>bold</b>".to_owned());
    let lidar = session.lidar.as_mut().unwrap();
    lidar.model = Some("\"><svg onload=x>".to_owned());
    lidar.extra.insert(
        "port".into(),
        serde_json::Value::String("/dev/<tty>".into()),
    );
    let html = render(&session, &detection, &joint, &joint);
    assert!(
        html.contains(
            "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; &lt;b&gt;bold&lt;/b&gt;"
        )
    );
    assert!(html.contains("&quot;&gt;&lt;svg onload=x&gt;"));
    assert!(html.contains("port /dev/&lt;tty&gt;"));
    assert!(!html.contains("<b>bold"));
    assert!(!html.contains("<svg onload"));
    assert_self_contained(&html);
}

#[test]
fn dates_of_known_days() {
    assert_eq!(civil_from_days(0), (1970, 1, 1));
    assert_eq!(civil_from_days(11_016), (2000, 2, 29));
    assert_eq!(civil_from_days(20_800), (2026, 12, 13));
    assert_eq!(format_utc(0), "1970-01-01 00:00:00 UTC");
    assert_eq!(format_utc(951_782_400 + 86_399), "2000-02-29 23:59:59 UTC");
    assert_eq!(format_utc(20_800 * 86_400 + 3_661), DATE);
}

#[test]
fn cli_report_with_diagnostics_and_both_curves() {
    let dir = tempfile::tempdir().unwrap();
    let calib = dir.path().join("calib.json");
    let session = data("paper_like.session.json");
    let (code, _, err) = railcal(&[
        "solve",
        session.to_str().unwrap(),
        "--out",
        calib.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let out = dir.path().join("report.html");
    let (code, stdout, err) = railcal(&[
        "report",
        session.to_str().unwrap(),
        "--calib",
        calib.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--diagnostics",
        "--compare",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        stdout.starts_with(&format!("wrote {}", out.display())),
        "{stdout}"
    );
    assert!(stdout.contains("35 of 35 stops used"), "{stdout}");
    assert_eq!(stdout.lines().count(), 1, "{stdout}");
    let html = std::fs::read_to_string(&out).unwrap();
    let c = files::read_calibration(&calib).unwrap();
    let v = c.direction;
    assert!(html.contains(&format!("[{:.6}, {:.6}, {:.6}]", v[0], v[1], v[2])));
    assert!(html.contains(&format!("{:.4}°", c.direction_uncertainty_deg)));
    // The residuals under the stored calibration reproduce its E.
    assert!(
        html.contains(&format!("E {:.4} mm", c.mean_abs_residual_mm)),
        "E recomputed on the session"
    );
    assert!(html.contains("joint (calibration)") && html.contains("paper (re-solved)"));
    assert!(html.contains("id=\"diagnostics\""));
    for check in [
        "leave-one-stop-out",
        "rail scale",
        "range bias",
        "sphere radius",
    ] {
        assert!(html.contains(check), "{check}");
    }
    assert!(html.contains("warm-started from the calibration"));
    assert!(html.contains("<th>overall</th>"));
    assert!(html.matches("<svg").count() >= 2);
    assert_self_contained(&html);
}

#[test]
fn cli_lists_a_stop_without_the_sphere_as_excluded() {
    let dir = tempfile::tempdir().unwrap();
    let mut loaded = files::read_session(&data("paper_like.session.json")).unwrap();
    for scan in &mut loaded.session.stops[7].scans {
        scan.range_mm.iter_mut().for_each(|r| *r = 0.0);
    }
    loaded.session.notes = Some("stop 7 <blanked>".into());
    let session = dir.path().join("blanked.session.json");
    files::write_session(&session, &loaded.session).unwrap();
    let calib = dir.path().join("calib.json");
    let (code, _, err) = railcal(&[
        "solve",
        session.to_str().unwrap(),
        "--out",
        calib.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let out = dir.path().join("r.html");
    let (code, stdout, err) = railcal(&[
        "report",
        session.to_str().unwrap(),
        "--calib",
        calib.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("34 of 35 stops used"), "{stdout}");
    let html = std::fs::read_to_string(&out).unwrap();
    let row_start = html.find("<tr class=\"excluded\" id=\"stop-7\">").unwrap();
    let row = &html[row_start..row_start + html[row_start..].find("</tr>").unwrap()];
    assert!(row.contains("<td>excluded</td>"), "{row}");
    assert_eq!(html.matches("<tr class=\"excluded\"").count(), 1);
    assert!(html.contains("stop 7 &lt;blanked&gt;"));
}

#[test]
fn cli_report_with_the_box_validation() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report.html");
    let (code, stdout, err) = railcal(&[
        "report",
        data("paper_like.session.json").to_str().unwrap(),
        "--calib",
        asset("box_validation.calib.json").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--validation",
        asset("box_validation.session.json").to_str().unwrap(),
        "--nominal",
        "0-1:distance:220:0.5",
        "--nominal",
        "0-2:angle:90:0.001",
        "--nominal",
        "0-2:distance:1:1",
        "--nominal",
        "0-9:angle:90:1",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("validation"), "{stdout}");
    let html = std::fs::read_to_string(&out).unwrap();
    assert!(html.contains("id=\"validation\""));
    assert!(html.contains("box_validation.session.json"));
    // The table and the box top: plane 0 and plane 1, 220 mm apart.
    let row_start = html.find("<tr><td>0–1</td>").unwrap();
    let row = &html[row_start..row_start + html[row_start..].find("</tr>").unwrap()];
    assert!(row.contains("220.0"), "{row}");
    let nominal = html.find("<table class=\"nominal\">").unwrap();
    let nominal = &html[nominal..nominal + html[nominal..].find("</table>").unwrap()];
    assert_eq!(nominal.matches("PASS").count(), 1, "{nominal}");
    assert_eq!(nominal.matches("FAIL").count(), 1, "{nominal}");
    assert!(nominal.contains("n/a (not near-parallel)"), "{nominal}");
    assert!(nominal.contains("n/a (no such pair)"), "{nominal}");
    assert!(html.contains("0.1430"), "the calibration's cone");
    assert_self_contained(&html);
}

#[test]
fn cli_bad_input_exits_2_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.html");
    let session = data("paper_like.session.json");
    let missing = dir.path().join("no-such.calib.json");
    let (code, _, err) = railcal(&[
        "report",
        session.to_str().unwrap(),
        "--calib",
        missing.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no-such.calib.json"), "{err}");
    assert!(!out.exists());

    let bad = dir.path().join("bad.session.json");
    std::fs::write(
        &bad,
        r#"{"format": "railcal-session", "version": 1, "stops": [{"rail_mm": "x", "scans": []}]}"#,
    )
    .unwrap();
    let (code, _, err) = railcal(&[
        "report",
        bad.to_str().unwrap(),
        "--calib",
        asset("box_validation.calib.json").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bad.session.json") && err.contains("stops[0].rail_mm"),
        "{err}"
    );
    assert!(!out.exists());

    // A bad calibration field, a bad nominal value, a missing --calib, --nominal without
    // --validation.
    let bad_calib = dir.path().join("bad.calib.json");
    let text = std::fs::read_to_string(asset("box_validation.calib.json")).unwrap();
    std::fs::write(&bad_calib, text.replace("\"version\": 1", "\"version\": 7")).unwrap();
    let (code, _, err) = railcal(&[
        "report",
        session.to_str().unwrap(),
        "--calib",
        bad_calib.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bad.calib.json") && err.contains("version"),
        "{err}"
    );
    for args in [
        vec![
            "--calib",
            "c.json",
            "--out",
            "r.html",
            "--validation",
            "b.json",
            "--nominal",
            "0-1:height:1:1",
        ],
        vec!["--out", "r.html"],
        vec![
            "--calib",
            "c.json",
            "--out",
            "r.html",
            "--nominal",
            "0-1:angle:90:1",
        ],
    ] {
        let mut argv = vec!["report", session.to_str().unwrap()];
        argv.extend(args);
        let (code, _, err) = railcal(&argv);
        assert_eq!(code, 2, "{argv:?}: {err}");
    }
    assert!(!out.exists());
}

#[test]
fn cli_report_of_free_radius_and_paper_calibrations() {
    let dir = tempfile::tempdir().unwrap();
    let session = data("paper_like.session.json");
    for (extra, expect) in [
        (
            vec!["--free-radius"],
            vec!["mm (estimated)", "paper (re-solved)"],
        ),
        (
            vec!["--method", "paper"],
            vec![
                "paper (Liu et al. 2025, eq. 3-11)",
                "local fit only",
                "paper (calibration)",
                "joint (re-solved)",
            ],
        ),
    ] {
        let calib = dir.path().join("calib.json");
        let mut argv = vec![
            "solve",
            session.to_str().unwrap(),
            "--out",
            calib.to_str().unwrap(),
        ];
        argv.extend(extra.iter().copied());
        let (code, _, err) = railcal(&argv);
        assert_eq!(code, 0, "{err}");
        let out = dir.path().join("r.html");
        let (code, _, err) = railcal(&[
            "report",
            session.to_str().unwrap(),
            "--calib",
            calib.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--compare",
        ]);
        assert_eq!(code, 0, "{extra:?}: {err}");
        let html = std::fs::read_to_string(&out).unwrap();
        for e in expect {
            assert!(html.contains(e), "{extra:?}: {e} missing");
        }
        let c = files::read_calibration(&calib).unwrap();
        if c.radius_estimated {
            // The radius with its 1-σ, from the covariance at the stored estimate.
            let row = format!("{:.3} ± 0.", c.sphere_radius_mm);
            assert!(html.contains(&row), "{row}");
        }
    }
}

#[test]
fn cli_report_in_chinese_translates_the_report_and_keeps_the_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let (session, calib) = solved_paper_like(dir.path());
    let out = dir.path().join("报告.html");
    let (code, stdout, err) = railcal(&[
        "report",
        session.to_str().unwrap(),
        "--calib",
        calib.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--diagnostics",
        "--lang",
        "zh-Hans",
    ]);
    assert_eq!(code, 0, "{err}");
    // The terminal is told in English; the report is Chinese.
    assert!(stdout.starts_with("wrote "), "{stdout}");
    let html = std::fs::read_to_string(&out).unwrap();
    assert!(html.contains("<html lang=\"zh-Hans\">"));
    let zh = |en: &str| {
        railcal::i18n::catalogue()
            .into_iter()
            .find(|(k, _)| k == en)
            .map(|(_, v)| v)
            .unwrap()
    };
    for en in [
        "<h1>Calibration report</h1>\n",
        "leave-one-stop-out",
        "rail scale",
    ] {
        assert!(html.contains(zh(en).trim_end()), "{en:?} in Chinese");
        assert!(!html.contains(en.trim_end()), "{en:?} left in English");
    }
    let c = files::read_calibration(&calib).unwrap();
    let v = c.direction;
    assert!(html.contains(&format!("[{:.6}, {:.6}, {:.6}]", v[0], v[1], v[2])));
    assert_self_contained(&html);

    let (code, _, err) = railcal(&["report", "x", "--calib", "y", "--out", "z", "--lang", "fr"]);
    assert_eq!(code, 2);
    assert!(err.contains("en, zh-Hans"), "{err}");
}
