//! The Connect panel: lidar and rail choice, ports (refreshable, with a guess of what is
//! behind each), connect/disconnect, and the live health of both devices.

use crate::i18n::tr;
use egui::Ui;

use super::jobs::{JobSlot, Reporter};
use super::panel::{Action, Panel, PanelCtx, PanelId, RigPhase};
use super::settings::{LidarKind, RailKind, Settings};
use super::widgets;
use crate::device::ports::{PortListing, list_ports};

/// The serial ports seen at the last refresh.
#[derive(Debug, Clone, Default)]
pub struct PortList {
    /// The ports.
    pub ports: Vec<PortListing>,
    /// Why listing failed, if it did.
    pub error: Option<String>,
    /// Whether the list has been read at least once.
    pub read: bool,
}

impl PortList {
    /// Takes in a listing (from [`list_ports`]).
    fn take(&mut self, listing: Result<Vec<PortListing>, String>) {
        match listing {
            Ok(p) => {
                self.ports = p;
                self.error = None;
            }
            Err(e) => self.error = Some(e),
        }
        self.read = true;
    }
}

/// The Connect panel: the device settings, the ports it lists, connect / disconnect.
#[derive(Debug, Default)]
pub struct ConnectPanel {
    /// The serial ports listed.
    pub ports: PortList,
    /// Listing the ports (it reads /sys: never on the UI thread).
    ports_job: JobSlot<Result<Vec<PortListing>, String>>,
}

impl ConnectPanel {
    /// Lists the ports again on a worker thread.
    fn refresh(&mut self, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        if self.ports_job.is_running() {
            return;
        }
        if let Err(e) = self
            .ports_job
            .start(ctx.jobs, "list-ports", |_: &Reporter<()>, _| list_ports())
        {
            actions.push(Action::Say(super::status::Level::Error, e));
        }
    }
}

impl ConnectPanel {
    /// The panel's id.
    pub const ID: PanelId = PanelId("connect");
}

impl Panel for ConnectPanel {
    fn id(&self) -> PanelId {
        Self::ID
    }

    fn title(&self) -> &'static str {
        tr!("Connect")
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
        match self.ports_job.poll() {
            Some(listing) => self.ports.take(listing.and_then(|l| l)),
            None if !self.ports.read => self.refresh(ctx, actions),
            None => {}
        }
        let editable = ctx.rig.phase == RigPhase::Disconnected;
        let mut s = ctx.settings.clone();
        ui.heading(tr!("Lidar"));
        ui.add_enabled_ui(editable, |ui| lidar_settings(ui, &mut s, &self.ports.ports));
        ui.add_space(8.0);
        ui.heading(tr!("Rail"));
        ui.add_enabled_ui(editable, |ui| rail_settings(ui, &mut s, &self.ports.ports));
        if s != *ctx.settings {
            actions.push(Action::SetSettings(Box::new(s)));
        }
        ui.add_space(8.0);
        ui.horizontal(|ui| {
            connection_ui(ui, ctx, actions);
            if ui
                .add_enabled(
                    !self.ports_job.is_running(),
                    egui::Button::new(tr!("Refresh ports")),
                )
                .on_hover_text(tr!(
                    "List the serial ports again (after plugging a device in)."
                ))
                .clicked()
            {
                self.refresh(ctx, actions);
            }
        });
        ui.add_space(8.0);
        ui.heading(tr!("Health"));
        health(ui, ctx);
        ui.add_space(8.0);
        ui.collapsing(tr!("Serial ports"), |ui| {
            if let Some(e) = &self.ports.error {
                ui.colored_label(ui.visuals().error_fg_color, e);
            }
            if self.ports.ports.is_empty() {
                ui.label(tr!("no serial ports found"));
            }
            for p in &self.ports.ports {
                ui.label(crate::device::ports::format_listing(p));
            }
        });
    }
}

/// Connect, or the connection under way, or Disconnect: by where the devices are. Shared by
/// the Connect panel and the Guide.
pub fn connection_ui(ui: &mut Ui, ctx: &PanelCtx<'_>, actions: &mut Vec<Action>) {
    match ctx.rig.phase {
        RigPhase::Disconnected => {
            if ui
                .button(tr!("Connect devices"))
                .on_hover_text(tr!(
                    "Open the ports and start reading the lidar and the rail."
                ))
                .clicked()
            {
                actions.push(Action::Connect);
            }
        }
        RigPhase::Connecting => {
            ui.spinner();
            ui.label(tr!("connecting…"));
        }
        RigPhase::Connected | RigPhase::Capturing => {
            if ui
                .button(tr!("Disconnect"))
                .on_hover_text(tr!("Stop reading the devices (a running capture is cancelled; its stops are on disk)."))
                .clicked()
            {
                actions.push(Action::Disconnect);
            }
        }
    }
}

fn port_picker(ui: &mut Ui, id: &str, port: &mut String, ports: &[PortListing]) {
    widgets::text(
        ui,
        tr!("port"),
        port,
        160.0,
        tr!("The serial port, e.g. /dev/ttyUSB0."),
    );
    egui::ComboBox::from_id_salt(id)
        .selected_text(tr!("pick…"))
        .show_ui(ui, |ui| {
            for p in ports {
                // The stable /dev/serial/by-id name survives replugging: that one is kept.
                let (value, text) = match &p.by_id {
                    Some(name) => (name.clone(), format!("{}  = {name}  ({})", p.path, p.guess)),
                    None => (p.path.clone(), format!("{}  ({})", p.path, p.guess)),
                };
                ui.selectable_value(port, value, text);
            }
        })
        .response
        .widget_info(|| egui::WidgetInfo::labeled(egui::Role::ComboBox, true, tr!("serial ports")));
}

/// A baud-rate field, at least `min_baud`.
fn baud_field(ui: &mut Ui, baud: &mut u32, min_baud: u32, tip: &str) {
    let mut value = f64::from(*baud);
    if widgets::number(ui, tr!("baud"), &mut value, "", 100.0, tip).changed() {
        *baud = value.clamp(f64::from(min_baud), 4e6) as u32;
    }
}

fn lidar_settings(ui: &mut Ui, s: &mut Settings, ports: &[PortListing]) {
    let kinds: Vec<(LidarKind, &str)> = LidarKind::ALL.iter().map(|k| (*k, k.label())).collect();
    ui.horizontal(|ui| {
        widgets::choice(
            ui,
            tr!("protocol"),
            &mut s.lidar,
            &kinds,
            tr!("The lidar's serial protocol, or the built-in simulated rig."),
        );
    });
    if s.lidar == LidarKind::Simulated {
        ui.horizontal(|ui| {
            widgets::number(
                ui,
                tr!("speed-up"),
                &mut s.sim_speed,
                "×",
                0.5,
                tr!("The simulated rig runs this many times faster than real time."),
            );
            let mut seed = s.sim_seed as f64;
            if widgets::number(
                ui,
                tr!("seed"),
                &mut seed,
                "",
                1.0,
                tr!("Noise seed of the simulated lidar."),
            )
            .changed()
            {
                s.sim_seed = seed.max(0.0) as u64;
            }
        });
        return;
    }
    ui.horizontal(|ui| {
        port_picker(ui, "lidar-port", &mut s.lidar_port, ports);
        baud_field(
            ui,
            &mut s.lidar_baud,
            0,
            tr!("0 tries the protocol's usual rates."),
        );
        if s.lidar == LidarKind::Rplidar {
            widgets::text(
                ui,
                tr!("scan mode"),
                &mut s.rplidar_mode,
                110.0,
                tr!("The RPLIDAR scan mode by name (Standard, Express, Boost, Sensitivity, Stability…) or id, as the device's mode table lists them; empty uses the device's best mode."),
            );
        }
    });
    ui.horizontal(|ui| {
        ui.checkbox(&mut s.lidar_mirrored, tr!("mounted upside down"))
            .on_hover_text(tr!("Mirror the angles of a lidar mounted upside down."));
        widgets::number(
            ui,
            tr!("angle offset"),
            &mut s.lidar_angle_offset_deg,
            "°",
            0.1,
            tr!("Added to every angle, after mirroring."),
        );
    });
}

fn rail_settings(ui: &mut Ui, s: &mut Settings, ports: &[PortListing]) {
    let kinds: Vec<(RailKind, &str)> = RailKind::ALL.iter().map(|k| (*k, k.label())).collect();
    ui.horizontal(|ui| {
        widgets::choice(
            ui,
            tr!("rail"),
            &mut s.rail,
            &kinds,
            tr!("How the lidar is moved along the rail."),
        );
    });
    if s.rail == RailKind::Grbl {
        ui.horizontal(|ui| {
            port_picker(ui, "rail-port", &mut s.rail_port, ports);
            baud_field(ui, &mut s.rail_baud, 300, tr!("GRBL's default is 115200."));
        });
        ui.horizontal(|ui| {
            let mut axis = s.rail_axis.to_string();
            if widgets::text(
                ui,
                tr!("axis"),
                &mut axis,
                24.0,
                tr!("The GRBL axis letter that drives the rail."),
            )
            .changed()
                && let Some(c) = axis.chars().last()
            {
                s.rail_axis = c.to_ascii_uppercase();
            }
            widgets::number(
                ui,
                tr!("feed"),
                &mut s.rail_feed_mm_per_min,
                " mm/min",
                10.0,
                tr!("Speed of the rail's moves."),
            );
        });
    }
    if s.rail != RailKind::Simulated {
        ui.horizontal(|ui| {
            widgets::number(
                ui,
                tr!("travel from"),
                &mut s.rail_min_mm,
                " mm",
                1.0,
                tr!("Lowest position the rail may go to."),
            );
            widgets::number(
                ui,
                tr!("to"),
                &mut s.rail_max_mm,
                " mm",
                1.0,
                tr!("Highest position the rail may go to."),
            );
        });
    }
    ui.checkbox(&mut s.rail_toward_minus_z, tr!("increasing rail position moves the lidar toward −z"))
            .on_hover_text(tr!("The session's sign convention: leave unticked when moving up the rail moves the lidar toward its +z side."));
}

fn health(ui: &mut Ui, ctx: &PanelCtx<'_>) {
    let weak = ui.visuals().weak_text_color();
    egui::Grid::new("health").num_columns(2).striped(true).show(ui, |ui| {
            ui.label(tr!("lidar"));
            match (ctx.rig.phase, &ctx.rig.lidar_health) {
                (RigPhase::Disconnected, _) => {
                    ui.colored_label(weak, tr!("not connected"));
                }
                (_, Some(h)) => {
                    ui.label(tr!("{:.1} rev/s · {} points/rev ({} valid) · {} checksum failures · {} malformed · {} dropped",
                        h.revolutions_per_s,
                        h.points_per_revolution,
                        h.valid_points_per_revolution,
                        h.counters.checksum_failures,
                        h.counters.malformed_frames,
                        h.dropped_revolutions
                    ))
                    .on_hover_text(tr!("Revolutions per second, returns per revolution, and frames lost to bad checksums or impossible fields since connecting."));
                }
                (_, None) => {
                    ui.label(tr!("waiting for data…"));
                }
            }
            ui.end_row();
            ui.label(tr!("rail"));
            match ctx.rig.rail {
                Some((state, pos)) => {
                    let text = tr!("{} at {}",
                        super::words::rail_state(state),
                        pos.map_or_else(|| tr!("unknown position").into(), |p| format!("{p:.3} mm"))
                    );
                    if state == crate::device::rail::RailState::Alarm {
                        ui.colored_label(ui.visuals().error_fg_color, tr!("ALARM: {text} — unlock or home the controller"));
                    } else {
                        ui.label(text);
                    }
                }
                None if ctx.rig.phase == RigPhase::Capturing => {
                    ui.label(tr!("driven by the capture"));
                }
                None => {
                    ui.colored_label(weak, tr!("not connected"));
                }
            }
            ui.end_row();
        });
}
