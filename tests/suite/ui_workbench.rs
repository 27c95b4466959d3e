//! The workbench driven as a user would, headless (egui_kittest): connect the simulated
//! rig, capture, solve, check the figures shown against the library, exclude a stop, open
//! a bad file, and render every panel.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use egui::accesskit::Role;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;

use railcal::device::source::no_waker;
use railcal::model::Motion;
use railcal::pipeline::{self, CalibrateOptions};
use railcal::ui::Workbench;
use railcal::ui::capture::CapturePanel;
use railcal::ui::files_panel::FilesPanel;
use railcal::ui::live::LiveScan;
use railcal::ui::planning::Planner;
use railcal::ui::rig_state::RigState;
use railcal::ui::scene::SceneView;
use railcal::ui::settings::{CaptureMode, Settings};
use railcal::ui::solve::SolvePanel;
use railcal::ui::stops::StopsPanel;
use railcal::ui::validate::ValidatePanel;

use crate::common::ui::{button_enabled, click_tab, harness, step_until};

fn fast_sim_settings(dir: &Path) -> Settings {
    Settings {
        sim_speed: 50.0,
        plan_start_mm: 0.0,
        plan_end_mm: 170.0,
        plan_step_mm: 10.0,
        capture_dir: dir.to_path_buf(),
        ..Settings::default()
    }
}

/// A workbench with `settings`, connected to the simulated rig.
fn connected(settings: Settings) -> Harness<'static, Workbench> {
    let mut h = harness(settings);
    h.get_by_label("Connect devices").click();
    step_until(&mut h, "the rig to connect", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    h
}

/// Clicks `label` (Start or Resume capture) and steps until the capture runs.
fn start_capturing(h: &mut Harness<'_, Workbench>, label: &str) {
    h.get_by_label(label).click();
    step_until(h, "the capture to start", |a| {
        matches!(a.rig, RigState::Capturing(_))
    });
}

/// The Capture panel's planner.
fn planner(a: &Workbench) -> &Planner {
    &a.panel::<CapturePanel>().unwrap().planner
}

#[test]
fn capture_solve_and_exclude_on_the_simulated_rig() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(fast_sim_settings(dir.path()));
    h.get_by_label("Connect devices").click();
    step_until(&mut h, "the rig to connect", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    step_until(&mut h, "live revolutions", |a| a.live.revolutions_seen > 2);
    click_tab(&mut h, LiveScan::ID);
    assert!(h.query_by_label_contains("valid returns").is_some());

    click_tab(&mut h, CapturePanel::ID);
    h.get_by_label("Start capture").click();
    step_until(&mut h, "the capture to start", |a| {
        matches!(a.rig, RigState::Capturing(_))
    });
    step_until(&mut h, "the capture to end and the solve", |a| {
        matches!(a.rig, RigState::Connected(..)) && !a.is_busy() && a.analysis.joint.is_some()
    });
    let path = h.state().doc.as_ref().unwrap().path.clone().unwrap();
    assert!(
        path.starts_with(dir.path()),
        "autosaved into the capture folder"
    );

    // The library on the same file gives the same v as the app.
    let session = railcal::files::read_session(&path).unwrap().session;
    let log: Vec<String> = h.state().status.iter().map(|s| s.text.clone()).collect();
    assert_eq!(session.stops.len(), 18, "{log:#?}");
    let opts = CalibrateOptions::default();
    let det = pipeline::find(&session, 114.0, &opts).unwrap();
    let lib = pipeline::solve(
        &session,
        &det.stop_points(),
        114.0,
        &opts,
        None,
        &mut |_| {},
    )
    .unwrap();
    let app_v = h
        .state()
        .analysis
        .joint
        .as_ref()
        .unwrap()
        .solution
        .direction;
    assert!(
        (app_v - lib.direction).norm() < 1e-12,
        "{app_v} vs {}",
        lib.direction
    );

    click_tab(&mut h, SolvePanel::ID);
    let shown = format!(
        "[{:.6}, {:.6}, {:.6}]",
        lib.direction.x, lib.direction.y, lib.direction.z
    );
    assert!(
        h.query_by_label(&shown).is_some(),
        "final v {shown} is shown"
    );
    let sigma = format!("{:.4}°", lib.direction_sigma_deg);
    assert!(
        h.query_by_label(&sigma).is_some(),
        "1σ cone {sigma} is shown"
    );
    assert!(h.query_by_label_contains("Iteration error").is_some());

    // Exclude stop 3 in the Stops panel: the app re-solves without it.
    click_tab(&mut h, StopsPanel::ID);
    let boxes: Vec<_> = h.get_all_by_role(Role::CheckBox).collect();
    assert_eq!(boxes.len(), 18, "one include box per stop");
    boxes[3].click();
    step_until(&mut h, "the re-solve", |a| {
        !a.is_busy()
            && a.analysis
                .joint
                .as_ref()
                .is_some_and(|r| !r.stops_used.contains(&3))
    });
    let resolved = h.state().analysis.joint.as_ref().unwrap();
    assert_eq!(resolved.solution.stops_used, 17);
    let mut included = vec![true; 18];
    included[3] = false;
    let pts = pipeline::included_points(&det, Some(&included));
    let lib17 = pipeline::solve(&session, &pts, 114.0, &opts, None, &mut |_| {}).unwrap();
    assert!((resolved.solution.direction - lib17.direction).norm() < 1e-12);

    // Select a stop: its scan and circle are shown.
    h.get_by_label("5").click();
    h.step();
    assert_eq!(h.state().panel::<StopsPanel>().unwrap().selected, Some(5));
    assert!(h.query_by_label_contains("stop 5:").is_some());

    // The 3D view and the files panel render with data.
    click_tab(&mut h, SceneView::ID);
    h.step();
    assert!(h.state().panel::<SceneView>().unwrap().point_count() > 1000);
    h.get_by_label("naive v = (0, 0, 1)").click();
    h.step();
    assert!(h.state().panel::<SceneView>().unwrap().naive);

    // Export the calibration and the cloud through the app's own file actions.
    let cal = dir.path().join("out.calib.json");
    h.state_mut().export_calibration_to(&cal);
    step_until(&mut h, "the calibration file", |a| !a.is_busy());
    let back = railcal::files::read_calibration(&cal).unwrap();
    assert!((back.direction[0] - lib17.direction.x).abs() < 1e-12);
    let ply = dir.path().join("out.ply");
    h.state_mut()
        .export_cloud_to(&ply, railcal::ui::document::CloudFile::Ply);
    step_until(&mut h, "the PLY file", |a| !a.is_busy());
    let bytes = std::fs::read(&ply).unwrap();
    assert!(
        railcal::files::ply::read_ply(&bytes, "out.ply")
            .unwrap()
            .len()
            > 1000
    );
    let n = railcal::files::ply::read_ply(&bytes, "out.ply")
        .unwrap()
        .len();
    // The same cloud as PCD and as a PointCloud2 in MCAP, and the URDF joint.
    use railcal::ui::document::CloudFile;
    let pcd = dir.path().join("out.pcd");
    h.state_mut().export_cloud_to(&pcd, CloudFile::Pcd);
    step_until(&mut h, "the PCD file", |a| !a.is_busy());
    let pcd_bytes = std::fs::read(&pcd).unwrap();
    let header = String::from_utf8_lossy(&pcd_bytes[..300.min(pcd_bytes.len())]).to_string();
    assert!(header.contains(&format!("POINTS {n}\n")), "{header}");
    assert!(header.contains("DATA binary"), "{header}");
    let mcap = dir.path().join("out.mcap");
    h.state_mut().export_cloud_to(&mcap, CloudFile::Mcap);
    step_until(&mut h, "the MCAP file", |a| !a.is_busy());
    let bag = railcal::files::ros::bag::read_bag(&mcap, &["/railcal/cloud"]).unwrap();
    let cloud = railcal::files::ros::msgs::PointCloud2::decode(&bag.messages[0].data).unwrap();
    assert_eq!(cloud.width as usize, n);
    assert_eq!(cloud.header.frame_id, "railcal_stop0");
    let urdf_path = dir.path().join("rail.urdf");
    h.state_mut().export_urdf_to(&urdf_path);
    step_until(&mut h, "the URDF file", |a| !a.is_busy());
    let urdf = std::fs::read_to_string(&urdf_path).unwrap();
    assert!(urdf.contains("type=\"prismatic\""), "{urdf}");
    let axis = format!("{:.9}", lib17.direction.x);
    assert!(urdf.contains(&axis[..8]), "axis v in {urdf}");
    let said = &h.state().last_status().unwrap().text;
    assert!(said.contains("static_transform_publisher"), "{said}");
    click_tab(&mut h, FilesPanel::ID);
    // The exports are in the log (the newest also in the status line).
    assert!(h.query_all_by_label_contains("written to").count() >= 5);
    assert!(h.query_by_label("Export URDF…").is_some());
    assert!(h.query_by_label("Export PCD…").is_some());
}

#[test]
fn a_bad_file_shows_its_error_and_keeps_the_open_session() {
    let dir = tempfile::tempdir().unwrap();
    let good = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/paper_like.session.json");
    let bad = dir.path().join("bad.session.json");
    std::fs::write(
        &bad,
        "{\"format\": \"railcal-session\", \"version\": 1, \"stops\": [",
    )
    .unwrap();
    let mut h = harness(fast_sim_settings(dir.path()));
    h.state_mut().open_path(&good);
    step_until(&mut h, "the solve of the good file", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
    click_tab(&mut h, FilesPanel::ID);
    h.state_mut().panel_mut::<FilesPanel>().unwrap().path_input = bad.display().to_string();
    h.step();
    h.get_by_label("Open").click();
    h.step();
    step_until(&mut h, "the bad file to be read", |a| !a.is_busy());
    let status = h.state().last_status().unwrap().text.clone();
    assert!(status.contains("bad.session.json"), "{status}");
    assert!(
        h.query_all_by_label_contains("cannot open").count() >= 1,
        "shown in the log"
    );
    // Nothing already loaded is lost.
    assert_eq!(
        h.state().doc.as_ref().unwrap().path.as_deref(),
        Some(good.as_path())
    );
    assert!(h.state().analysis.joint.is_some());
}

#[test]
fn every_panel_renders_with_and_without_a_session() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(fast_sim_settings(dir.path()));
    for id in h.state().panels.ids() {
        click_tab(&mut h, id);
        h.run_steps(2);
    }
    let good = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/cluttered.session.json");
    h.state_mut().open_path(&good);
    step_until(&mut h, "the solve", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
    h.state_mut().settings.method = railcal::ui::settings::MethodSetting::Both;
    h.state_mut().start_solve();
    step_until(&mut h, "both solves", |a| {
        !a.is_busy() && a.analysis.joint.is_some() && a.analysis.paper.is_some()
    });
    for id in h.state().panels.ids() {
        click_tab(&mut h, id);
        h.run_steps(2);
    }
    click_tab(&mut h, SolvePanel::ID);
    assert!(h.query_all_by_label("paper").count() >= 1);
    assert!(h.query_all_by_label("joint").count() >= 1);
}

#[test]
fn settings_survive_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("settings.json");
    let mut app = Workbench::new(Settings::default(), Some(path.clone()), no_waker());
    app.settings.plan_step_mm = 2.5;
    app.settings.rail_port = "/dev/ttyACM7".into();
    app.save_settings();
    assert!(app.flush_settings(Duration::from_secs(10)));
    let (back, msg) = Settings::load(&path);
    assert_eq!(msg, None);
    assert_eq!(back.plan_step_mm, 2.5);
    assert_eq!(back.rail_port, "/dev/ttyACM7");
}

#[test]
fn validate_measures_the_box_and_checks_nominal_values() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut h = harness(fast_sim_settings(dir.path()));
    click_tab(&mut h, ValidatePanel::ID);
    h.state_mut()
        .validate_calibration_file(&root.join("assets/box_validation.calib.json"));
    step_until(&mut h, "the calibration to load", |a| !a.is_busy());
    h.state_mut()
        .validate_session_file(&root.join("assets/box_validation.session.json"));
    step_until(&mut h, "the scan to load", |a| !a.is_busy());
    h.get_by_label("Measure").click();
    step_until(&mut h, "the measurement", |a| a.validation.result.is_some());
    let pairs = h.state().validation.pairs();
    let height = pairs
        .iter()
        .find_map(|p| p.distance_mm)
        .expect("a parallel pair (table and top)");
    assert!((height - 220.0).abs() < 0.1, "{height}");
    assert!(
        h.query_by_label_contains("220.0").is_some(),
        "the height is shown"
    );
    let (a, b) = pairs
        .iter()
        .find(|p| p.distance_mm.is_some())
        .map(|p| (p.a, p.b))
        .unwrap();
    use railcal::ui::validation::Nominal;
    h.state_mut().validation.nominal.insert(
        (a, b),
        Nominal {
            distance_mm: 220.0,
            angle_deg: Some(0.0),
        },
    );
    h.run_steps(2);
    assert!(h.query_by_label("PASS").is_some());
    h.state_mut().validation.nominal.insert(
        (a, b),
        Nominal {
            distance_mm: 221.0,
            angle_deg: None,
        },
    );
    h.run_steps(2);
    assert!(h.query_by_label("FAIL").is_some());
    assert!(h.query_by_label("PASS").is_none());
}

#[test]
fn the_planner_and_the_diagnostics_are_shown() {
    let dir = tempfile::tempdir().unwrap();
    let good = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/paper_like.session.json");
    let mut h = harness(fast_sim_settings(dir.path()));
    h.state_mut().open_path(&good);
    step_until(&mut h, "the solve", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
    step_until(&mut h, "the diagnostics", |a| {
        a.analysis.diagnostics.is_some()
    });
    click_tab(&mut h, SolvePanel::ID);
    for check in [
        "rail scale",
        "range bias",
        "rail straightness",
        "leave-one-stop-out",
    ] {
        assert!(h.query_by_label(check).is_some(), "{check} shown");
    }
    assert!(h.query_by_label_contains("overall: ok").is_some());
    click_tab(&mut h, CapturePanel::ID);
    h.get_by_label("Predict this plan").click();
    step_until(&mut h, "the prediction", |a| {
        planner(a).prediction.is_some()
    });
    let p = planner(h.state()).prediction.clone().unwrap().unwrap();
    assert!(
        p.direction_sigma_deg > 0.01 && p.direction_sigma_deg < 1.0,
        "{p:?}"
    );
    assert!(
        h.query_by_label_contains("predicted 1σ cone of v")
            .is_some()
    );
}

#[test]
fn the_report_button_writes_a_self_contained_report() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut h = harness(fast_sim_settings(dir.path()));
    h.state_mut().settings.method = railcal::ui::settings::MethodSetting::Both;
    h.state_mut()
        .open_path(&root.join("tests/data/paper_like.session.json"));
    step_until(&mut h, "both solves and the diagnostics", |a| {
        !a.is_busy() && a.analysis.paper.is_some() && a.analysis.diagnostics.is_some()
    });
    let out = dir.path().join("report.html");
    click_tab(&mut h, FilesPanel::ID);
    h.state_mut().panel_mut::<FilesPanel>().unwrap().path_input = out.display().to_string();
    h.step();
    h.get_by_label("Write report").click();
    h.step();
    step_until(&mut h, "the report file", |a| !a.is_busy());
    let html = std::fs::read_to_string(&out).unwrap();
    let v = h
        .state()
        .analysis
        .joint
        .as_ref()
        .unwrap()
        .solution
        .direction;
    assert!(html.contains(&format!("{:.6}", v.x)), "v is in the report");
    assert!(html.matches("<svg").count() >= 2);
    assert!(
        html.contains("rail scale"),
        "the diagnostics are in the report"
    );
    assert!(!html.contains("<script") && !html.contains("https://"));
    assert!(h.query_all_by_label_contains("report written to").count() >= 1);
}

#[test]
fn an_unfinished_capture_is_offered_for_resuming_and_completes_in_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut settings = fast_sim_settings(dir.path());
    settings.plan_end_mm = 90.0; // 10 stops
    settings.sim_speed = 2.0; // slow enough to cancel part-way
    let mut h = harness(settings);
    h.get_by_label("Connect devices").click();
    step_until(&mut h, "the rig", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    click_tab(&mut h, CapturePanel::ID);
    h.get_by_label("Start capture").click();
    step_until(&mut h, "three stops", |a| {
        a.doc.as_ref().is_some_and(|d| d.session.stops.len() >= 3)
    });
    h.get_by_label("Cancel").click();
    step_until(&mut h, "the cancelled capture", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    let path = h.state().doc.as_ref().unwrap().path.clone().unwrap();
    let partial = railcal::files::read_session(&path)
        .unwrap()
        .session
        .stops
        .len();
    assert!(partial < 10, "{partial} stops");
    assert!(h.state().settings.unfinished_capture.is_some());

    // Reopening the file offers the resume; it captures the missing stops into it.
    h.state_mut().open_path(&path);
    step_until(&mut h, "the partial file to open", |a| {
        a.resume_offer.is_some()
    });
    assert_eq!(h.state().resume_offer.as_deref(), Some(path.as_path()));
    assert!(h.query_by_label_contains("An unfinished capture").is_some());
    h.get_by_label("Resume capture").click();
    step_until(&mut h, "the resumed capture", |a| {
        matches!(a.rig, RigState::Capturing(_))
    });
    step_until(&mut h, "its end", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    let done = railcal::files::read_session(&path).unwrap().session;
    let log: Vec<String> = h.state().status.iter().map(|s| s.text.clone()).collect();
    assert_eq!(done.stops.len(), 10, "{log:#?}");
    assert!(h.state().settings.unfinished_capture.is_none());
}

#[test]
fn dragging_in_the_live_scan_sets_the_region_of_interest() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(fast_sim_settings(dir.path()));
    h.get_by_label("Connect devices").click();
    step_until(&mut h, "live revolutions", |a| a.live.revolutions_seen > 2);
    click_tab(&mut h, LiveScan::ID);
    h.get_by_label("Draw region").click();
    h.step();
    assert!(h.state().panel::<LiveScan>().unwrap().roi_mode);
    // Drag across the middle of the plot, in small steps as a hand would.
    let (a, b) = (egui::pos2(500.0, 300.0), egui::pos2(800.0, 550.0));
    h.hover_at(a);
    h.step();
    h.drag_at(a);
    h.step();
    for i in 1..=10 {
        h.hover_at(a + (b - a) * (i as f32 / 10.0));
        h.step();
    }
    h.drop_at(b);
    h.run_steps(3);
    let roi = h.state().live.roi.expect("a region was set");
    assert!(
        roi.range_max_mm > roi.range_min_mm && roi.angle_span_deg() > 0.1,
        "{roi:?}"
    );
    assert!(
        !h.state().panel::<LiveScan>().unwrap().roi_mode,
        "drawing ends with the drag"
    );
    assert!(h.query_by_label_contains("(deg:deg:mm:mm)").is_some());
    h.get_by_label("Clear region").click();
    h.step();
    assert!(h.state().live.roi.is_none());
}

#[test]
fn a_worker_that_panics_shows_its_error_and_gives_its_button_back() {
    let dir = tempfile::tempdir().unwrap();
    let good = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/paper_like.session.json");
    let mut h = harness(fast_sim_settings(dir.path()));
    // The diagnostics thread dies after the solve: the panel says so, nothing stays busy.
    h.state().jobs.panic_next("diagnostics");
    h.state_mut().open_path(&good);
    step_until(&mut h, "the solve", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
    step_until(&mut h, "the diagnostics to die", |a| !a.is_planning());
    click_tab(&mut h, SolvePanel::ID);
    // In the diagnostics section and on the status line.
    assert_eq!(
        h.query_all_by_label_contains("the diagnostics thread failed")
            .count(),
        2
    );
    assert!(h.state().analysis.diagnostics.is_none());

    // The planner thread dies: its error shows where the prediction goes, and the
    // button works again.
    click_tab(&mut h, CapturePanel::ID);
    h.state().jobs.panic_next("planner");
    h.get_by_label("Predict this plan").click();
    h.step();
    step_until(&mut h, "the planner to die", |a| !a.is_planning());
    assert!(
        h.query_by_label_contains("the planner thread failed")
            .is_some()
    );
    assert!(button_enabled(&h, "Predict this plan"));
    h.get_by_label("Predict this plan").click();
    step_until(&mut h, "the second prediction", |a| {
        matches!(planner(a).prediction, Some(Ok(_)))
    });
    assert!(
        h.query_by_label_contains("predicted 1σ cone of v")
            .is_some()
    );
}

#[test]
fn frames_keep_coming_while_a_large_session_opens() {
    let dir = tempfile::tempdir().unwrap();
    // The built-in big case: 300 stops of 2000 rays.
    let cfg = railcal::sim::scenario("big").unwrap();
    let (session, _) = railcal::sim::simulate(&cfg, 1);
    assert_eq!(session.stops.len(), 300);
    assert_eq!(session.stops[0].scans[0].range_mm.len(), 2000);
    let path = dir.path().join("big.session.json");
    railcal::files::write_session(&path, &session).unwrap();

    let mut h = harness(fast_sim_settings(dir.path()));
    h.state_mut().open_path(&path);
    let mut frames_while_loading = 0;
    while h.state().doc.is_none() {
        h.step();
        if h.state().doc.is_none() {
            frames_while_loading += 1;
            // The status line says what is going on meanwhile.
            assert!(
                h.query_by_label_contains("reading or writing a file")
                    .is_some()
            );
        }
        assert!(
            frames_while_loading < 100_000,
            "the session never arrived: {:?}",
            h.state().last_status()
        );
    }
    assert!(
        frames_while_loading > 0,
        "the UI waited for the file instead of drawing"
    );
    assert_eq!(h.state().doc.as_ref().unwrap().session.stops.len(), 300);
    step_until(&mut h, "the big session's solve", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
}

#[test]
fn a_continuous_sweep_is_solved_with_its_time_offset_and_exported_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bags/sweep.mcap");
    // The bag's sweep as a session, through the CLI's import.
    let session_path = dir.path().join("sweep.session.json");
    crate::ros_bag::import_ok(
        &path,
        &["--rail-topic", "/rail/position", "--rail-unit", "mm"],
        &session_path,
    );
    let mut h = harness(fast_sim_settings(dir.path()));
    h.state_mut().open_path(&session_path);
    step_until(&mut h, "the sweep's solve", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
    let run = h.state().analysis.joint.clone().unwrap();
    let offset = run
        .time_offset
        .expect("a sweep's solve estimates the offset");
    assert!((offset.offset_s - 0.020).abs() < 1e-5, "{offset:?}");
    click_tab(&mut h, SolvePanel::ID);
    assert!(
        h.query_by_label_contains("+20.000").is_some(),
        "the offset is shown"
    );
    let calib = dir.path().join("sweep.calib.json");
    h.state_mut().export_calibration_to(&calib);
    step_until(&mut h, "the export", |_| calib.exists());
    let c = railcal::files::read_calibration(&calib).unwrap();
    assert!((c.time_offset.unwrap().offset_s - 0.020).abs() < 1e-5);
    let p = c.provenance.unwrap();
    assert_eq!(p.session_file.as_deref(), Some("sweep.session.json"));
    assert!(p.session_sha256.is_some());
}

#[test]
fn a_sweep_captured_on_the_simulated_rig_opens_as_a_continuous_session_and_solves_its_offset() {
    let dir = tempfile::tempdir().unwrap();
    let mut settings = fast_sim_settings(dir.path());
    settings.sim_speed = 20.0;
    settings.sweep.from_mm = 0.0;
    settings.sweep.to_mm = 170.0;
    settings.sweep.passes = 2;
    let mut h = connected(settings);
    click_tab(&mut h, CapturePanel::ID);
    h.get_by_label("Sweep").click();
    h.step();
    assert_eq!(h.state().settings.capture_mode, CaptureMode::Sweep);
    assert!(
        h.query_by_label_contains("2 passes from 0 to 170 mm at 1200/600 mm/min")
            .is_some(),
        "the sweep in words"
    );
    assert!(h.state().settings.plan().unwrap().sweep.is_some());
    // The planner predicts the sweep's σ(v) and σ(τ) on a worker.
    h.get_by_label("Predict this sweep").click();
    step_until(&mut h, "the sweep's prediction", |a| {
        planner(a).sweep_prediction.is_some()
    });
    let p = planner(h.state())
        .sweep_prediction
        .clone()
        .unwrap()
        .unwrap();
    let sigma_tau = p.time_offset_sigma_s.expect("there and back determines τ");
    assert!(sigma_tau > 0.0 && sigma_tau < 0.01, "{sigma_tau} s");
    assert!(
        h.query_by_label_contains(&format!("σ(τ) {:.3} ms", 1e3 * sigma_tau))
            .is_some()
    );
    start_capturing(&mut h, "Start capture");
    assert!(
        h.state()
            .settings
            .unfinished_capture
            .as_ref()
            .unwrap()
            .sweep
            .is_some(),
        "the unfinished capture keeps its sweep"
    );
    step_until(&mut h, "a pass in the progress bar", |a| {
        !matches!(a.rig, RigState::Capturing(_)) || h_progress_shows_passes(a)
    });
    step_until(&mut h, "the sweep to end and its solve", |a| {
        matches!(a.rig, RigState::Connected(..)) && !a.is_busy() && a.analysis.joint.is_some()
    });
    let log: Vec<String> = h.state().status.iter().map(|s| s.text.clone()).collect();
    let doc = h.state().doc.as_ref().unwrap();
    assert_eq!(doc.session.motion, Motion::Continuous, "{log:#?}");
    let revolutions = doc.session.stops.len();
    assert!(revolutions > 50, "{revolutions} revolutions; {log:#?}");
    assert!(h.state().settings.unfinished_capture.is_none());
    // The file on disk is the document (the journal compacted into it).
    let path = doc.path.clone().unwrap();
    let on_disk = railcal::files::read_session(&path).unwrap().session;
    assert_eq!(on_disk.stops.len(), revolutions);
    assert_eq!(on_disk.motion, Motion::Continuous);
    let run = h.state().analysis.joint.clone().unwrap();
    let tau = run
        .time_offset
        .expect("a sweep's solve estimates the offset");
    assert!(tau.estimated, "{tau}");
    eprintln!("{revolutions} revolutions, τ = {tau}");
    // The simulated rig's reports arrive late by its true offset.
    let truth = railcal::device::sim_rig::SimRigConfig::default().time_offset_s;
    let sigma = tau.uncertainty_s.unwrap();
    assert!(
        (tau.offset_s - truth).abs() < 4.0 * sigma,
        "{tau} vs the rig's {truth} s"
    );
    click_tab(&mut h, SolvePanel::ID);
    assert!(
        h.query_by_label_contains(&tau.to_string()).is_some(),
        "τ {tau} is shown"
    );
    // The Stops panel lists the revolutions (only the visible rows are laid out).
    click_tab(&mut h, StopsPanel::ID);
    assert!(
        h.query_by_label_contains(&format!("{revolutions} revolutions"))
            .is_some()
    );
    let boxes = h.get_all_by_role(Role::CheckBox).count();
    assert!(
        boxes > 5 && boxes < 60,
        "{boxes} rows laid out of {revolutions}"
    );
}

/// Whether the capture's progress counts passes.
fn h_progress_shows_passes(a: &Workbench) -> bool {
    matches!(&a.rig, RigState::Capturing(run) if run.status.continuous && run.status.progress.is_some())
}

/// The capture's progress, while capturing.
fn progress(a: &Workbench) -> Option<railcal::device::sequencer::Progress> {
    match &a.rig {
        RigState::Capturing(run) => run.status.progress,
        _ => None,
    }
}

#[test]
fn a_sweep_pauses_at_the_end_of_a_pass_and_an_interrupted_sweep_resumes_in_the_same_file() {
    use railcal::device::sequencer::{Phase, completed_passes};
    let dir = tempfile::tempdir().unwrap();
    let mut settings = fast_sim_settings(dir.path());
    settings.sim_speed = 5.0; // a pass of 170 mm at 20 mm/s takes 1.7 s
    settings.capture_mode = CaptureMode::Sweep;
    settings.sweep.passes = 3;
    let mut h = connected(settings);
    click_tab(&mut h, CapturePanel::ID);
    h.get_by_label("Start capture").click();
    let last_mm = |a: &Workbench| {
        a.doc
            .as_ref()
            .and_then(|d| d.session.stops.last().map(|s| s.rail_mm))
            .unwrap_or(f64::NAN)
    };
    step_until(&mut h, "the first pass under way", |a| {
        progress(a).is_some_and(|p| p.current == Some(0) && p.phase == Phase::Capturing)
            && last_mm(a) > 10.0
    });
    assert!(h.query_by_label_contains("pass 1 of 3 ·").is_some());
    assert!(h.query_by_label_contains("revolutions captured").is_some());
    let pressed_at = last_mm(h.state());
    assert!(pressed_at < 150.0, "{pressed_at} mm: the pass is under way");
    h.get_by_label("Pause").click();
    step_until(&mut h, "the pause", |a| {
        progress(a).is_some_and(|p| p.phase == Phase::Paused)
    });
    // It paused at the end of the first pass, not where the button was pressed.
    step_until(&mut h, "the revolutions of the pass", |a| {
        last_mm(a) > 165.0
    });
    let paused_at = h.state().doc.as_ref().unwrap().session.stops.len();
    std::thread::sleep(Duration::from_millis(300));
    h.step();
    assert_eq!(
        h.state().doc.as_ref().unwrap().session.stops.len(),
        paused_at,
        "nothing is recorded while paused"
    );
    h.get_by_label("Resume").click();
    step_until(&mut h, "the second pass", |a| {
        progress(a).is_some_and(|p| p.current == Some(1) && p.phase == Phase::Capturing)
    });
    h.get_by_label("Cancel").click();
    step_until(&mut h, "the cancelled sweep to be read back", |a| {
        matches!(a.rig, RigState::Connected(..)) && !a.is_busy() && a.resume_offer.is_some()
    });
    let path = h.state().doc.as_ref().unwrap().path.clone().unwrap();
    let partial = railcal::files::read_session(&path).unwrap().session;
    let plan = h.state().settings.sweep.plan().unwrap();
    assert_eq!(
        completed_passes(partial.rail_track.as_ref().unwrap(), &plan),
        1
    );
    assert!(h.query_by_label_contains("An unfinished sweep").is_some());

    // Resume: the passes not yet done, into the same file.
    start_capturing(&mut h, "Resume capture");
    step_until(&mut h, "its end, read back", |a| {
        matches!(a.rig, RigState::Connected(..))
            && !a.is_busy()
            && a.doc
                .as_ref()
                .is_some_and(|d| d.session.rail_track.is_some())
            && a.settings.unfinished_capture.is_none()
    });
    let log: Vec<String> = h.state().status.iter().map(|s| s.text.clone()).collect();
    assert!(
        log.iter().any(|l| l.contains("continuing: 1 of 3 passes")),
        "{log:#?}"
    );
    let done = railcal::files::read_session(&path).unwrap().session;
    assert_eq!(
        completed_passes(done.rail_track.as_ref().unwrap(), &plan),
        3,
        "{log:#?}"
    );
    assert!(done.stops.len() > partial.stops.len());
    assert_eq!(
        h.state().doc.as_ref().unwrap().session.stops.len(),
        done.stops.len()
    );
}

/// The box swept continuously (the paper's box scene through the continuous simulator, a
/// true offset of 20 ms) and a calibration with the true v and that offset, written to `dir`.
fn swept_box_files(dir: &Path, offset_s: f64) -> (std::path::PathBuf, std::path::PathBuf) {
    use railcal::sim::BoxOnTable;
    use railcal::sim::continuous::{
        ContinuousConfig, Sweep, continuous_scenario, try_simulate_continuous,
    };
    let b = BoxOnTable::paper();
    let sweep = continuous_scenario("continuous").unwrap().sweep;
    let cfg = ContinuousConfig {
        base: b.config(),
        sweep: Sweep {
            start_mm: 0.0,
            end_mm: 499.0,
            ..sweep
        },
    };
    let session = try_simulate_continuous(&cfg, 21).unwrap().0;
    let scan = dir.join("box-sweep.session.json");
    railcal::files::write_session(&scan, &session).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut cal =
        railcal::files::read_calibration(&root.join("assets/box_validation.calib.json")).unwrap();
    cal.direction = b.config().unit_direction().unwrap();
    cal.time_offset = Some(railcal::model::TimeOffset {
        offset_s,
        uncertainty_s: Some(0.001),
        estimated: true,
    });
    let calib = dir.join(format!("box-sweep-{offset_s}.calib.json"));
    railcal::files::write_calibration(&calib, &cal).unwrap();
    (scan, calib)
}

/// Validate measures a swept box with each return on the track at t + τ: with the right
/// offset its side faces are thin; with the offset held at 0 the passes shear them apart.
#[test]
fn validate_places_a_swept_box_with_the_calibrations_offset() {
    let dir = tempfile::tempdir().unwrap();
    let mut thickest_side = Vec::new();
    for offset_s in [0.020, 0.0] {
        let (scan, calib) = swept_box_files(dir.path(), offset_s);
        let mut h = harness(fast_sim_settings(dir.path()));
        click_tab(&mut h, ValidatePanel::ID);
        h.state_mut().validate_calibration_file(&calib);
        step_until(&mut h, "the calibration to load", |a| !a.is_busy());
        h.state_mut().validate_session_file(&scan);
        step_until(&mut h, "the scan to load", |a| !a.is_busy());
        h.get_by_label("Measure").click();
        step_until(&mut h, "the measurement", |a| a.validation.result.is_some());
        let (m, _) = h.state().validation.result.clone().unwrap();
        // The table and the box top (other parallel pairs: the walls).
        let height = h
            .state()
            .validation
            .pairs()
            .iter()
            .filter_map(|p| p.distance_mm)
            .min_by(|a, b| (a - 220.0).abs().total_cmp(&(b - 220.0).abs()))
            .expect("a parallel pair (table and top)");
        assert!(
            (height - 220.0).abs() < 0.1,
            "offset {offset_s}: height {height}"
        );
        // Faces not parallel to v (the box's sides) are seen once per pass.
        let side = m
            .planes
            .iter()
            .filter(|p| p.normal.dot(&m.direction).abs() > 0.3)
            .map(|p| p.rms_mm)
            .fold(0.0, f64::max);
        thickest_side.push(side);
    }
    eprintln!(
        "swept box, thickest side face RMS: τ = 20 ms {:.3} mm, τ = 0 {:.3} mm",
        thickest_side[0], thickest_side[1]
    );
    // Held at 0, each side is two copies 2ẋτ·cos 45° = 0.57 mm apart: its variance grows by
    // about (0.57/2)² = 0.08 mm² over the 0.8 mm noise.
    let added = thickest_side[1].powi(2) - thickest_side[0].powi(2);
    assert!(added > 0.03, "{thickest_side:?}: {added} mm² added");
}

#[test]
fn the_rplidar_scan_mode_setting_reaches_the_rig_choice() {
    use railcal::device::lidar::rplidar::driver::ModeChoice;
    use railcal::device::rig::LidarChoice;
    use railcal::ui::settings::LidarKind;
    let mode_of = |mode: &str| {
        let s = Settings {
            lidar: LidarKind::Rplidar,
            lidar_port: "/dev/ttyUSB0".into(),
            rplidar_mode: mode.into(),
            ..Settings::default()
        };
        match railcal::ui::rig_state::rig_choice(&s).unwrap().lidar {
            LidarChoice::Serial { scan_mode, .. } => scan_mode,
            LidarChoice::Sim => panic!("a serial lidar"),
        }
    };
    assert_eq!(mode_of(""), ModeChoice::Best);
    assert_eq!(mode_of(" Boost "), ModeChoice::Named("Boost".into()));
    // The field is offered for the RPLIDAR only.
    let dir = tempfile::tempdir().unwrap();
    let mut settings = fast_sim_settings(dir.path());
    settings.lidar = LidarKind::Rplidar;
    let mut h = harness(settings);
    h.run_steps(2);
    click_tab(&mut h, railcal::ui::connect::ConnectPanel::ID);
    assert!(h.query_by_label("scan mode").is_some());
    h.state_mut().settings.lidar = LidarKind::Ldrobot;
    h.run_steps(2);
    assert!(h.query_by_label("scan mode").is_none());
}
