//! The Chinese workbench, headless (egui_kittest): every panel, before and after a
//! capture and a solve, with the fonts of a bare machine (egui's own and the bundled CJK
//! subset): every character shown has a glyph, and no English word is left over.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::path::Path;

use egui_kittest::Harness;
use egui_kittest::kittest::{NodeT, Queryable};

use railcal::i18n::{Language, tr, with_language};
use railcal::ui::Workbench;
use railcal::ui::capture::CapturePanel;
use railcal::ui::connect::ConnectPanel;
use railcal::ui::rig_state::RigState;
use railcal::ui::settings::{MethodSetting, Settings};

use crate::common::ui::{harness, step_until};

/// Words that stay as they are in every language: units, product and format names,
/// symbols' names, key names.
const KEPT_WORDS: &[&str] = &[
    "mm",
    "min",
    "rev",
    "ms",
    "deg",
    "PLY",
    "PCD",
    "JSON",
    "HTML",
    "CSV",
    "MCAP",
    "URDF",
    "GRBL",
    "LDROBOT",
    "LD06",
    "LD19",
    "STL",
    "RPLIDAR",
    "YDLIDAR",
    "Slamtec",
    "irobotix",
    "Delta",
    "mini",
    "RMS",
    "Huber",
    "Cauchy",
    "railcal",
    "Ctrl",
    "Enter",
    "Shift",
    "Language",
    "English",
    "ROI",
    "PointCloud2",
    "TF",
    "ROS",
    "USB",
    "tty",
    "ttyUSB0",
    "dev",
    "Levenberg",
    "Marquardt",
    "Cram",
    "Rao",
    "Fisher",
    "eq",
    "Fig",
    "x",
    "y",
    "z",
    "E",
    "v",
    "n",
    "p",
    "d",
];

/// The texts of every widget in the accessibility tree.
fn texts(h: &Harness<'_, Workbench>) -> Vec<String> {
    h.root()
        .children_recursive()
        .flat_map(|n| {
            let node = n.accesskit_node();
            [node.label(), node.value()]
        })
        .flatten()
        .filter(|t| !t.trim().is_empty())
        .collect()
}

/// English words in `text` that are not [`KEPT_WORDS`], paths and file names removed.
fn english_words(text: &str) -> Vec<String> {
    text.split_whitespace()
        .filter(|w| !w.contains('/') && !w.contains('\\') && !w.contains(".json"))
        .flat_map(|w| {
            w.split(|c: char| !c.is_ascii_alphanumeric())
                .filter(|s| s.chars().filter(char::is_ascii_alphabetic).count() >= 2)
                .filter(|s| {
                    !s.chars()
                        .all(|c| c.is_ascii_hexdigit() || c.is_ascii_digit())
                })
                .map(str::to_string)
                .collect::<Vec<_>>()
        })
        .filter(|w| !KEPT_WORDS.contains(&w.as_str()))
        .collect()
}

/// Looks at every tab: the characters without a glyph and the English words seen.
fn look_at_every_tab(
    h: &mut Harness<'_, Workbench>,
    missing: &mut BTreeSet<char>,
    english: &mut BTreeSet<(String, String)>,
) {
    for id in h.state().panels.ids() {
        h.state_mut().show_panel(id);
        h.run_steps(2);
        let seen = texts(h);
        let ctx = h.ctx.clone();
        ctx.fonts_mut(|f| {
            for t in &seen {
                for c in t.chars() {
                    if !c.is_control() && !f.has_glyph(&egui::FontId::proportional(14.0), c) {
                        missing.insert(c);
                    }
                }
            }
        });
        for t in seen {
            for w in english_words(&t) {
                english.insert((w, t.clone()));
            }
        }
    }
}

#[test]
fn every_panel_in_chinese_has_every_glyph_and_no_english_left() {
    let dir = tempfile::tempdir().unwrap();
    let settings = Settings {
        language: Some(Language::ZhHans),
        sim_speed: 50.0,
        plan_step_mm: 10.0,
        capture_dir: dir.path().to_path_buf(),
        ..Settings::default()
    };
    let mut h = harness(settings);
    h.run_steps(2);
    let (mut missing, mut english) = (BTreeSet::new(), BTreeSet::new());
    look_at_every_tab(&mut h, &mut missing, &mut english);

    // Capture on the simulated rig, driven by the Chinese buttons.
    h.state_mut().show_panel(ConnectPanel::ID);
    h.run_steps(1);
    h.get_by_label(with_language(Language::ZhHans, || tr!("Connect devices")))
        .click();
    step_until(&mut h, "the rig", |a| {
        matches!(a.rig, RigState::Connected(..))
    });
    step_until(&mut h, "live revolutions", |a| a.live.revolutions_seen > 2);
    look_at_every_tab(&mut h, &mut missing, &mut english);
    h.state_mut().show_panel(CapturePanel::ID);
    h.run_steps(1);
    h.get_by_label(with_language(Language::ZhHans, || tr!("Start capture")))
        .click();
    step_until(&mut h, "the capture", |a| {
        matches!(a.rig, RigState::Capturing(_))
    });
    look_at_every_tab(&mut h, &mut missing, &mut english);
    step_until(&mut h, "the capture's end and its solve", |a| {
        matches!(a.rig, RigState::Connected(..)) && !a.is_busy() && a.analysis.joint.is_some()
    });
    look_at_every_tab(&mut h, &mut missing, &mut english);

    // A cluttered sample solved both ways, and its diagnostics.
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/cluttered.session.json");
    h.state_mut().open_path(&sample);
    step_until(&mut h, "the sample's solve", |a| {
        !a.is_busy() && a.analysis.joint.is_some()
    });
    h.state_mut().settings.method = MethodSetting::Both;
    h.state_mut().start_solve();
    step_until(&mut h, "both solves", |a| {
        !a.is_busy() && a.analysis.joint.is_some() && a.analysis.paper.is_some()
    });
    look_at_every_tab(&mut h, &mut missing, &mut english);

    assert!(missing.is_empty(), "no glyph for {missing:?}");
    let english: Vec<String> = english
        .iter()
        .map(|(w, t)| format!("{w:?} in {t:?}"))
        .collect();
    assert!(
        english.is_empty(),
        "English left in the Chinese workbench:\n{}",
        english.join("\n")
    );
}

#[test]
fn the_language_menu_switches_the_interface_and_keeps_the_choice() {
    let dir = tempfile::tempdir().unwrap();
    let settings = Settings {
        capture_dir: dir.path().to_path_buf(),
        ..Settings::default()
    };
    let mut h = harness(settings);
    h.run_steps(2);
    assert!(h.query_by_label("Connect devices").is_some());
    choose_language(&mut h, "简体中文");
    assert_eq!(h.state().settings.language, Some(Language::ZhHans));
    assert!(h.query_by_label("Connect devices").is_none());
    let chinese = with_language(Language::ZhHans, || tr!("Connect devices"));
    assert!(h.query_by_label(chinese).is_some());
    // And back.
    choose_language(&mut h, "English");
    assert!(h.query_by_label("Connect devices").is_some());
}

/// Picks `name` in the language menu.
fn choose_language(h: &mut Harness<'_, Workbench>, name: &str) {
    h.get_by_label("语言 Language").click();
    h.run();
    h.get_by_label(name).click();
    h.run_steps(2);
}
