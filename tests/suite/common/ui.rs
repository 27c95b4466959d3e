//! The workbench driven headless (egui_kittest), for the UI test modules.

use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;

use railcal::device::source::no_waker;
use railcal::ui::Workbench;
use railcal::ui::panel::PanelId;
use railcal::ui::settings::Settings;

/// The workbench, headless; its first frame installs its fonts (egui's own and the bundled
/// CJK subset, never the machine's).
pub fn harness(settings: Settings) -> Harness<'static, Workbench> {
    let app = Workbench::new(settings, None, no_waker());
    Harness::builder()
        .with_size([1400.0, 900.0])
        .build_ui_state(|ui, app: &mut Workbench| app.show(ui), app)
}

/// Steps frames until `done` holds (workers run on their own threads meanwhile).
pub fn step_until(h: &mut Harness<'_, Workbench>, what: &str, done: impl Fn(&Workbench) -> bool) {
    let start = Instant::now();
    while !done(h.state()) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "timed out waiting for {what}; status: {:?}",
            h.state().status.iter().map(|s| &s.text).collect::<Vec<_>>()
        );
        h.step();
        std::thread::sleep(Duration::from_millis(5));
    }
    h.step();
}

/// Whether the button labelled `label` can be clicked.
pub fn button_enabled(h: &Harness<'_, Workbench>, label: &str) -> bool {
    use egui_kittest::kittest::NodeT;
    !h.get_by_label(label).accesskit_node().is_disabled()
}

/// Clicks the tab of panel `id` and checks it is shown.
pub fn click_tab(h: &mut Harness<'_, Workbench>, id: PanelId) {
    let title = h.state().panels.title(id).expect("a registered panel");
    h.get_by_label(title).click();
    h.step();
    assert_eq!(h.state().panels.shown(), Some(id));
}
