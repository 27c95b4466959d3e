//! The egui workbench: panels and app state, talking to worker threads over channels.

pub mod colormap;
pub mod view3d;
