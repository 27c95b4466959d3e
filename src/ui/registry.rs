//! The workbench's panels, in tab order: [`all`] is the one place a panel is registered
//! (a new panel is its own module and one line there). [`Panels`] holds them, knows which
//! one is shown, and finds one by its id or its type.

use std::any::Any;

use egui::Ui;

use super::capture::CapturePanel;
use super::connect::ConnectPanel;
use super::files_panel::FilesPanel;
use super::guide::GuidePanel;
use super::live::LiveScan;
use super::panel::{Action, Event, Panel, PanelCtx, PanelId};
use super::scene::SceneView;
use super::solve::SolvePanel;
use super::stops::StopsPanel;
use super::validate::ValidatePanel;

/// Every panel, in tab order; the first is shown at start.
#[must_use]
pub fn all() -> Vec<Box<dyn Panel>> {
    vec![
        Box::new(GuidePanel::default()),
        Box::new(ConnectPanel::default()),
        Box::new(LiveScan::default()),
        Box::new(CapturePanel::default()),
        Box::new(StopsPanel::default()),
        Box::new(SolvePanel),
        Box::new(SceneView::new()),
        Box::new(ValidatePanel::default()),
        Box::new(FilesPanel::default()),
    ]
}

/// The panels and the one shown.
pub struct Panels {
    list: Vec<Box<dyn Panel>>,
    shown: usize,
}

impl Default for Panels {
    fn default() -> Self {
        Self::new(all())
    }
}

impl Panels {
    /// These panels, the first shown.
    #[must_use]
    pub fn new(list: Vec<Box<dyn Panel>>) -> Self {
        Self { list, shown: 0 }
    }

    /// Their ids, in tab order.
    #[must_use]
    pub fn ids(&self) -> Vec<PanelId> {
        self.list.iter().map(|p| p.id()).collect()
    }

    /// The id of the panel shown.
    #[must_use]
    pub fn shown(&self) -> Option<PanelId> {
        self.list.get(self.shown).map(|p| p.id())
    }

    /// Shows the panel `id`; `false` (and nothing changes) when there is none.
    pub fn show(&mut self, id: PanelId) -> bool {
        match self.list.iter().position(|p| p.id() == id) {
            Some(i) => {
                self.shown = i;
                true
            }
            None => false,
        }
    }

    /// The title of the panel `id`, in the interface's language.
    #[must_use]
    pub fn title(&self, id: PanelId) -> Option<&'static str> {
        self.list.iter().find(|p| p.id() == id).map(|p| p.title())
    }

    /// The panel of type `T`.
    #[must_use]
    pub fn get<T: Panel>(&self) -> Option<&T> {
        self.list
            .iter()
            .find_map(|p| (p.as_ref() as &dyn Any).downcast_ref::<T>())
    }

    /// The panel of type `T`, to change.
    pub fn get_mut<T: Panel>(&mut self) -> Option<&mut T> {
        self.list
            .iter_mut()
            .find_map(|p| (p.as_mut() as &mut dyn Any).downcast_mut::<T>())
    }

    /// The tab bar: one selectable title per panel.
    pub fn tabs_ui(&mut self, ui: &mut Ui) {
        let mut shown = self.shown;
        for (i, p) in self.list.iter().enumerate() {
            ui.selectable_value(&mut shown, i, p.title());
        }
        self.shown = shown;
    }

    /// Lets every panel take in what its jobs sent.
    pub fn poll(&mut self, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        for p in &mut self.list {
            p.poll(ctx, actions);
        }
    }

    /// Draws the panel shown.
    pub fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        if let Some(p) = self.list.get_mut(self.shown) {
            p.ui(ui, ctx, actions);
        }
    }

    /// Tells every panel what happened.
    pub fn tell(&mut self, event: Event) {
        for p in &mut self.list {
            p.on_event(event);
        }
    }

    /// Whether any panel's own background work runs.
    #[must_use]
    pub fn busy(&self) -> bool {
        self.list.iter().any(|p| p.busy())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn every_panel_has_its_own_id_and_is_shown_found_and_told_by_it() {
        let mut panels = Panels::default();
        let ids = panels.ids();
        assert_eq!(ids.len(), all().len());
        let unique: HashSet<PanelId> = ids.iter().copied().collect();
        assert_eq!(unique.len(), ids.len(), "{ids:?}");
        assert_eq!(panels.shown(), Some(GuidePanel::ID), "the first is shown");
        for &id in &ids {
            assert!(panels.show(id));
            assert_eq!(panels.shown(), Some(id));
            assert!(panels.title(id).is_some_and(|t| !t.is_empty()), "{id:?}");
        }
        assert!(!panels.show(PanelId("no such panel")));
        assert_eq!(
            panels.shown(),
            ids.last().copied(),
            "an unknown id changes nothing"
        );
        assert!(panels.get::<SolvePanel>().is_some());
        if let Some(stops) = panels.get_mut::<StopsPanel>() {
            stops.selected = Some(3);
        }
        panels.tell(Event::DocumentReplaced);
        assert_eq!(panels.get::<StopsPanel>().and_then(|s| s.selected), None);
    }
}
