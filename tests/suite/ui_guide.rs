//! The guided calibration driven as a technician would, headless (egui_kittest): on the
//! simulated rig from the first screen through the checklist, the capture and the review
//! to the calibration file; and a manual rail's prompt, with a Delta-2 emulator on a
//! pseudo-terminal as the lidar.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::sync::Arc;

use egui_kittest::kittest::Queryable;

use railcal::device::rail_driver::RailCommand;
use railcal::ui::Workbench;
use railcal::ui::capture::CapturePanel;
use railcal::ui::checklist::{Equator, ItemKind, ItemState};
use railcal::ui::guide::GuidePanel;
use railcal::ui::panel::Action;
use railcal::ui::rig_state::RigState;
use railcal::ui::settings::{LidarKind, RailKind, Settings};

use crate::common::pty;
use crate::common::ui::{button_enabled, harness, step_until};

fn guide(a: &Workbench) -> &GuidePanel {
    a.panel::<GuidePanel>().unwrap()
}

/// The state of the checklist's item `kind` as last drawn.
fn state(a: &Workbench, kind: ItemKind) -> Option<ItemState> {
    guide(a)
        .items
        .iter()
        .find(|i| i.kind == kind)
        .map(|i| i.state)
}

fn done(a: &Workbench, kind: ItemKind) -> bool {
    state(a, kind) == Some(ItemState::Done)
}

#[test]
fn the_guided_calibration_runs_from_connect_to_the_calibration_file_on_the_simulated_rig() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = harness(Settings {
        sim_speed: 50.0,
        plan_start_mm: 0.0,
        plan_end_mm: 170.0,
        plan_step_mm: 10.0,
        capture_dir: dir.path().to_path_buf(),
        ..Settings::default()
    });
    h.run_steps(2);

    // The first screen is the Guide, and before connecting it says so.
    assert_eq!(h.state().panels.ids()[0], GuidePanel::ID);
    assert_eq!(h.state().panels.shown(), Some(GuidePanel::ID));
    assert_eq!(state(h.state(), ItemKind::Lidar), Some(ItemState::Problem));
    assert_eq!(state(h.state(), ItemKind::Rail), Some(ItemState::Problem));
    assert!(
        !button_enabled(&h, "Start capture"),
        "not before connecting"
    );

    h.get_by_label("Connect devices").click();
    step_until(&mut h, "the rig to connect", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    step_until(&mut h, "the lidar, the rail and the ball", |a| {
        done(a, ItemKind::Lidar) && done(a, ItemKind::Rail) && done(a, ItemKind::Ball)
    });
    assert!(h.query_by_label_contains("rev/s").is_some());

    // The equator: from one rail position the side is not known; moving the rail (the
    // button the item offers) settles it.
    let mut moves = 0;
    while !done(h.state(), ItemKind::Equator) {
        assert!(moves < 6, "the equator is not settled after {moves} moves");
        assert_eq!(
            state(h.state(), ItemKind::Equator),
            Some(ItemState::Waiting)
        );
        let before = guide(h.state()).track.slices().len();
        let button = h.get_by_label_contains("Move the rail to");
        button.click();
        moves += 1;
        step_until(&mut h, "a slice from the new rail position", |a| {
            guide(a).track.slices().len() > before
        });
    }
    assert!(moves >= 1, "one rail position cannot tell the side");
    // The item is done, too, when the side is still open but both candidates are inside
    // the plan (which one then does not matter): from two positions, if the second was
    // near the equator. A third position settles it, which the prediction below takes.
    let mut extra = [40.0, 130.0, 85.0].into_iter();
    while !matches!(guide(h.state()).track.equator(114.0), Equator::Found { .. }) {
        let used: Vec<f64> = guide(h.state())
            .track
            .slices()
            .iter()
            .map(|s| s.rail_mm)
            .collect();
        let target = extra
            .find(|t| used.iter().all(|u| (u - t).abs() > 5.0))
            .expect("settled within three more rail positions");
        h.state_mut()
            .apply(Action::Rail(RailCommand::MoveTo(target)));
        step_until(&mut h, "a slice from another rail position", |a| {
            guide(a).track.slices().len() > used.len()
        });
    }
    let Equator::Found {
        rail_mm, positions, ..
    } = guide(h.state()).track.equator(114.0)
    else {
        panic!("the equator item is done without a settled equator");
    };
    assert!(positions >= 3, "{positions}");
    // The simulated rig's ball has its equator inside the plan's span.
    assert!((0.0..170.0).contains(&rail_mm), "{rail_mm}");

    step_until(&mut h, "the prediction", |a| done(a, ItemKind::Prediction));
    let p = guide(h.state()).prediction.clone().unwrap();
    let (prediction, for_equator) = p.result.unwrap();
    assert!(prediction.direction_sigma_deg > 0.0 && prediction.stops_seeing_ball >= 3);
    assert_eq!(
        p.candidates_mm,
        vec![for_equator],
        "one candidate once settled"
    );
    assert!(h.query_by_label_contains("predicted").is_some());

    // The live ball goes into the planner of the Capture panel.
    h.get_by_label("Use these in the planner").click();
    h.step();
    let planner = &h.state().panel::<CapturePanel>().unwrap().planner;
    assert!((planner.distance_mm - p.distance_mm).abs() < 50.0);
    assert!(
        (planner.equator_mm - rail_mm).abs() < 20.0,
        "{}",
        planner.equator_mm
    );
    assert!(planner.distance_mm > 100.0);

    // Capture from the guide, then the review of what it wrote.
    assert!(button_enabled(&h, "Start capture"), "the checklist is done");
    h.get_by_label("Start capture").click();
    step_until(&mut h, "the capture to start", |a| {
        matches!(a.rig, RigState::Capturing(_))
    });
    assert!(
        h.query_all_by_label_contains("of 18").count() >= 1,
        "the progress"
    );
    step_until(&mut h, "the capture, its solve and its diagnostics", |a| {
        matches!(a.rig, RigState::Connected(..))
            && !a.is_busy()
            && a.analysis.joint.is_some()
            && a.analysis.diagnostics.is_some()
    });
    h.run_steps(2);
    assert!(h.query_by_label_contains("Overall:").is_some());
    assert!(h.query_by_label("Diagnostics").is_some());
    assert!(h.query_by_label("Export calibration…").is_some());

    let session = h.state().doc.as_ref().unwrap().path.clone().unwrap();
    let out = railcal::ui::guide::calibration_beside(&session);
    assert!(!out.exists());
    h.get_by_label("Write the calibration beside the session")
        .click();
    step_until(&mut h, "the calibration file", |a| {
        out.exists() && !a.is_busy()
    });
    let cal = railcal::files::read_calibration(&out).unwrap();
    let v = h.state().analysis.best().unwrap().solution.direction;
    let written = nalgebra::Vector3::from(cal.direction);
    assert!((written - v).norm() < 1e-9, "{written} vs {v}");
}

#[test]
fn a_manual_rail_asks_for_each_stop_in_the_guide_and_confirming_moves_on() {
    let dir = tempfile::tempdir().unwrap();
    let scene = Arc::new(pty::scene_revolutions(2));
    let lidar = pty::streaming(
        "emu-delta-guide",
        move |i| pty::delta_revolution(&scene[i % scene.len()]),
        None,
    );
    let mut h = harness(Settings {
        lidar: LidarKind::Delta2,
        lidar_port: lidar.path.clone(),
        rail: RailKind::Manual,
        rail_min_mm: 0.0,
        rail_max_mm: 100.0,
        plan_start_mm: 0.0,
        plan_end_mm: 10.0,
        plan_step_mm: 5.0,
        plan_revolutions: 1,
        capture_dir: dir.path().to_path_buf(),
        ..Settings::default()
    });
    h.run_steps(2);
    h.get_by_label("Connect devices").click();
    step_until(&mut h, "the rig to connect", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    step_until(&mut h, "the lidar checked", |a| done(a, ItemKind::Lidar));
    // A manual rail's position is not known before the first stop: the list cannot be
    // done, and the technician starts anyway.
    assert!(!button_enabled(&h, "Start capture"));
    h.get_by_label("start anyway").click();
    // The click lands in one frame; the button, drawn before the box, follows in the next.
    h.run_steps(2);
    assert!(button_enabled(&h, "Start capture"));
    h.get_by_label("Start capture").click();
    step_until(&mut h, "the capture to start", |a| {
        matches!(a.rig, RigState::Capturing(_))
    });

    for (k, target) in [0.0, 5.0, 10.0].into_iter().enumerate() {
        step_until(&mut h, "the operator prompt", |a| prompt(a) == Some(target));
        let text = format!("Move the carriage to {target:.2} mm, then confirm.");
        assert!(h.query_by_label(&text).is_some(), "{text}");
        h.get_by_label("Confirm position").click();
        step_until(&mut h, "the stop captured", |a| {
            stops_in_file(a) > k || !matches!(a.rig, RigState::Capturing(_))
        });
    }
    step_until(&mut h, "the capture to end", |a| {
        matches!(a.rig, RigState::Connected(..)) && a.doc.is_some()
    });
    let path = h.state().doc.as_ref().unwrap().path.clone().unwrap();
    let session = railcal::files::read_session(Path::new(&path))
        .unwrap()
        .session;
    let rail: Vec<f64> = session.stops.iter().map(|s| s.rail_mm).collect();
    assert_eq!(rail, vec![0.0, 5.0, 10.0]);
}

/// The position a manual rail's prompt asks for, while capturing.
fn prompt(a: &Workbench) -> Option<f64> {
    match &a.rig {
        RigState::Capturing(run) => run.status.prompt_mm,
        _ => None,
    }
}

/// Stops in the capture's file, as the sequencer last said.
fn stops_in_file(a: &Workbench) -> usize {
    match &a.rig {
        RigState::Capturing(run) => run.status.stops_in_file,
        _ => 0,
    }
}
