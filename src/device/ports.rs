//! Serial port enumeration with USB VID/PID and a guess of the device behind the adapter.
//!
//! Listing uses `serialport::available_ports` (without libudev it reads /sys/class/tty,
//! which still gives USB VID/PID, serial number and product). The guess comes from the
//! USB bridge chip (protocols.md): a CP210x is what the Delta-2A kit and the RPLIDAR
//! A1/A2 adapters carry; a CH340 is common on LD06/LD19 boards and Arduino clones running
//! GRBL; an FTDI or a genuine Arduino is most often a GRBL controller.

use std::path::{Path, PathBuf};

use serialport::SerialPortType;

/// One serial port found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortListing {
    /// The path to open, e.g. `/dev/ttyUSB0`.
    pub path: String,
    /// `usb`, `pci`, `bluetooth` or `unknown`.
    pub kind: &'static str,
    /// USB vendor id.
    pub vid: Option<u16>,
    /// USB product id.
    pub pid: Option<u16>,
    /// USB manufacturer string.
    pub manufacturer: Option<String>,
    /// USB product string.
    pub product: Option<String>,
    /// USB serial number.
    pub serial_number: Option<String>,
    /// What is probably behind it.
    pub guess: String,
    /// Its stable name under `/dev/serial/by-id` (udev's link, which names the adapter and
    /// its serial number and survives replugging), when there is one.
    pub by_id: Option<String>,
}

/// Where udev keeps the stable names of serial devices (Linux).
pub const BY_ID_DIR: &str = "/dev/serial/by-id";

/// The stable names in `dir` (symlinks to device nodes) with the device each resolves to,
/// sorted; empty when the folder does not exist (no USB serial device, or not Linux).
#[must_use]
pub fn stable_names(dir: &Path) -> Vec<(PathBuf, String)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut names: Vec<(PathBuf, String)> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let target = std::fs::canonicalize(e.path()).ok()?;
            Some((target, e.path().display().to_string()))
        })
        .collect();
    names.sort();
    names
}

/// Fills each listing's `by_id` from `names` ([`stable_names`]).
pub fn attach_stable_names(ports: &mut [PortListing], names: &[(PathBuf, String)]) {
    for p in ports {
        p.by_id = stable_name_in(&p.path, names);
    }
}

/// The stable name among `names` ([`stable_names`]) of the device `path` opens (itself a
/// stable name, or a device node), if any.
#[must_use]
pub fn stable_name_in(path: &str, names: &[(PathBuf, String)]) -> Option<String> {
    let device = std::fs::canonicalize(path).ok()?;
    names
        .iter()
        .find(|(target, _)| *target == device)
        .map(|(_, name)| name.clone())
}

/// The stable `/dev/serial/by-id` name of the port `path`, for the session's record of
/// which device it was (the node, e.g. `/dev/ttyUSB0`, changes with plugging order).
#[must_use]
pub fn stable_name(path: &str) -> Option<String> {
    stable_name_in(path, &stable_names(Path::new(BY_ID_DIR)))
}

/// The bridge chip and likely devices for a USB VID/PID.
#[must_use]
pub fn guess_device(vid: u16, pid: u16) -> String {
    let s = match (vid, pid) {
        (0x10C4, 0xEA60) => {
            "CP210x bridge: likely a Delta-2A/2B (kit adapter, 230400 baud) or an RPLIDAR A1/A2 (115200)"
        }
        (0x10C4, _) => "Silicon Labs bridge: possibly a lidar adapter (Delta-2, RPLIDAR)",
        (0x1A86, 0x7523) | (0x1A86, 0x7522) | (0x1A86, 0x5523) => {
            "CH340 bridge: likely an LD06/LD19/STL-19P (230400), a Delta-2 (115200/230400) or a GRBL board (115200)"
        }
        (0x1A86, 0x55D4) | (0x1A86, 0x55D3) => {
            "CH9102/CH343 bridge: likely an LDROBOT lidar (LD06/LD19/STL-27L) or a GRBL board"
        }
        (0x0403, _) => "FTDI bridge: often a GRBL controller (115200) or an RPLIDAR adapter",
        (0x2341, _) | (0x2A03, _) => "Arduino: likely a GRBL controller (115200)",
        (0x1EAF, _) | (0x0483, _) => "STM32 USB serial: possibly a grblHAL controller",
        (0x303A, _) => "ESP32 USB: possibly a FluidNC controller (115200)",
        (0x067B, _) => "Prolific PL2303 bridge: generic USB-UART",
        _ => "unknown USB device",
    };
    s.to_owned()
}

/// Builds a listing from serialport's description.
#[must_use]
pub fn listing(path: &str, kind: &SerialPortType) -> PortListing {
    let mut l = PortListing {
        path: path.to_owned(),
        kind: "unknown",
        vid: None,
        pid: None,
        manufacturer: None,
        product: None,
        serial_number: None,
        guess: "not a USB adapter (built-in UART or pseudo-terminal)".to_owned(),
        by_id: None,
    };
    match kind {
        SerialPortType::UsbPort(u) => {
            l.kind = "usb";
            l.vid = Some(u.vid);
            l.pid = Some(u.pid);
            l.manufacturer = u.manufacturer.clone();
            l.product = u.product.clone();
            l.serial_number = u.serial_number.clone();
            l.guess = guess_device(u.vid, u.pid);
        }
        SerialPortType::PciPort => l.kind = "pci",
        SerialPortType::BluetoothPort => l.kind = "bluetooth",
        SerialPortType::Unknown => {}
    }
    l
}

/// The serial ports of this machine, sorted by path.
///
/// # Errors
/// The OS refused to list them (the text says why).
pub fn list_ports() -> Result<Vec<PortListing>, String> {
    let mut ports: Vec<PortListing> = serialport::available_ports()
        .map_err(|e| format!("listing serial ports: {e}"))?
        .iter()
        .map(|p| listing(&p.port_name, &p.port_type))
        .collect();
    ports.sort_by(|a, b| a.path.cmp(&b.path));
    attach_stable_names(&mut ports, &stable_names(Path::new(BY_ID_DIR)));
    Ok(ports)
}

/// One line per port: `PATH  usb 10c4:ea60  "product" serial S  GUESS`.
#[must_use]
pub fn format_listing(l: &PortListing) -> String {
    let mut s = l.path.clone();
    match (l.vid, l.pid) {
        (Some(v), Some(p)) => s.push_str(&format!("  {} {v:04x}:{p:04x}", l.kind)),
        _ => s.push_str(&format!("  {}", l.kind)),
    }
    if let Some(m) = &l.manufacturer {
        s.push_str(&format!("  {m}"));
    }
    if let Some(p) = &l.product {
        s.push_str(&format!("  \"{p}\""));
    }
    if let Some(n) = &l.serial_number {
        s.push_str(&format!("  serial {n}"));
    }
    s.push_str(&format!("  -> {}", l.guess));
    if let Some(name) = &l.by_id {
        s.push_str(&format!("\n    stable name {name}"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    #[test]
    fn stable_names_resolve_to_their_devices_and_are_listed() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let dev = dir.path().join("ttyUSB7");
        std::fs::write(&dev, b"").unwrap_or_else(|e| panic!("{e}"));
        let by_id = dir.path().join("by-id");
        std::fs::create_dir(&by_id).unwrap_or_else(|e| panic!("{e}"));
        let link = by_id.join("usb-Silicon_Labs_CP2102_0001-if00-port0");
        std::os::unix::fs::symlink(&dev, &link).unwrap_or_else(|e| panic!("{e}"));
        let names = stable_names(&by_id);
        assert_eq!(names.len(), 1);
        let mut ports = vec![listing(
            &dev.display().to_string(),
            &SerialPortType::Unknown,
        )];
        attach_stable_names(&mut ports, &names);
        assert_eq!(
            ports[0].by_id.as_deref(),
            Some(link.display().to_string().as_str())
        );
        assert!(format_listing(&ports[0]).contains("stable name"));
        assert!(stable_names(&dir.path().join("missing")).is_empty());
        // The stable name of a port opened by its node or by that name.
        let expect = Some(link.display().to_string());
        assert_eq!(stable_name_in(&dev.display().to_string(), &names), expect);
        assert_eq!(stable_name_in(&link.display().to_string(), &names), expect);
        assert_eq!(stable_name_in("/no/such/port", &names), None);
    }
    use serialport::UsbPortInfo;

    #[test]
    fn usb_listing_and_guess() {
        let info = UsbPortInfo {
            vid: 0x10C4,
            pid: 0xEA60,
            serial_number: Some("0001".into()),
            manufacturer: Some("Silicon Labs".into()),
            product: Some("CP2102 USB to UART Bridge Controller".into()),
        };
        let l = listing("/dev/ttyUSB0", &SerialPortType::UsbPort(info));
        assert_eq!((l.vid, l.pid, l.kind), (Some(0x10C4), Some(0xEA60), "usb"));
        assert!(l.guess.contains("Delta-2A"), "{}", l.guess);
        let line = format_listing(&l);
        assert!(line.starts_with("/dev/ttyUSB0  usb 10c4:ea60"), "{line}");
        assert!(line.contains("serial 0001"), "{line}");
        assert!(guess_device(0x1A86, 0x7523).contains("LD06"));
        assert!(guess_device(0x2341, 0x0043).contains("GRBL"));
        assert_eq!(guess_device(0xFFFF, 1), "unknown USB device");
        let p = listing("/dev/ttyS0", &SerialPortType::Unknown);
        assert_eq!(p.vid, None);
        assert!(format_listing(&p).contains("not a USB adapter"));
    }
}
