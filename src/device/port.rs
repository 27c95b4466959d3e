//! Serial ports: opening with clear errors, a timed byte link, device specs.
//!
//! Everything that touches a real port lives here and in [`super::serial_lidar`]; the
//! protocol modules stay sans-IO. Errors always name the port (last, as paths go last).
//!
//! - [`open_port`]: opens a port at a baud rate, mapping the OS's answers to
//!   [`PortError::NotFound`], [`PortError::PermissionDenied`], [`PortError::Busy`].
//! - [`SerialLink`]: a thin timed read/write over an open port: a read timeout means "no
//!   data yet" (`Ok(0)`), any other error is a disconnect.
//! - [`DeviceSpec`]: `PROTO:PORT[@BAUD]` as given on the command line.
//! - [`set_dtr_tolerant`]: DTR that may fail (pseudo-terminals and some adapters refuse
//!   it); failure is a warning, not an error.

use std::io::{Read, Write};
use std::path::Path;
use std::time::Duration;

use serialport::{ClearBuffer, SerialPort};

/// Why a port could not be used. Every variant names the port.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PortError {
    /// The device node does not exist.
    #[error("no such serial port: {port}")]
    NotFound {
        /// The port path.
        port: String,
    },
    /// The OS refused access (e.g. not in the `dialout` group).
    #[error(
        "permission denied opening {port} (on Linux add yourself to the dialout group, or check the device's mode)"
    )]
    PermissionDenied {
        /// The port path.
        port: String,
    },
    /// Another program holds the port.
    #[error("serial port {port} is busy (opened by another program?)")]
    Busy {
        /// The port path.
        port: String,
    },
    /// Any other failure to open or configure the port.
    #[error("cannot open serial port {port} at {baud} baud: {reason}")]
    Open {
        /// The port path.
        port: String,
        /// Baud rate asked for.
        baud: u32,
        /// What the OS said.
        reason: String,
    },
    /// Nothing at all arrived.
    #[error(
        "no data within {after_s:.1} s at {bauds} baud on {port}: is the device powered and connected to this port?"
    )]
    NoData {
        /// The port path.
        port: String,
        /// The baud rate(s) tried, `/`-separated.
        bauds: String,
        /// How long we waited in all, s.
        after_s: f64,
    },
    /// Bytes arrived but no frame of the protocol decoded at any baud tried.
    #[error(
        "no valid {protocol} frames at {bauds} baud on {port} ({bytes} bytes received, {skipped} skipped): wrong protocol or baud rate?"
    )]
    NoValidFrames {
        /// The port path.
        port: String,
        /// Protocol name.
        protocol: &'static str,
        /// The baud rate(s) tried, `/`-separated.
        bauds: String,
        /// Bytes received in all.
        bytes: u64,
        /// Bytes the decoder skipped.
        skipped: u64,
    },
    /// The device answered, but the start sequence failed.
    #[error("{reason} on {port}")]
    Start {
        /// The port path.
        port: String,
        /// What failed.
        reason: String,
    },
    /// Frames stopped arriving.
    #[error("no valid frames for {after_s:.1} s on {port}: the lidar stopped or the line is noise")]
    Silent {
        /// The port path.
        port: String,
        /// How long it was silent, s.
        after_s: f64,
    },
    /// The link went away (unplugged, closed).
    #[error("serial port {port} disconnected: {reason}")]
    Disconnected {
        /// The port path.
        port: String,
        /// What the OS said.
        reason: String,
    },
}

/// Opens `path` at `baud` (8N1, no flow control) with a short read timeout, exclusively.
///
/// # Errors
/// [`PortError::NotFound`], [`PortError::PermissionDenied`], [`PortError::Busy`] or
/// [`PortError::Open`], each naming the port.
pub fn open_port(path: &str, baud: u32) -> Result<Box<dyn SerialPort>, PortError> {
    let port = path.to_owned();
    // A missing node gives a plainer message than the OS's open error.
    if !Path::new(path).exists() {
        return Err(PortError::NotFound { port });
    }
    log::debug!(target: "railcal::device", "opening {path} at {baud} baud");
    serialport::new(path, baud)
        .timeout(Duration::from_millis(50))
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .open()
        .map_err(|e| open_error(path, baud, &e))
}

/// Maps a serialport open error to a [`PortError`].
fn open_error(path: &str, baud: u32, e: &serialport::Error) -> PortError {
    let port = path.to_owned();
    match e.kind() {
        serialport::ErrorKind::NoDevice => PortError::Busy { port },
        serialport::ErrorKind::Io(std::io::ErrorKind::NotFound) => PortError::NotFound { port },
        serialport::ErrorKind::Io(std::io::ErrorKind::PermissionDenied) => {
            PortError::PermissionDenied { port }
        }
        _ => PortError::Open {
            port,
            baud,
            reason: e.to_string(),
        },
    }
}

/// Sets DTR; `Some(warning)` when the port refuses (pseudo-terminals and some adapters do).
pub fn set_dtr_tolerant(port: &mut dyn SerialPort, asserted: bool) -> Option<String> {
    port.write_data_terminal_ready(asserted).err().map(|e| {
        format!(
            "could not {} DTR on {} ({e}); a motor driven by DTR (RPLIDAR A1: runs with DTR clear; YDLIDAR: runs with DTR set) may not follow",
            if asserted { "assert" } else { "clear" },
            port.name().unwrap_or_default(),
        )
    })
}

/// A thin timed byte link over an open port.
pub struct SerialLink {
    port: Box<dyn SerialPort>,
    name: String,
    timeout: Duration,
}

impl std::fmt::Debug for SerialLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialLink")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// Shortest wait handed to the OS (a zero timeout would busy-poll).
const MIN_WAIT: Duration = Duration::from_millis(1);

impl SerialLink {
    /// Wraps an open port; `name` is used in errors.
    pub fn new(port: Box<dyn SerialPort>, name: &str) -> Self {
        Self {
            port,
            name: name.to_owned(),
            timeout: Duration::ZERO,
        }
    }

    /// Opens `path` at `baud` ([`open_port`]).
    ///
    /// # Errors
    /// As [`open_port`].
    pub fn open(path: &str, baud: u32) -> Result<Self, PortError> {
        Ok(Self::new(open_port(path, baud)?, path))
    }

    /// The port path.
    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The port, for line control.
    pub fn port_mut(&mut self) -> &mut dyn SerialPort {
        self.port.as_mut()
    }

    /// Changes the baud rate.
    ///
    /// # Errors
    /// [`PortError::Open`] when the port refuses the rate.
    pub fn set_baud(&mut self, baud: u32) -> Result<(), PortError> {
        self.port.set_baud_rate(baud).map_err(|e| PortError::Open {
            port: self.name.clone(),
            baud,
            reason: e.to_string(),
        })
    }

    /// Discards unread input.
    ///
    /// # Errors
    /// [`PortError::Disconnected`].
    pub fn clear_input(&mut self) -> Result<(), PortError> {
        self.port
            .clear(ClearBuffer::Input)
            .map_err(|e| self.disconnected(&e.to_string()))
    }

    /// Reads what is available into `buf`, waiting at most about `max_wait` for the first
    /// byte. `Ok(0)`: nothing arrived in time.
    ///
    /// # Errors
    /// [`PortError::Disconnected`] for anything but a timeout (unplugged, closed).
    pub fn read_timeout(&mut self, buf: &mut [u8], max_wait: Duration) -> Result<usize, PortError> {
        let wait = max_wait.max(MIN_WAIT);
        if wait != self.timeout {
            self.port
                .set_timeout(wait)
                .map_err(|e| self.disconnected(&e.to_string()))?;
            self.timeout = wait;
        }
        let read = self.port.read(buf);
        if let Ok(n) = read {
            log::trace!(target: "railcal::device", "{} -> {n} bytes", self.name);
        }
        match read {
            // A tty read of 0 bytes after poll said readable: the other end hung up.
            Ok(0) if !buf.is_empty() => Err(self.disconnected("end of file")),
            Ok(n) => Ok(n),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => Ok(0),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Ok(0),
            Err(e) => Err(self.disconnected(&e.to_string())),
        }
    }

    /// Writes all of `bytes`.
    ///
    /// # Errors
    /// [`PortError::Disconnected`].
    pub fn write_bytes(&mut self, bytes: &[u8]) -> Result<(), PortError> {
        log::debug!(target: "railcal::device", "{} <- {}", self.name, printable(bytes));
        if self.timeout < Duration::from_millis(200) {
            // Writes get a generous timeout: a slow adapter is not a disconnect.
            self.port
                .set_timeout(Duration::from_millis(500))
                .map_err(|e| self.disconnected(&e.to_string()))?;
            self.timeout = Duration::from_millis(500);
        }
        self.port
            .write_all(bytes)
            .and_then(|()| self.port.flush())
            .map_err(|e| self.disconnected(&e.to_string()))
    }

    fn disconnected(&self, reason: &str) -> PortError {
        PortError::Disconnected {
            port: self.name.clone(),
            reason: reason.to_owned(),
        }
    }
}

/// Bytes for a log line: text as it is (control characters escaped) when it is ASCII,
/// else hex (`a5 20`).
fn printable(bytes: &[u8]) -> String {
    if bytes
        .iter()
        .all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace())
    {
        bytes.escape_ascii().to_string()
    } else {
        let hex: Vec<String> = bytes.iter().map(|b| format!("{b:02x}")).collect();
        hex.join(" ")
    }
}

/// The runtime's byte transport (GRBL over a port: [`super::rail_driver::GrblLink`]).
impl super::rail_driver::ByteLink for SerialLink {
    fn read(&mut self, buf: &mut [u8], max_wait: Duration) -> Result<usize, String> {
        self.read_timeout(buf, max_wait).map_err(|e| e.to_string())
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.write_bytes(bytes).map_err(|e| e.to_string())
    }
}

/// The lidar or rail protocol named in a [`DeviceSpec`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// 3irobotix Delta-2 family.
    Delta,
    /// LDROBOT LD06/LD19/STL-19P/STL-27L.
    Ld06,
    /// Slamtec RPLIDAR (the device's best scan mode, or the one asked for).
    Rplidar,
    /// YDLIDAR X2 / X4 / T-mini (`AA 55` packets).
    Ydlidar,
    /// The built-in simulated lidar (no port).
    Sim,
    /// A GRBL 1.1 rail controller.
    Grbl,
}

impl Protocol {
    /// The name used on the command line.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Delta => "delta",
            Self::Ld06 => "ld06",
            Self::Rplidar => "rplidar",
            Self::Ydlidar => "ydlidar",
            Self::Sim => "sim",
            Self::Grbl => "grbl",
        }
    }

    /// Parses a command-line name.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name.to_ascii_lowercase().as_str() {
            "delta" | "delta2" => Self::Delta,
            "ld06" | "ld19" | "ldrobot" | "stl27l" => Self::Ld06,
            "rplidar" => Self::Rplidar,
            "ydlidar" | "x2" | "x4" | "tmini" => Self::Ydlidar,
            "sim" => Self::Sim,
            "grbl" => Self::Grbl,
            _ => return None,
        })
    }

    /// Baud rates to try, in order, when none is given.
    #[must_use]
    pub fn default_bauds(self) -> &'static [u32] {
        match self {
            Self::Delta => &[230_400, 115_200],
            // LD06/LD19/STL-19P run at 230400; the STL-27L at 921600.
            Self::Ld06 => &[230_400, 921_600],
            Self::Rplidar | Self::Grbl => &[115_200],
            // X4 at 128000, X2 at 115200, T-mini at 230400 (YD-SDK `doc/Dataset.md`).
            Self::Ydlidar => &[128_000, 115_200, 230_400],
            Self::Sim => &[],
        }
    }
}

/// `PROTO:PORT[@BAUD]` (or just `sim`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceSpec {
    /// The protocol.
    pub protocol: Protocol,
    /// The port path (empty for `sim`); for `sim` an optional scenario name.
    pub port: String,
    /// The baud rate, when given.
    pub baud: Option<u32>,
}

impl DeviceSpec {
    /// Parses `PROTO:PORT[@BAUD]`. The port may itself contain `:`; the baud is what
    /// follows the last `@` when it is a number.
    ///
    /// # Errors
    /// A message saying what is wrong.
    pub fn parse(text: &str) -> Result<Self, String> {
        let (proto, rest) = match text.split_once(':') {
            Some((p, r)) => (p, r),
            None => (text, ""),
        };
        let protocol = Protocol::from_name(proto).ok_or_else(|| {
            format!(
                "`{text}`: unknown protocol `{proto}` (delta, ld06, rplidar, ydlidar, sim, grbl)"
            )
        })?;
        let (port, baud) = match rest.rsplit_once('@') {
            Some((p, b)) => {
                let baud: u32 = b
                    .parse()
                    .ok()
                    .filter(|&b| b > 0)
                    .ok_or_else(|| format!("`{text}`: baud `{b}` is not a positive number"))?;
                (p, Some(baud))
            }
            None => (rest, None),
        };
        if port.is_empty() && protocol != Protocol::Sim {
            return Err(format!(
                "`{text}`: no port; write {}:/dev/ttyUSB0 (optionally @BAUD)",
                protocol.as_str()
            ));
        }
        Ok(Self {
            protocol,
            port: port.to_owned(),
            baud,
        })
    }

    /// The baud rates to try: the one given, or the protocol's defaults.
    #[must_use]
    pub fn bauds(&self) -> Vec<u32> {
        match self.baud {
            Some(b) => vec![b],
            None => self.protocol.default_bauds().to_vec(),
        }
    }
}

/// `230400/115200` for messages.
#[must_use]
pub fn bauds_text(bauds: &[u32]) -> String {
    bauds
        .iter()
        .map(u32::to_string)
        .collect::<Vec<_>>()
        .join("/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logged_bytes_are_text_when_ascii_else_hex() {
        assert_eq!(printable(b"$J=G91 Z1 F600\n"), "$J=G91 Z1 F600\\n");
        assert_eq!(printable(&[0xa5, 0x20]), "a5 20");
        assert_eq!(printable(b"?"), "?");
    }

    #[test]
    fn spec_parsing() {
        let s = DeviceSpec::parse("delta:/dev/ttyUSB0@115200").unwrap();
        assert_eq!(s.protocol, Protocol::Delta);
        assert_eq!(s.port, "/dev/ttyUSB0");
        assert_eq!(s.baud, Some(115_200));
        assert_eq!(s.bauds(), vec![115_200]);
        let s = DeviceSpec::parse("delta:/dev/ttyUSB0").unwrap();
        assert_eq!(s.bauds(), vec![230_400, 115_200]);
        let s = DeviceSpec::parse("sim").unwrap();
        assert_eq!(s.protocol, Protocol::Sim);
        assert!(DeviceSpec::parse("foo:/dev/x").is_err());
        assert!(DeviceSpec::parse("ld06:").is_err());
        assert!(DeviceSpec::parse("ld06:/dev/x@fast").is_err());
        assert!(DeviceSpec::parse("ld06:/dev/x@0").is_err());
        assert_eq!(bauds_text(&[230_400, 115_200]), "230400/115200");
    }

    #[test]
    fn open_errors_map_to_clear_variants() {
        use serialport::{Error, ErrorKind};
        let denied = Error::new(
            ErrorKind::Io(std::io::ErrorKind::PermissionDenied),
            "Permission denied",
        );
        let e = open_error("/dev/ttyUSB0", 230_400, &denied);
        assert!(matches!(e, PortError::PermissionDenied { .. }), "{e:?}");
        assert!(
            e.to_string()
                .contains("permission denied opening /dev/ttyUSB0")
        );
        let busy = Error::new(ErrorKind::NoDevice, "Unable to acquire exclusive lock");
        let e = open_error("/dev/ttyUSB0", 230_400, &busy);
        assert_eq!(
            e.to_string(),
            "serial port /dev/ttyUSB0 is busy (opened by another program?)"
        );
        let other = Error::new(ErrorKind::InvalidInput, "bad baud");
        let e = open_error("/dev/ttyUSB0", 7, &other);
        assert!(
            e.to_string().contains("/dev/ttyUSB0 at 7 baud: bad baud"),
            "{e}"
        );
    }

    #[test]
    fn missing_port_is_named() {
        let e = open_port("/dev/railcal-no-such-port", 115_200)
            .err()
            .unwrap();
        assert_eq!(
            e,
            PortError::NotFound {
                port: "/dev/railcal-no-such-port".into()
            }
        );
        assert!(e.to_string().contains("/dev/railcal-no-such-port"));
    }

    #[test]
    fn a_plain_file_is_not_a_port() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("not-a-tty");
        std::fs::write(&p, b"x").unwrap();
        let path = p.to_str().unwrap();
        let e = open_port(path, 115_200).err().unwrap();
        assert!(e.to_string().contains(path), "{e}");
    }
}
