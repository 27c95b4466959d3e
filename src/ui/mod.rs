//! The egui workbench: panels and app state, talking to worker threads over channels.
