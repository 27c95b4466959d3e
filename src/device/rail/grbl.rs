//! The GRBL 1.1 serial protocol, sans-IO: a pure encoder, a line splitter, a line parser,
//! status-report position handling and the error/alarm code tables.
//!
//! Source: gnea/grbl 1.1h `doc/markdown/interface.md`, `commands.md`, `jogging.md` and
//! `doc/csv/{error,alarm}_codes_en_US.csv`, summarised in `docs/protocols.md` Part B.
//!
//! # Wire format (115200 8N1, no flow control)
//!
//! | Direction | Form | Meaning |
//! |---|---|---|
//! | host → GRBL | `G90 G21 G1 Z12.500 F600\n` | a line; exactly one `ok` / `error:N` answers it |
//! | host → GRBL | `?` `!` `~` 0x18 0x85 | real-time bytes: no newline, no answer |
//! | GRBL → host | `ok`, `error:N` | the answer to one line |
//! | GRBL → host | `Grbl 1.1h ['$' for help]` | banner, after power-up and every soft reset |
//! | GRBL → host | `ALARM:N` | alarm (pushed at any time) |
//! | GRBL → host | `<Idle\|MPos:0.000,0.000,0.000\|FS:0,0\|WCO:…>` | status report, answering `?` |
//! | GRBL → host | `[MSG:…]`, `[GC:…]`, `[VER:…]`, `$n=v`, `>line:ok` | push / data lines |
//!
//! Lines end in `\r\n` (either byte ends a line; empty lines are skipped). Lines are sent
//! with `\n` only (a `\r\n` would produce two `ok`s on GRBL 1.1h).
//!
//! Variants handled: GRBL 1.1 (`Grbl 1.1h ['$' for help]`), grblHAL
//! (`GrblHAL 1.1f ['$' or '$HELP' for help]`, extra status fields), FluidNC
//! (`Grbl 3.7 [FluidNC v3.7.8 (…) '$' for help]`, named settings `$Path/Name=value`).
//! Status fields are parsed by key in any order; unknown fields are ignored.

use std::fmt::Write as _;

/// Soft reset (Ctrl-X).
pub const SOFT_RESET: u8 = 0x18;
/// Status report request.
pub const STATUS_QUERY: u8 = b'?';
/// Feed hold.
pub const FEED_HOLD: u8 = b'!';
/// Cycle start / resume.
pub const CYCLE_START: u8 = b'~';
/// Jog cancel (acts only in Jog state).
pub const JOG_CANCEL: u8 = 0x85;
/// GRBL 1.1's line buffer holds 80 characters including the terminator: at most 79 sent.
pub const MAX_SENT_LINE: usize = 79;
/// Longest received line we keep; longer runs are garbage and are dropped.
pub const MAX_RECEIVED_LINE: usize = 512;
/// Decimal places for positions in commands (GRBL itself reports 3).
pub const POSITION_DECIMALS: usize = 3;
/// Axis letters in report order (GRBL reports positions as `x,y,z[,a,b,c]`).
pub const AXIS_LETTERS: [char; 6] = ['X', 'Y', 'Z', 'A', 'B', 'C'];

/// A rail axis letter (X, Y, Z, A, B or C) and its index in status-report positions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Axis(u8);

impl Axis {
    /// The X axis.
    pub const X: Self = Self(0);
    /// The Y axis.
    pub const Y: Self = Self(1);
    /// The Z axis.
    pub const Z: Self = Self(2);
    /// The A axis.
    pub const A: Self = Self(3);

    /// The axis for `letter` (case-insensitive); `None` if it is not one of X Y Z A B C.
    #[must_use]
    pub fn from_letter(letter: char) -> Option<Self> {
        let upper = letter.to_ascii_uppercase();
        AXIS_LETTERS
            .iter()
            .position(|&c| c == upper)
            .and_then(|i| u8::try_from(i).ok())
            .map(Self)
    }

    /// The uppercase letter.
    #[must_use]
    pub fn letter(self) -> char {
        AXIS_LETTERS
            .get(usize::from(self.0))
            .copied()
            .unwrap_or('X')
    }

    /// Index into a status report's position list (X = 0, Y = 1, Z = 2, A = 3 …).
    #[must_use]
    pub fn index(self) -> usize {
        usize::from(self.0)
    }
}

/// Which coordinates a target is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Coordinates {
    /// Work coordinates (G54 …): what `G90` uses; WPos = MPos − WCO. Default.
    #[default]
    Work,
    /// Machine coordinates (`G53`): what soft limits check; usually ≤ 0 after homing.
    Machine,
}

/// Which homing command to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HomingCycle {
    /// `$H`: the firmware's full homing cycle. Default.
    #[default]
    All,
    /// `$HZ` etc.: single-axis homing (needs `HOMING_SINGLE_AXIS_COMMANDS`, `H` in `[OPT:]`).
    Axis(Axis),
}

/// A command to GRBL. [`encode`] turns it into bytes.
#[derive(Debug, Clone, PartialEq)]
pub enum GrblCommand {
    /// Soft reset (0x18): flushes everything; the banner follows.
    SoftReset,
    /// `?`: request a status report.
    StatusQuery,
    /// `!`: feed hold (during a jog it cancels the jog).
    FeedHold,
    /// `~`: cycle start / resume from hold.
    CycleStart,
    /// 0x85: jog cancel.
    JogCancel,
    /// `$X`: clear the alarm lock without homing.
    Unlock,
    /// `$H` / `$H<axis>`: homing.
    Home(HomingCycle),
    /// An absolute feed move: `G90 G21 [G53] G1 <axis><mm> F<feed>`.
    MoveTo {
        /// The axis.
        axis: Axis,
        /// The target, mm.
        target_mm: f64,
        /// Feed rate, mm/min.
        feed_mm_per_min: f64,
        /// Work or machine coordinates.
        coordinates: Coordinates,
    },
    /// An absolute jog: `$J=[G53 ]G90 G21 <axis><mm> F<feed>`.
    JogTo {
        /// The axis.
        axis: Axis,
        /// The target, mm.
        target_mm: f64,
        /// Feed rate, mm/min.
        feed_mm_per_min: f64,
        /// Work or machine coordinates.
        coordinates: Coordinates,
    },
    /// `$$`: print the settings.
    Settings,
    /// `$I`: print version and build options.
    BuildInfo,
    /// An empty line: clears grblHAL's latched G-code error (gets its own `ok`).
    EmptyLine,
}

impl GrblCommand {
    /// Whether this is a single real-time byte (no newline, no `ok`).
    #[must_use]
    pub fn is_realtime(&self) -> bool {
        matches!(
            self,
            Self::SoftReset
                | Self::StatusQuery
                | Self::FeedHold
                | Self::CycleStart
                | Self::JogCancel
        )
    }
}

fn fmt_number(out: &mut String, value: f64) {
    // A number GRBL parses: fixed decimals, never exponent notation; -0.000 becomes 0.000.
    let mut s = format!("{value:.POSITION_DECIMALS$}");
    if s.starts_with('-') && s.bytes().skip(1).all(|b| b == b'0' || b == b'.') {
        s.remove(0);
    }
    out.push_str(&s);
}

/// The text of a line command without its newline (`None` for real-time bytes).
#[must_use]
pub fn line_text(cmd: &GrblCommand) -> Option<String> {
    let mut s = String::new();
    match cmd {
        GrblCommand::SoftReset
        | GrblCommand::StatusQuery
        | GrblCommand::FeedHold
        | GrblCommand::CycleStart
        | GrblCommand::JogCancel => return None,
        GrblCommand::Unlock => s.push_str("$X"),
        GrblCommand::Home(HomingCycle::All) => s.push_str("$H"),
        GrblCommand::Home(HomingCycle::Axis(axis)) => {
            s.push_str("$H");
            s.push(axis.letter());
        }
        GrblCommand::MoveTo {
            axis,
            target_mm,
            feed_mm_per_min,
            coordinates,
        } => {
            s.push_str("G90 G21 ");
            if *coordinates == Coordinates::Machine {
                s.push_str("G53 ");
            }
            s.push_str("G1 ");
            s.push(axis.letter());
            fmt_number(&mut s, *target_mm);
            s.push_str(" F");
            fmt_number(&mut s, *feed_mm_per_min);
        }
        GrblCommand::JogTo {
            axis,
            target_mm,
            feed_mm_per_min,
            coordinates,
        } => {
            s.push_str("$J=");
            if *coordinates == Coordinates::Machine {
                s.push_str("G53 ");
            }
            s.push_str("G90 G21 ");
            s.push(axis.letter());
            fmt_number(&mut s, *target_mm);
            s.push_str(" F");
            fmt_number(&mut s, *feed_mm_per_min);
        }
        GrblCommand::Settings => s.push_str("$$"),
        GrblCommand::BuildInfo => s.push_str("$I"),
        GrblCommand::EmptyLine => {}
    }
    Some(s)
}

/// Appends the bytes of `cmd` to `out`: one real-time byte, or a line ending in `\n`.
pub fn encode(cmd: &GrblCommand, out: &mut Vec<u8>) {
    match cmd {
        GrblCommand::SoftReset => out.push(SOFT_RESET),
        GrblCommand::StatusQuery => out.push(STATUS_QUERY),
        GrblCommand::FeedHold => out.push(FEED_HOLD),
        GrblCommand::CycleStart => out.push(CYCLE_START),
        GrblCommand::JogCancel => out.push(JOG_CANCEL),
        _ => {
            if let Some(text) = line_text(cmd) {
                out.extend_from_slice(text.as_bytes());
            }
            out.push(b'\n');
        }
    }
}

/// Splits received bytes into lines (either `\r` or `\n` ends one; empty lines skipped).
/// Bytes that are not printable ASCII are dropped and counted; a run longer than
/// [`MAX_RECEIVED_LINE`] without a terminator is dropped whole.
#[derive(Debug, Clone, Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    overflowing: bool,
    /// Bytes dropped: non-printable, or part of an over-long line.
    pub bytes_dropped: u64,
}

impl LineSplitter {
    /// An empty splitter.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes; complete lines are appended to `lines`.
    pub fn push(&mut self, bytes: &[u8], lines: &mut Vec<String>) {
        for &b in bytes {
            match b {
                b'\r' | b'\n' => {
                    if self.overflowing {
                        self.overflowing = false;
                    } else if !self.buf.is_empty() {
                        // Only printable ASCII was kept, so this is valid UTF-8.
                        lines.push(String::from_utf8_lossy(&self.buf).into_owned());
                    }
                    self.buf.clear();
                }
                0x20..=0x7e => {
                    if self.overflowing {
                        self.bytes_dropped += 1;
                    } else if self.buf.len() >= MAX_RECEIVED_LINE {
                        self.bytes_dropped += self.buf.len() as u64 + 1;
                        self.buf.clear();
                        self.overflowing = true;
                    } else {
                        self.buf.push(b);
                    }
                }
                _ => self.bytes_dropped += 1,
            }
        }
    }

    /// Forgets a partial line (after a reconnect).
    pub fn clear(&mut self) {
        self.buf.clear();
        self.overflowing = false;
    }
}

/// Which firmware a banner names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Firmware {
    /// gnea/grbl (and forks printing `Grbl 1.x`).
    Grbl,
    /// grblHAL (`GrblHAL 1.1f …`).
    GrblHal,
    /// FluidNC (`Grbl 3.x [FluidNC v… '$' for help]`).
    FluidNc,
}

/// A parsed banner.
#[derive(Debug, Clone, PartialEq)]
pub struct Banner {
    /// The firmware family.
    pub firmware: Firmware,
    /// The version word after the name, e.g. `1.1h` (FluidNC: its own `vX.Y.Z` when given).
    pub version: String,
    /// The whole line.
    pub text: String,
}

/// The machine state at the head of a status report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MachineState {
    /// Idle.
    Idle,
    /// Running G-code motion.
    Run,
    /// Feed hold; 0 = stopped (can resume), 1 = decelerating. `None` when no substate.
    Hold(Option<u8>),
    /// Jogging.
    Jog,
    /// Alarm (locked).
    Alarm,
    /// Safety door, with its substate.
    Door(Option<u8>),
    /// Check mode (`$C`).
    Check,
    /// Homing.
    Home,
    /// Sleep.
    Sleep,
    /// Tool change (grblHAL).
    Tool,
    /// Anything else, verbatim.
    Other(String),
}

impl MachineState {
    fn parse(s: &str) -> Self {
        let (name, sub) = match s.split_once(':') {
            Some((n, sub)) => (n, sub.parse::<u8>().ok()),
            None => (s, None),
        };
        match name {
            "Idle" => Self::Idle,
            "Run" => Self::Run,
            "Hold" => Self::Hold(sub),
            "Jog" => Self::Jog,
            "Alarm" => Self::Alarm,
            "Door" => Self::Door(sub),
            "Check" => Self::Check,
            "Home" => Self::Home,
            "Sleep" => Self::Sleep,
            "Tool" => Self::Tool,
            _ => Self::Other(s.to_owned()),
        }
    }
}

/// A status report `<State|MPos:…|…>`; fields other than the state and one position are
/// optional and may come in any order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StatusReport {
    /// The machine state.
    pub state: Option<MachineState>,
    /// Machine position per axis, mm (`MPos:`), when sent.
    pub mpos_mm: Option<Vec<f64>>,
    /// Work position per axis, mm (`WPos:`), when sent.
    pub wpos_mm: Option<Vec<f64>>,
    /// Work coordinate offset per axis, mm (`WCO:`), sent only every few reports.
    pub wco_mm: Option<Vec<f64>>,
    /// Live feed rate, mm/min (`FS:` or `F:`).
    pub feed_mm_per_min: Option<f64>,
    /// Spindle speed (`FS:`'s second value).
    pub spindle: Option<f64>,
    /// Free planner blocks and RX bytes (`Bf:`).
    pub buffer: Option<(u32, u32)>,
    /// Line number (`Ln:`).
    pub line_number: Option<u32>,
    /// Triggered input pins (`Pn:`), e.g. `"Z"` for the Z limit; `None` when none.
    pub pins: Option<String>,
    /// Feed, rapid and spindle overrides in % (`Ov:`).
    pub overrides: Option<[u32; 3]>,
}

impl StatusReport {
    /// Whether `Pn:` lists the limit pin of `axis` (`X`/`Y`/`Z`/`A`… are limit pins).
    #[must_use]
    pub fn limit_triggered(&self, axis: Axis) -> bool {
        self.pins
            .as_deref()
            .is_some_and(|p| p.contains(axis.letter()))
    }
}

/// One line GRBL (or grblHAL / FluidNC) sent.
#[derive(Debug, Clone, PartialEq)]
pub enum GrblLine {
    /// `ok`.
    Ok,
    /// `error:N`.
    Error(u16),
    /// `ALARM:N`.
    Alarm(u16),
    /// The welcome banner.
    Banner(Banner),
    /// A status report.
    Status(StatusReport),
    /// `[MSG:…]`: the message text.
    Message(String),
    /// Any other bracketed line `[KEY:value]` (`GC`, `VER`, `OPT`, `G54`, `PRB`, `echo` …).
    Feedback {
        /// The key, e.g. `GC`.
        key: String,
        /// Everything after the first colon.
        value: String,
    },
    /// A setting `$n=v` (or FluidNC's `$Path/Name=value`).
    Setting {
        /// The part between `$` and `=`, e.g. `130`.
        key: String,
        /// The value.
        value: String,
    },
    /// `>line:ok` / `>line:error:N`: a startup block was executed.
    StartupLine(String),
    /// Anything else (garbage, unknown messages), verbatim.
    Unrecognized(String),
}

fn parse_code(s: &str) -> Option<u16> {
    s.trim().parse::<u16>().ok()
}

fn parse_floats(s: &str) -> Option<Vec<f64>> {
    let v: Option<Vec<f64>> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().ok().filter(|f| f.is_finite()))
        .collect();
    v.filter(|v| !v.is_empty())
}

fn parse_banner(line: &str) -> Option<Banner> {
    let (firmware, rest) = if let Some(rest) = line.strip_prefix("GrblHAL ") {
        (Firmware::GrblHal, rest)
    } else if let Some(rest) = line.strip_prefix("Grbl ") {
        if line.contains("FluidNC") {
            (Firmware::FluidNc, rest)
        } else {
            (Firmware::Grbl, rest)
        }
    } else {
        return None;
    };
    let first = rest.split_whitespace().next().unwrap_or("");
    // "Grbl " must be followed by a version starting with a digit (GRBL) or be FluidNC.
    if !first.starts_with(|c: char| c.is_ascii_digit()) {
        return None;
    }
    let version = if firmware == Firmware::FluidNc {
        rest.split_whitespace()
            .find(|w| w.starts_with('v') && w[1..].starts_with(|c: char| c.is_ascii_digit()))
            .unwrap_or(first)
            .to_owned()
    } else {
        first.to_owned()
    };
    Some(Banner {
        firmware,
        version,
        text: line.to_owned(),
    })
}

fn parse_status(body: &str) -> Option<StatusReport> {
    let mut fields = body.split('|');
    let state = fields.next().filter(|s| !s.is_empty())?;
    let mut report = StatusReport {
        state: Some(MachineState::parse(state)),
        ..StatusReport::default()
    };
    for field in fields {
        let Some((key, value)) = field.split_once(':') else {
            continue; // e.g. an empty `A:` variant without colon: ignore
        };
        match key {
            "MPos" => report.mpos_mm = Some(parse_floats(value)?),
            "WPos" => report.wpos_mm = Some(parse_floats(value)?),
            "WCO" => report.wco_mm = Some(parse_floats(value)?),
            "FS" => {
                let v = parse_floats(value)?;
                report.feed_mm_per_min = v.first().copied();
                report.spindle = v.get(1).copied();
            }
            "F" => report.feed_mm_per_min = parse_floats(value)?.first().copied(),
            "Bf" => {
                let mut it = value.split(',').map(|x| x.trim().parse::<u32>().ok());
                if let (Some(Some(blocks)), Some(Some(bytes))) = (it.next(), it.next()) {
                    report.buffer = Some((blocks, bytes));
                }
            }
            "Ln" => report.line_number = value.trim().parse().ok(),
            "Pn" => report.pins = Some(value.to_owned()),
            "Ov" => {
                let v: Vec<u32> = value
                    .split(',')
                    .filter_map(|x| x.trim().parse().ok())
                    .collect();
                if let [f, r, s] = v[..] {
                    report.overrides = Some([f, r, s]);
                }
            }
            _ => {} // A:, H:, TLR:, SD:, MPG: … tolerated
        }
    }
    if report.mpos_mm.is_none() && report.wpos_mm.is_none() {
        return None;
    }
    Some(report)
}

/// Parses one received line (without its terminator). Never fails: anything unknown is
/// [`GrblLine::Unrecognized`].
#[must_use]
pub fn parse_line(line: &str) -> GrblLine {
    let line = line.trim();
    if line == "ok" {
        return GrblLine::Ok;
    }
    if let Some(code) = line.strip_prefix("error:").and_then(parse_code) {
        return GrblLine::Error(code);
    }
    if let Some(code) = line.strip_prefix("ALARM:").and_then(parse_code) {
        return GrblLine::Alarm(code);
    }
    if let Some(body) = line.strip_prefix('<').and_then(|l| l.strip_suffix('>')) {
        return match parse_status(body) {
            Some(report) => GrblLine::Status(report),
            None => GrblLine::Unrecognized(line.to_owned()),
        };
    }
    if let Some(body) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
        if let Some((key, value)) = body.split_once(':') {
            if key == "MSG" {
                return GrblLine::Message(value.to_owned());
            }
            if !key.is_empty() && key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
                return GrblLine::Feedback {
                    key: key.to_owned(),
                    value: value.to_owned(),
                };
            }
        }
        return GrblLine::Unrecognized(line.to_owned());
    }
    if let Some(setting) = line.strip_prefix('$')
        && let Some((key, value)) = setting.split_once('=')
        && !key.is_empty()
    {
        return GrblLine::Setting {
            key: key.to_owned(),
            value: value.to_owned(),
        };
    }
    if let Some(rest) = line.strip_prefix('>') {
        return GrblLine::StartupLine(rest.to_owned());
    }
    if let Some(banner) = parse_banner(line) {
        return GrblLine::Banner(banner);
    }
    GrblLine::Unrecognized(line.to_owned())
}

/// Keeps the last work coordinate offset (GRBL sends `WCO:` only every few reports) and
/// turns reports into both positions: WPos = MPos − WCO.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PositionTracker {
    wco_mm: Option<Vec<f64>>,
}

/// Both positions of one axis from a status report (`None` where not derivable yet).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisPosition {
    /// Machine position, mm.
    pub machine_mm: Option<f64>,
    /// Work position, mm.
    pub work_mm: Option<f64>,
}

impl AxisPosition {
    /// The position in `coordinates`.
    #[must_use]
    pub fn get(&self, coordinates: Coordinates) -> Option<f64> {
        match coordinates {
            Coordinates::Work => self.work_mm,
            Coordinates::Machine => self.machine_mm,
        }
    }
}

impl PositionTracker {
    /// A tracker that knows no offset yet.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// The cached work coordinate offset, per axis.
    #[must_use]
    pub fn wco_mm(&self) -> Option<&[f64]> {
        self.wco_mm.as_deref()
    }

    /// Forgets the offset (after a reset GRBL resends it in its first report).
    pub fn clear(&mut self) {
        self.wco_mm = None;
    }

    /// Caches the report's `WCO:` if any, then gives `axis`'s positions.
    pub fn update(&mut self, report: &StatusReport, axis: Axis) -> AxisPosition {
        if let Some(wco) = &report.wco_mm {
            self.wco_mm = Some(wco.clone());
        }
        let i = axis.index();
        let wco = self.wco_mm.as_ref().and_then(|w| w.get(i).copied());
        let mpos = report.mpos_mm.as_ref().and_then(|p| p.get(i).copied());
        let wpos = report.wpos_mm.as_ref().and_then(|p| p.get(i).copied());
        match (mpos, wpos) {
            (Some(m), _) => AxisPosition {
                machine_mm: Some(m),
                work_mm: wco.map(|o| m - o),
            },
            (None, Some(w)) => AxisPosition {
                machine_mm: wco.map(|o| w + o),
                work_mm: Some(w),
            },
            (None, None) => AxisPosition::default(),
        }
    }
}

/// Whether an alarm is critical: GRBL then ignores everything (even `?`) until a soft reset.
#[must_use]
pub fn alarm_is_critical(code: u16) -> bool {
    matches!(code, ALARM_HARD_LIMIT | ALARM_SOFT_LIMIT)
}

/// ALARM:1.
pub const ALARM_HARD_LIMIT: u16 = 1;
/// ALARM:2.
pub const ALARM_SOFT_LIMIT: u16 = 2;
/// ALARM:3.
pub const ALARM_RESET_WHILE_MOVING: u16 = 3;
/// ALARM:9.
pub const ALARM_HOMING_NO_SWITCH: u16 = 9;
/// error:9.
pub const ERROR_GCODE_LOCKED: u16 = 9;
/// error:15.
pub const ERROR_JOG_TRAVEL: u16 = 15;

/// What `ALARM:N` means, and what to do about it (GRBL 1.1 codes; 10-11 from grblHAL).
#[must_use]
pub fn alarm_message(code: u16) -> String {
    let text = match code {
        1 => {
            "hard limit: a limit switch was triggered; the position is likely lost. Soft reset (Ctrl-X), then home ($H) (or unlock ($X) and move off the switch)"
        }
        2 => {
            "soft limit: the G-code target exceeds the machine travel; the position is retained. Soft reset (Ctrl-X), then unlock ($X)"
        }
        3 => {
            "reset while in motion: the position is likely lost. Unlock ($X) or, better, home ($H)"
        }
        4 => "probe fail: the probe was not in the expected initial state",
        5 => "probe fail: the probe did not make contact within the programmed travel",
        6 => "homing fail: the homing cycle was reset. Home ($H) again",
        7 => "homing fail: the safety door was opened during homing",
        8 => {
            "homing fail: pull-off travel did not clear the limit switch. Increase the pull-off ($27) or check the wiring"
        }
        9 => {
            "homing fail: the limit switch was not found within the search distance. Check the wiring, max travel ($13x), or that the homing cycle only homes axes that have switches ($HZ)"
        }
        10 => "emergency stop asserted (grblHAL). Release it, then soft reset",
        11 => "homing required (grblHAL): home ($H) first",
        _ => {
            return format!(
                "ALARM:{code} (not a GRBL 1.1 alarm code: see the firmware's documentation)"
            );
        }
    };
    text.to_owned()
}

/// What `error:N` means (GRBL 1.1 codes, grblHAL and FluidNC use the same numbers).
#[must_use]
pub fn error_message(code: u16) -> String {
    let text = match code {
        1 => "expected a command letter: a G-code word is a letter and a value",
        2 => "bad number format: a value is missing or not a valid number",
        3 => "invalid statement: the '$' system command is not recognised or supported",
        4 => "negative value where a positive one is expected",
        5 => "homing is not enabled in the settings ($22=1)",
        6 => "minimum step pulse time must be greater than 3 µs",
        7 => "EEPROM read failed: settings restored to defaults",
        8 => "'$' command only allowed when Idle: wait for the move to end",
        9 => "G-code locked out during alarm or jog state: unlock ($X) or home ($H)",
        10 => "soft limits cannot be enabled without homing also enabled",
        11 => "line too long: at most 79 characters per line",
        12 => "the setting would make the step rate exceed the maximum (30 kHz)",
        13 => "safety door detected as opened",
        14 => "build info or startup line exceeded the EEPROM line length",
        15 => "jog target exceeds machine travel (soft limits): the jog was ignored",
        16 => "invalid jog command: no '=' or a prohibited G-code word",
        17 => "laser mode requires PWM output",
        20 => "unsupported or invalid G-code command",
        21 => "more than one G-code command from the same modal group in the block",
        22 => "feed rate has not been set",
        23 => "the G-code command needs an integer value",
        24 => "more than one G-code command that needs axis words in the block",
        25 => "repeated G-code word in the block",
        26 => "no axis words in a block whose command needs them",
        27 => "invalid line number",
        28 => "the G-code command is missing a required value word",
        29 => "G59.x work coordinate systems are not supported",
        30 => "G53 is only allowed with G0 and G1",
        31 => "axis words in a block where no command uses them",
        32 => "G2/G3 arcs need at least one in-plane axis word",
        33 => "the motion target is invalid",
        34 => "invalid arc radius",
        35 => "G2/G3 arcs need at least one in-plane offset word",
        36 => "unused value words in the block",
        37 => "G43.1 offset is not assigned to the tool length axis",
        38 => "tool number greater than the maximum supported",
        _ => {
            return format!(
                "error:{code} (not a GRBL 1.1 error code: see the firmware's documentation)"
            );
        }
    };
    text.to_owned()
}

/// Formats positions as GRBL does: comma-separated, [`POSITION_DECIMALS`] decimals (used by
/// the emulator and tests).
#[must_use]
pub fn format_positions(values: &[f64]) -> String {
    format_positions_with(values, POSITION_DECIMALS)
}

/// Formats positions with `decimals` places (GRBL uses 4 for inch reports, `$13=1`).
#[must_use]
pub fn format_positions_with(values: &[f64], decimals: usize) -> String {
    let mut s = String::new();
    for (i, v) in values.iter().enumerate() {
        if i > 0 {
            s.push(',');
        }
        // Infallible: writing to a String.
        write!(s, "{v:.decimals$}").ok();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn enc(cmd: &GrblCommand) -> Vec<u8> {
        let mut out = Vec::new();
        encode(cmd, &mut out);
        out
    }

    #[test]
    fn realtime_bytes() {
        assert_eq!(enc(&GrblCommand::SoftReset), [0x18]);
        assert_eq!(enc(&GrblCommand::StatusQuery), b"?");
        assert_eq!(enc(&GrblCommand::FeedHold), b"!");
        assert_eq!(enc(&GrblCommand::CycleStart), b"~");
        assert_eq!(enc(&GrblCommand::JogCancel), [0x85]);
        assert!(GrblCommand::JogCancel.is_realtime());
        assert!(!GrblCommand::Unlock.is_realtime());
    }

    #[test]
    fn line_commands() {
        assert_eq!(enc(&GrblCommand::Unlock), b"$X\n");
        assert_eq!(enc(&GrblCommand::Home(HomingCycle::All)), b"$H\n");
        assert_eq!(
            enc(&GrblCommand::Home(HomingCycle::Axis(Axis::Z))),
            b"$HZ\n"
        );
        assert_eq!(enc(&GrblCommand::Settings), b"$$\n");
        assert_eq!(enc(&GrblCommand::BuildInfo), b"$I\n");
        assert_eq!(enc(&GrblCommand::EmptyLine), b"\n");
        let mv = GrblCommand::MoveTo {
            axis: Axis::Z,
            target_mm: 12.5,
            feed_mm_per_min: 600.0,
            coordinates: Coordinates::Work,
        };
        assert_eq!(enc(&mv), b"G90 G21 G1 Z12.500 F600.000\n");
        let jog = GrblCommand::JogTo {
            axis: Axis::from_letter('a').unwrap(),
            target_mm: -3.0,
            feed_mm_per_min: 1000.0,
            coordinates: Coordinates::Machine,
        };
        assert_eq!(enc(&jog), b"$J=G53 G90 G21 A-3.000 F1000.000\n");
        let tiny = GrblCommand::JogTo {
            axis: Axis::X,
            target_mm: -0.0001,
            feed_mm_per_min: 100.0,
            coordinates: Coordinates::Work,
        };
        assert_eq!(enc(&tiny), b"$J=G90 G21 X0.000 F100.000\n");
    }

    #[test]
    fn axis_letters() {
        assert_eq!(Axis::from_letter('z'), Some(Axis::Z));
        assert_eq!(Axis::Z.index(), 2);
        assert_eq!(Axis::A.letter(), 'A');
        assert_eq!(Axis::from_letter('Q'), None);
    }

    #[test]
    fn banners() {
        let GrblLine::Banner(b) = parse_line("Grbl 1.1h ['$' for help]") else {
            panic!("not a banner")
        };
        assert_eq!((b.firmware, b.version.as_str()), (Firmware::Grbl, "1.1h"));
        let GrblLine::Banner(b) = parse_line("GrblHAL 1.1f ['$' or '$HELP' for help]") else {
            panic!("not a banner")
        };
        assert_eq!(
            (b.firmware, b.version.as_str()),
            (Firmware::GrblHal, "1.1f")
        );
        let GrblLine::Banner(b) = parse_line("Grbl 3.7 [FluidNC v3.7.8 (wifi) '$' for help]")
        else {
            panic!("not a banner")
        };
        assert_eq!(
            (b.firmware, b.version.as_str()),
            (Firmware::FluidNc, "v3.7.8")
        );
        assert!(matches!(
            parse_line("Grbl is great"),
            GrblLine::Unrecognized(_)
        ));
    }

    #[test]
    fn responses_and_pushes() {
        assert_eq!(parse_line("ok"), GrblLine::Ok);
        assert_eq!(parse_line("error:9"), GrblLine::Error(9));
        assert_eq!(parse_line("ALARM:2"), GrblLine::Alarm(2));
        assert!(matches!(parse_line("error:x"), GrblLine::Unrecognized(_)));
        assert_eq!(
            parse_line("[MSG:'$H'|'$X' to unlock]"),
            GrblLine::Message("'$H'|'$X' to unlock".into())
        );
        assert_eq!(
            parse_line("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]"),
            GrblLine::Feedback {
                key: "GC".into(),
                value: "G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0".into()
            }
        );
        assert_eq!(
            parse_line("[VER:1.1h.20190830:]"),
            GrblLine::Feedback {
                key: "VER".into(),
                value: "1.1h.20190830:".into()
            }
        );
        assert_eq!(
            parse_line("$130=200.000"),
            GrblLine::Setting {
                key: "130".into(),
                value: "200.000".into()
            }
        );
        assert_eq!(
            parse_line("$Axes/z/max_travel_mm=300"),
            GrblLine::Setting {
                key: "Axes/z/max_travel_mm".into(),
                value: "300".into()
            }
        );
        assert_eq!(
            parse_line(">G54:ok"),
            GrblLine::StartupLine("G54:ok".into())
        );
        assert!(matches!(parse_line("\u{7f}zz"), GrblLine::Unrecognized(_)));
    }

    #[test]
    fn status_reports() {
        let GrblLine::Status(r) =
            parse_line("<Idle|MPos:0.000,0.000,-12.500|FS:0,0|WCO:0.000,0.000,-50.000>")
        else {
            panic!("not a status")
        };
        assert_eq!(r.state, Some(MachineState::Idle));
        assert_eq!(r.mpos_mm, Some(vec![0.0, 0.0, -12.5]));
        assert_eq!(r.wco_mm, Some(vec![0.0, 0.0, -50.0]));
        assert_eq!(r.feed_mm_per_min, Some(0.0));

        let GrblLine::Status(r) =
            parse_line("<Hold:0|WPos:1.000,2.000,3.000|Bf:15,128|Ln:7|F:500|Pn:XZ|Ov:100,100,100>")
        else {
            panic!("not a status")
        };
        assert_eq!(r.state, Some(MachineState::Hold(Some(0))));
        assert_eq!(r.wpos_mm, Some(vec![1.0, 2.0, 3.0]));
        assert_eq!(r.buffer, Some((15, 128)));
        assert_eq!(r.line_number, Some(7));
        assert_eq!(r.feed_mm_per_min, Some(500.0));
        assert!(r.limit_triggered(Axis::Z) && !r.limit_triggered(Axis::Y));
        assert_eq!(r.overrides, Some([100, 100, 100]));

        // grblHAL: A: empty, H:, extra axes.
        let GrblLine::Status(r) =
            parse_line("<Run|MPos:1.0,2.0,3.0,4.0|Bf:100,1023|FS:600,0|A:|H:0|TLR:0>")
        else {
            panic!("not a status")
        };
        assert_eq!(r.state, Some(MachineState::Run));
        assert_eq!(r.mpos_mm.as_ref().map(Vec::len), Some(4));

        for bad in [
            "<Idle>",
            "<Idle|MPos:1,x,3>",
            "<|MPos:1,2,3>",
            "<Idle|MPos:1,2,3",
        ] {
            assert!(
                matches!(parse_line(bad), GrblLine::Unrecognized(_)),
                "{bad}"
            );
        }
        let GrblLine::Status(r) = parse_line("<Door:2|MPos:0,0,0>") else {
            panic!("not a status")
        };
        assert_eq!(r.state, Some(MachineState::Door(Some(2))));
    }

    #[test]
    fn position_tracker_remembers_wco() {
        let mut t = PositionTracker::new();
        let report = |s: &str| match parse_line(s) {
            GrblLine::Status(r) => r,
            other => panic!("{other:?}"),
        };
        let p = t.update(&report("<Idle|MPos:0,0,-10.000>"), Axis::Z);
        assert_eq!(
            p,
            AxisPosition {
                machine_mm: Some(-10.0),
                work_mm: None
            }
        );
        let p = t.update(&report("<Idle|MPos:0,0,-10.000|WCO:0,0,-50.000>"), Axis::Z);
        assert_eq!(p.work_mm, Some(40.0));
        let p = t.update(&report("<Run|MPos:0,0,-20.000>"), Axis::Z);
        assert_eq!(p.work_mm, Some(30.0));
        let p = t.update(&report("<Run|WPos:0,0,25.000>"), Axis::Z);
        assert_eq!(p.machine_mm, Some(-25.0));
        assert_eq!(p.get(Coordinates::Work), Some(25.0));
    }

    #[test]
    fn splitter_lines_and_garbage() {
        let mut s = LineSplitter::new();
        let mut lines = Vec::new();
        s.push(b"ok\r\nerr", &mut lines);
        s.push(b"or:9\r\n\r\n<Idle|MPos:0,0,0>\n\xff\x00ok\n", &mut lines);
        assert_eq!(lines, ["ok", "error:9", "<Idle|MPos:0,0,0>", "ok"]);
        assert_eq!(s.bytes_dropped, 2);
        lines.clear();
        s.push(&vec![b'a'; MAX_RECEIVED_LINE + 10], &mut lines);
        s.push(b"\nok\n", &mut lines);
        assert_eq!(lines, ["ok"]);
    }

    #[test]
    fn code_messages() {
        assert!(error_message(9).contains("unlock ($X) or home ($H)"));
        assert!(error_message(15).contains("exceeds machine travel"));
        assert!(alarm_message(1).starts_with("hard limit"));
        assert!(alarm_message(2).contains("exceeds the machine travel"));
        assert!(alarm_message(9).starts_with("homing fail"));
        assert!(error_message(250).contains("250"));
        assert!(alarm_is_critical(1) && alarm_is_critical(2) && !alarm_is_critical(3));
    }
}
