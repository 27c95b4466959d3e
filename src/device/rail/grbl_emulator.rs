//! [`GrblEmulator`]: a sans-IO GRBL 1.1 firmware emulator, for tests (in-process, or later
//! behind a pseudo-terminal).
//!
//! Feed it what the host sends ([`receive`](GrblEmulator::receive)), advance its clock
//! ([`advance`](GrblEmulator::advance)) and collect what it answers
//! ([`take_output`](GrblEmulator::take_output)). It models the behaviour a rail driver meets
//! (`docs/protocols.md` Part B), not the whole firmware:
//!
//! - banner after power-up and every soft reset, bytes lost while resetting, `ALARM:3` for a
//!   reset while moving (after a 0.5 s alarm delay, as the firmware), alarm kept across a
//!   reset, power-up in Alarm when homing is enabled (`HOMING_INIT_LOCK`);
//! - one `ok`/`error:N` per line; empty lines get `ok`; over-long lines `error:11`;
//!   upper-casing and space stripping; `$X`, `$H`/`$H<axis>` (error:5 when homing is
//!   disabled), `$$`, `$I`, `$G`, `$10=`, `$13=`, `$11x=` (max rate) and `$12x=`
//!   (acceleration; one value for all axes), other `$n=v` accepted and ignored;
//! - G-code: `G0`/`G1`, `G90`/`G91`, `G20`/`G21`, `G53`, `G54`, `F`, axis words X Y Z A B C
//!   (others → error:20); error:9 in Alarm or Jog state; error:22 for G1 with no feed;
//! - `$J=` jogs: error:8 unless Idle/Jog, error:16 for other words, error:22 without F,
//!   error:15 beyond soft limits (no alarm);
//! - motion at the feed rate (a jog at its `F`, a G1 at its feed up to the max rate),
//!   with optional constant acceleration (`$120`-like: a trapezoid in speed, a triangle
//!   for short moves); status reports during a move show the moving position; moves are
//!   queued (no planner size limit; `ok` is immediate);
//! - real-time `?` (not answered while homing or in a critical alarm), `!` (hold; cancels a
//!   jog), `~`, 0x85, 0x18;
//! - status reports with MPos or WPos (`$10`), `FS:`, `WCO:` in the first report after a
//!   reset or change and then every 10 (idle) / 30 (busy) reports, `Pn:` for a tripped limit;
//! - soft limits (machine travel [−max_travel, 0] per axis, as GRBL): a G-code target
//!   beyond them raises critical `ALARM:2` with no `ok` (a stray `ok` precedes the next
//!   banner, as seen in the reference simulator); a hard limit can be injected mid-move
//!   (critical `ALARM:1`); critical alarms ignore everything until 0x18;
//! - fault injection: an error for the next line, a homing failure, raw garbage, unplugging.
//!
//! Assumption: a soft reset in `Hold:0` also raises ALARM:3 (GRBL's `mc_reset` checks the
//! hold flag as well as the running states; not checked against hardware).
//!
//! Not modelled: planner buffer limits and withheld `ok`s, G4 dwell, arcs, probing,
//! overrides, the EEPROM, step quantisation (positions are exact, printed to 3 decimals).

use std::collections::VecDeque;
use std::fmt::Write as _;

use super::grbl::{self, AXIS_LETTERS};

/// Inner integration step, s.
const STEP_S: f64 = 0.001;
/// GRBL's busy delay after printing an alarm, s (`grbl/report.c`).
const ALARM_DELAY_S: f64 = 0.5;
/// Characters per line GRBL's buffer holds (79 + terminator).
const LINE_BUFFER: usize = 80;
/// Reports between `WCO:` fields when idle / busy (`config.h`).
const WCO_EVERY_IDLE: u32 = 10;
const WCO_EVERY_BUSY: u32 = 30;
/// Decimals of inch reports (`N_DECIMAL_COORDVALUE_INCH`).
const INCH_DECIMALS: usize = 4;
/// Millimetres per inch (G20).
const MM_PER_INCH: f64 = 25.4;
/// Positions closer than this count as reached, mm.
const ARRIVED_MM: f64 = 1e-9;

/// How the emulated machine is set up.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// Number of axes reported (3 = X Y Z, 4 adds A). Default: 3.
    pub axes: usize,
    /// Homing enabled (`$22=1`): power-up in Alarm, `$H` allowed. Default: false.
    pub homing_enabled: bool,
    /// Soft limits (`$20=1`): machine positions must stay in [−max_travel, 0]. Default: false.
    pub soft_limits: bool,
    /// Max travel per axis (`$130…`), mm. Default: 500 each.
    pub max_travel_mm: Vec<f64>,
    /// Report MPos (`$10=1`, default) or WPos (`$10=0`).
    pub report_mpos: bool,
    /// Report positions in inches (`$13=1`). Default: false.
    pub report_inches: bool,
    /// Work coordinate offset per axis (G54), mm. Default: zeros.
    pub wco_mm: Vec<f64>,
    /// Start position per axis (machine), mm. Default: zeros.
    pub initial_mpos_mm: Vec<f64>,
    /// Constant acceleration (`$120…`), mm/s²; `None` = instant speed changes. Default:
    /// None.
    pub accel_mm_per_s2: Option<f64>,
    /// Rapid (G0) rate and the cap on G1 feeds (`$110…`), mm/min. Default: 3000.
    pub max_rate_mm_per_min: f64,
    /// How long `$H` takes, s. Default: 2.
    pub homing_time_s: f64,
    /// Pull-off after homing: homed axes end at −pull-off, mm. Default: 1.
    pub homing_pull_off_mm: f64,
    /// The banner. Default: `Grbl 1.1h ['$' for help]`.
    pub banner: String,
    /// Power-up to banner (bootloader), s. Default: 0.1.
    pub boot_delay_s: f64,
    /// Soft reset to banner, s. Default: 0.03.
    pub reset_delay_s: f64,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            axes: 3,
            homing_enabled: false,
            soft_limits: false,
            max_travel_mm: vec![500.0; 6],
            report_mpos: true,
            report_inches: false,
            wco_mm: vec![0.0; 6],
            initial_mpos_mm: vec![0.0; 6],
            accel_mm_per_s2: None,
            max_rate_mm_per_min: 3000.0,
            homing_time_s: 2.0,
            homing_pull_off_mm: 1.0,
            banner: "Grbl 1.1h ['$' for help]".to_owned(),
            boot_delay_s: 0.1,
            reset_delay_s: 0.03,
        }
    }
}

/// The emulated machine state (what status reports show).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmuState {
    /// Idle.
    Idle,
    /// Executing G-code motion.
    Run,
    /// Jogging.
    Jog,
    /// Feed hold; `stopped` = `Hold:0`, else `Hold:1` (decelerating).
    Hold {
        /// Whether motion has stopped.
        stopped: bool,
    },
    /// Alarm lock.
    Alarm,
    /// Homing.
    Home,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Power-up or soft reset in progress: input is lost; the banner comes at the end.
    Starting {
        remaining_s: f64,
    },
    Running,
    /// ALARM:1/2: everything but 0x18 is ignored.
    Critical,
    Homing {
        remaining_s: f64,
        axis: Option<usize>,
    },
    /// The cable is out: nothing in, nothing out.
    Unplugged,
}

#[derive(Debug, Clone, PartialEq)]
struct Block {
    target: Vec<f64>,
    feed_mm_per_s: f64,
}

/// A GRBL 1.1 firmware emulator (see the module docs).
#[derive(Debug, Clone)]
pub struct GrblEmulator {
    cfg: EmulatorConfig,
    phase: Phase,
    state: EmuState,
    mpos: Vec<f64>,
    wco: Vec<f64>,
    blocks: VecDeque<Block>,
    speed_mm_per_s: f64,
    /// A jog cancel (0x85, or `!` during a jog) is decelerating.
    cancelling_jog: bool,
    rx: Vec<u8>,
    rx_overflow: bool,
    out: Vec<u8>,
    reports_until_wco: u32,
    modal_feed_mm_per_min: Option<f64>,
    modal_absolute: bool,
    modal_inches: bool,
    modal_rapid: bool,
    limit_pin: Option<usize>,
    next_error: Option<u16>,
    homing_failure: Option<u16>,
    /// An `ok` owed to the line that raised a soft-limit alarm; printed before the banner.
    stray_ok: bool,
    time_s: f64,
    /// Every line received, after GRBL's pre-parsing (upper case, no spaces).
    pub lines_received: Vec<String>,
    /// Every real-time byte received.
    pub realtime_received: Vec<u8>,
}

impl GrblEmulator {
    /// A machine just powered up: it prints the banner after
    /// [`EmulatorConfig::boot_delay_s`].
    #[must_use]
    pub fn new(cfg: EmulatorConfig) -> Self {
        let n = cfg.axes.clamp(1, AXIS_LETTERS.len());
        let pick = |v: &[f64]| (0..n).map(|i| v.get(i).copied().unwrap_or(0.0)).collect();
        let mpos = pick(&cfg.initial_mpos_mm);
        let wco = pick(&cfg.wco_mm);
        let state = if cfg.homing_enabled {
            EmuState::Alarm
        } else {
            EmuState::Idle
        };
        Self {
            phase: Phase::Starting {
                remaining_s: cfg.boot_delay_s,
            },
            cfg,
            state,
            mpos,
            wco,
            blocks: VecDeque::new(),
            speed_mm_per_s: 0.0,
            cancelling_jog: false,
            rx: Vec::new(),
            rx_overflow: false,
            out: Vec::new(),
            reports_until_wco: 0,
            modal_feed_mm_per_min: None,
            modal_absolute: true,
            modal_inches: false,
            modal_rapid: true,
            limit_pin: None,
            next_error: None,
            homing_failure: None,
            stray_ok: false,
            time_s: 0.0,
            lines_received: Vec::new(),
            realtime_received: Vec::new(),
        }
    }

    /// The machine state.
    #[must_use]
    pub fn state(&self) -> EmuState {
        self.state
    }

    /// Machine position per axis, mm.
    #[must_use]
    pub fn mpos_mm(&self) -> &[f64] {
        &self.mpos
    }

    /// Work position of axis `i`, mm.
    #[must_use]
    pub fn wpos_mm(&self, i: usize) -> Option<f64> {
        Some(self.mpos.get(i)? - self.wco.get(i)?)
    }

    /// Whether it is in a critical alarm (ignoring all but a soft reset).
    #[must_use]
    pub fn in_critical_alarm(&self) -> bool {
        self.phase == Phase::Critical
    }

    /// Time since power-up, s.
    #[must_use]
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Bytes the emulator has sent since the last call.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    /// Sets the work coordinate offset (as `G10 L2 P1` would); the next report carries it.
    pub fn set_wco(&mut self, wco_mm: &[f64]) {
        for (w, v) in self.wco.iter_mut().zip(wco_mm) {
            *w = *v;
        }
        self.reports_until_wco = 0;
    }

    /// The next line is answered with `error:code` instead of being executed.
    pub fn inject_error_next_line(&mut self, code: u16) {
        self.next_error = Some(code);
    }

    /// The next homing cycle fails with `ALARM:code` (8 or 9), then GRBL resets itself.
    pub fn inject_homing_failure(&mut self, code: u16) {
        self.homing_failure = Some(code);
    }

    /// Sends raw bytes to the host (garbage, odd messages).
    pub fn inject_output(&mut self, bytes: &[u8]) {
        if self.phase != Phase::Unplugged {
            self.out.extend_from_slice(bytes);
        }
    }

    /// A limit switch trips on the moving axis (or `axis` 0): instant stop, critical
    /// `ALARM:1`, `Pn:` shows the pin.
    pub fn trigger_hard_limit(&mut self) {
        if self.phase == Phase::Unplugged {
            return;
        }
        let axis = self
            .blocks
            .front()
            .and_then(|b| {
                b.target
                    .iter()
                    .zip(&self.mpos)
                    .position(|(t, p)| (t - p).abs() > ARRIVED_MM)
            })
            .unwrap_or(0);
        self.limit_pin = Some(axis);
        self.blocks.clear();
        self.speed_mm_per_s = 0.0;
        self.raise_critical(grbl::ALARM_HARD_LIMIT);
    }

    /// Pulls the cable: nothing goes in or out any more.
    pub fn unplug(&mut self) {
        self.phase = Phase::Unplugged;
        self.out.clear();
    }

    fn push_line(&mut self, line: &str) {
        self.out.extend_from_slice(line.as_bytes());
        self.out.extend_from_slice(b"\r\n");
    }

    fn raise_critical(&mut self, code: u16) {
        self.push_line(&format!("ALARM:{code}"));
        self.push_line("[MSG:Reset to continue]");
        self.state = EmuState::Alarm;
        self.phase = Phase::Critical;
        self.rx.clear();
    }

    fn moving(&self) -> bool {
        matches!(
            self.state,
            EmuState::Run | EmuState::Jog | EmuState::Home | EmuState::Hold { .. }
        )
    }

    fn soft_reset(&mut self) {
        let was_homing = matches!(self.phase, Phase::Homing { .. });
        let alarm = if was_homing {
            Some(6)
        } else if self.moving() {
            Some(grbl::ALARM_RESET_WHILE_MOVING)
        } else {
            None
        };
        let mut delay = self.cfg.reset_delay_s;
        if let Some(code) = alarm {
            self.push_line(&format!("ALARM:{code}"));
            delay += ALARM_DELAY_S;
        }
        if alarm.is_some() || self.phase == Phase::Critical {
            self.state = EmuState::Alarm;
        } else if self.state != EmuState::Alarm {
            self.state = EmuState::Idle;
        }
        self.blocks.clear();
        self.speed_mm_per_s = 0.0;
        self.cancelling_jog = false;
        self.rx.clear();
        self.rx_overflow = false;
        self.phase = Phase::Starting { remaining_s: delay };
    }

    fn finish_start(&mut self) {
        if self.stray_ok {
            self.push_line("ok");
            self.stray_ok = false;
        }
        let banner = self.cfg.banner.clone();
        self.push_line(&banner);
        if self.state == EmuState::Alarm {
            self.push_line("[MSG:'$H'|'$X' to unlock]");
        }
        self.phase = Phase::Running;
        self.reports_until_wco = 0;
        self.modal_absolute = true;
        self.modal_inches = false;
        self.modal_rapid = true;
        self.modal_feed_mm_per_min = None;
    }

    /// Bytes from the host.
    pub fn receive(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.receive_byte(b);
        }
    }

    fn receive_byte(&mut self, b: u8) {
        match self.phase {
            Phase::Unplugged | Phase::Starting { .. } => return,
            Phase::Critical => {
                if b == grbl::SOFT_RESET {
                    self.realtime_received.push(b);
                    self.soft_reset();
                }
                return;
            }
            Phase::Running | Phase::Homing { .. } => {}
        }
        match b {
            grbl::SOFT_RESET => {
                self.realtime_received.push(b);
                self.soft_reset();
            }
            grbl::STATUS_QUERY => {
                self.realtime_received.push(b);
                if self.phase == Phase::Running {
                    self.status_report();
                }
            }
            grbl::FEED_HOLD => {
                self.realtime_received.push(b);
                match self.state {
                    EmuState::Run => self.state = EmuState::Hold { stopped: false },
                    EmuState::Jog => self.cancelling_jog = true,
                    _ => {}
                }
                self.settle_zero_speed();
            }
            grbl::CYCLE_START => {
                self.realtime_received.push(b);
                if let EmuState::Hold { stopped: true } = self.state {
                    self.state = if self.blocks.is_empty() {
                        EmuState::Idle
                    } else {
                        EmuState::Run
                    };
                }
            }
            grbl::JOG_CANCEL => {
                self.realtime_received.push(b);
                if self.state == EmuState::Jog {
                    self.cancelling_jog = true;
                    self.settle_zero_speed();
                }
            }
            b'\n' | b'\r' => {
                let overflow = std::mem::take(&mut self.rx_overflow);
                let raw = std::mem::take(&mut self.rx);
                if overflow {
                    self.lines_received
                        .push(String::from_utf8_lossy(&raw).into_owned());
                    self.push_line("error:11");
                } else {
                    let line: String = String::from_utf8_lossy(&raw)
                        .chars()
                        .filter(|c| !c.is_whitespace())
                        .map(|c| c.to_ascii_uppercase())
                        .collect();
                    self.execute_line(&line);
                }
            }
            _ => {
                if self.rx.len() + 1 >= LINE_BUFFER {
                    self.rx_overflow = true;
                }
                if !self.rx_overflow {
                    self.rx.push(b);
                }
            }
        }
    }

    /// Without acceleration a hold or cancel takes effect at once.
    fn settle_zero_speed(&mut self) {
        if self.cfg.accel_mm_per_s2.is_none() {
            self.speed_mm_per_s = 0.0;
            self.stop_reached();
        }
    }

    /// Speed reached zero during a hold or jog cancel.
    fn stop_reached(&mut self) {
        if self.cancelling_jog {
            self.cancelling_jog = false;
            self.blocks.clear();
            self.state = EmuState::Idle;
        } else if let EmuState::Hold { stopped: false } = self.state {
            self.state = EmuState::Hold { stopped: true };
        }
    }

    fn status_report(&mut self) {
        let state = match self.state {
            EmuState::Idle => "Idle",
            EmuState::Run => "Run",
            EmuState::Jog => "Jog",
            EmuState::Hold { stopped: true } => "Hold:0",
            EmuState::Hold { stopped: false } => "Hold:1",
            EmuState::Alarm => "Alarm",
            EmuState::Home => "Home",
        };
        let mut s = format!("<{state}|");
        let (unit, decimals) = if self.cfg.report_inches {
            (MM_PER_INCH, INCH_DECIMALS)
        } else {
            (1.0, grbl::POSITION_DECIMALS)
        };
        let wco: Vec<f64> = self.wco.iter().map(|w| w / unit).collect();
        if self.cfg.report_mpos {
            let mpos: Vec<f64> = self.mpos.iter().map(|m| m / unit).collect();
            s.push_str("MPos:");
            s.push_str(&grbl::format_positions_with(&mpos, decimals));
        } else {
            let wpos: Vec<f64> = self
                .mpos
                .iter()
                .zip(&self.wco)
                .map(|(m, w)| (m - w) / unit)
                .collect();
            s.push_str("WPos:");
            s.push_str(&grbl::format_positions_with(&wpos, decimals));
        }
        let feed = self.speed_mm_per_s * 60.0;
        // Infallible: writing to a String.
        write!(s, "|FS:{feed:.0},0").ok();
        if let Some(axis) = self.limit_pin
            && let Some(letter) = AXIS_LETTERS.get(axis)
        {
            write!(s, "|Pn:{letter}").ok();
        }
        if self.reports_until_wco == 0 {
            s.push_str("|WCO:");
            s.push_str(&grbl::format_positions_with(&wco, decimals));
            self.reports_until_wco = if self.state == EmuState::Idle {
                WCO_EVERY_IDLE
            } else {
                WCO_EVERY_BUSY
            };
        }
        self.reports_until_wco = self.reports_until_wco.saturating_sub(1);
        s.push('>');
        self.push_line(&s);
    }

    fn execute_line(&mut self, line: &str) {
        self.lines_received.push(line.to_owned());
        if line.is_empty() {
            self.push_line("ok");
            return;
        }
        if let Some(code) = self.next_error.take() {
            self.push_line(&format!("error:{code}"));
            return;
        }
        let result = if let Some(rest) = line.strip_prefix('$') {
            self.system_command(rest)
        } else {
            self.gcode(line)
        };
        match result {
            Ok(true) => self.push_line("ok"),
            Ok(false) => {} // answered later (homing) or never (critical alarm)
            Err(code) => self.push_line(&format!("error:{code}")),
        }
    }

    fn system_command(&mut self, rest: &str) -> Result<bool, u16> {
        match rest {
            "X" => {
                match self.state {
                    EmuState::Alarm => {
                        self.push_line("[MSG:Caution: Unlocked]");
                        self.state = EmuState::Idle;
                        self.limit_pin = None;
                    }
                    EmuState::Idle => {}
                    _ => return Err(8),
                }
                Ok(true)
            }
            "$" => {
                let lines = [
                    format!("$10={}", u8::from(self.cfg.report_mpos)),
                    format!("$13={}", u8::from(self.cfg.report_inches)),
                    format!("$20={}", u8::from(self.cfg.soft_limits)),
                    "$21=0".to_owned(),
                    format!("$22={}", u8::from(self.cfg.homing_enabled)),
                ];
                for l in lines {
                    self.push_line(&l);
                }
                let rate = self.cfg.max_rate_mm_per_min;
                for i in 0..self.mpos.len() {
                    self.push_line(&format!("$11{i}={rate:.3}"));
                }
                if let Some(a) = self.cfg.accel_mm_per_s2 {
                    for i in 0..self.mpos.len() {
                        self.push_line(&format!("$12{i}={a:.3}"));
                    }
                }
                for i in 0..self.mpos.len() {
                    let t = self.travel(i);
                    self.push_line(&format!("$13{i}={t:.3}"));
                }
                Ok(true)
            }
            "I" => {
                self.push_line("[VER:1.1h.20190830:]");
                self.push_line("[OPT:VH,15,128]");
                Ok(true)
            }
            "G" => {
                let dist = if self.modal_absolute { "G90" } else { "G91" };
                let units = if self.modal_inches { "G20" } else { "G21" };
                let motion = if self.modal_rapid { "G0" } else { "G1" };
                let feed = self.modal_feed_mm_per_min.unwrap_or(0.0);
                self.push_line(&format!(
                    "[GC:{motion} G54 G17 {units} {dist} G94 M5 M9 T0 F{feed:.0} S0]"
                ));
                Ok(true)
            }
            _ if rest.starts_with('H') => self.home(rest.get(1..).unwrap_or("")),
            _ if rest.starts_with("J=") => self.jog(rest.get(2..).unwrap_or("")),
            _ if rest.starts_with('J') => Err(16),
            _ => {
                let Some((key, value)) = rest.split_once('=') else {
                    return Err(3);
                };
                let number: u16 = key.parse().map_err(|_| 3u16)?;
                let v: f64 = value.parse().map_err(|_| 2u16)?;
                if self.state != EmuState::Idle && self.state != EmuState::Alarm {
                    return Err(8);
                }
                match number {
                    10 => self.cfg.report_mpos = (v as i64) & 1 == 1,
                    13 => self.cfg.report_inches = v != 0.0,
                    // One rate and one acceleration for all axes (the emulator's model):
                    // any axis's `$11x` / `$12x` sets them.
                    110..=115 if v > 0.0 => self.cfg.max_rate_mm_per_min = v,
                    120..=125 if v > 0.0 => self.cfg.accel_mm_per_s2 = Some(v),
                    // error:4, a negative (or zero) value where a positive one is expected.
                    110..=125 => return Err(4),
                    _ => {}
                }
                Ok(true)
            }
        }
    }

    fn travel(&self, axis: usize) -> f64 {
        self.cfg.max_travel_mm.get(axis).copied().unwrap_or(0.0)
    }

    fn within_soft_limits(&self, target: &[f64]) -> bool {
        !self.cfg.soft_limits
            || target
                .iter()
                .enumerate()
                .all(|(i, &t)| t <= 0.0 && t >= -self.travel(i))
    }

    fn home(&mut self, axis_word: &str) -> Result<bool, u16> {
        if !self.cfg.homing_enabled {
            return Err(5);
        }
        if !matches!(self.state, EmuState::Idle | EmuState::Alarm) {
            return Err(8);
        }
        let axis = if axis_word.is_empty() {
            None
        } else {
            let letter = axis_word.chars().next().ok_or(3u16)?;
            let i = AXIS_LETTERS
                .iter()
                .position(|&c| c == letter)
                .filter(|&i| i < self.mpos.len() && axis_word.len() == 1)
                .ok_or(3u16)?;
            Some(i)
        };
        self.state = EmuState::Home;
        self.phase = Phase::Homing {
            remaining_s: self.cfg.homing_time_s,
            axis,
        };
        Ok(false)
    }

    fn finish_homing(&mut self, axis: Option<usize>) {
        if let Some(code) = self.homing_failure.take() {
            // GRBL prints the alarm, then resets itself; the pending ok comes before the
            // banner.
            self.push_line(&format!("ALARM:{code}"));
            self.state = EmuState::Alarm;
            self.stray_ok = true;
            self.phase = Phase::Starting {
                remaining_s: ALARM_DELAY_S + self.cfg.reset_delay_s,
            };
            return;
        }
        let pull_off = self.cfg.homing_pull_off_mm;
        for (i, p) in self.mpos.iter_mut().enumerate() {
            if axis.is_none_or(|a| a == i) {
                *p = -pull_off;
            }
        }
        self.limit_pin = None;
        self.state = EmuState::Idle;
        self.phase = Phase::Running;
        self.push_line("ok");
    }

    /// Parses `letter number` words.
    fn words(text: &str) -> Result<Vec<(char, f64)>, u16> {
        let mut words = Vec::new();
        let mut chars = text.char_indices().peekable();
        while let Some((_, c)) = chars.next() {
            if !c.is_ascii_alphabetic() {
                return Err(1);
            }
            let start = chars.peek().map_or(text.len(), |&(i, _)| i);
            let mut end = start;
            while let Some(&(i, d)) = chars.peek() {
                if d.is_ascii_digit() || d == '.' || d == '-' || d == '+' {
                    end = i + d.len_utf8();
                    chars.next();
                } else {
                    break;
                }
            }
            let value: f64 = text
                .get(start..end)
                .and_then(|s| s.parse().ok())
                .filter(|v: &f64| v.is_finite())
                .ok_or(2u16)?;
            words.push((c, value));
        }
        Ok(words)
    }

    fn axis_of(c: char) -> Option<usize> {
        AXIS_LETTERS.iter().position(|&l| l == c)
    }

    /// Resolves axis words into a machine-coordinate target.
    fn target(
        &self,
        axis_words: &[(usize, f64)],
        absolute: bool,
        inches: bool,
        machine: bool,
    ) -> Result<Vec<f64>, u16> {
        let mut target = self
            .blocks
            .back()
            .map_or_else(|| self.mpos.clone(), |b| b.target.clone());
        for &(i, v) in axis_words {
            let v = if inches { v * MM_PER_INCH } else { v };
            let slot = target.get_mut(i).ok_or(20u16)?;
            *slot = if !absolute {
                *slot + v
            } else if machine {
                v
            } else {
                v + self.wco.get(i).copied().unwrap_or(0.0)
            };
        }
        Ok(target)
    }

    fn jog(&mut self, text: &str) -> Result<bool, u16> {
        if !matches!(self.state, EmuState::Idle | EmuState::Jog) {
            return Err(8);
        }
        let (mut absolute, mut inches, mut machine) =
            (self.modal_absolute, self.modal_inches, false);
        let mut feed = None;
        let mut axis_words = Vec::new();
        for (c, v) in Self::words(text)? {
            match (c, v) {
                ('G', 90.0) => absolute = true,
                ('G', 91.0) => absolute = false,
                ('G', 20.0) => inches = true,
                ('G', 21.0) => inches = false,
                ('G', 53.0) => machine = true,
                ('F', f) => feed = Some(f),
                (c, v) if Self::axis_of(c).is_some_and(|i| i < self.mpos.len()) => {
                    axis_words.push((Self::axis_of(c).unwrap_or(0), v));
                }
                _ => return Err(16),
            }
        }
        let feed = feed.ok_or(22u16)?;
        if axis_words.is_empty() {
            return Err(26);
        }
        if feed <= 0.0 {
            return Err(4);
        }
        let feed = if inches { feed * MM_PER_INCH } else { feed };
        let target = self.target(&axis_words, absolute, inches, machine)?;
        if !self.within_soft_limits(&target) {
            return Err(grbl::ERROR_JOG_TRAVEL);
        }
        self.blocks.push_back(Block {
            target,
            feed_mm_per_s: feed / 60.0,
        });
        self.state = EmuState::Jog;
        Ok(true)
    }

    fn gcode(&mut self, line: &str) -> Result<bool, u16> {
        if matches!(self.state, EmuState::Alarm | EmuState::Jog) {
            return Err(grbl::ERROR_GCODE_LOCKED);
        }
        let words = Self::words(line)?;
        let (mut absolute, mut inches, mut rapid) =
            (self.modal_absolute, self.modal_inches, self.modal_rapid);
        let mut machine = false;
        let mut feed = self.modal_feed_mm_per_min;
        let mut axis_words = Vec::new();
        for (c, v) in words {
            match (c, v) {
                ('G', 0.0) => rapid = true,
                ('G', 1.0) => rapid = false,
                ('G', 90.0) => absolute = true,
                ('G', 91.0) => absolute = false,
                ('G', 20.0) => inches = true,
                ('G', 21.0) => inches = false,
                ('G', 53.0) => machine = true,
                ('G', 54.0) => {}
                ('F', f) => feed = Some(if inches { f * MM_PER_INCH } else { f }),
                (c, v) if Self::axis_of(c).is_some_and(|i| i < self.mpos.len()) => {
                    axis_words.push((Self::axis_of(c).unwrap_or(0), v));
                }
                _ => return Err(20),
            }
        }
        if !rapid && !axis_words.is_empty() && feed.is_none() {
            return Err(22);
        }
        let target = self.target(&axis_words, absolute, inches, machine)?;
        self.modal_absolute = absolute;
        self.modal_inches = inches;
        self.modal_rapid = rapid;
        self.modal_feed_mm_per_min = feed;
        if axis_words.is_empty() {
            return Ok(true);
        }
        if !self.within_soft_limits(&target) {
            self.stray_ok = true;
            self.raise_critical(grbl::ALARM_SOFT_LIMIT);
            return Ok(false);
        }
        let rate = if rapid {
            self.cfg.max_rate_mm_per_min
        } else {
            feed.unwrap_or(self.cfg.max_rate_mm_per_min)
                .min(self.cfg.max_rate_mm_per_min)
        };
        self.blocks.push_back(Block {
            target,
            feed_mm_per_s: rate / 60.0,
        });
        if self.state == EmuState::Idle {
            self.state = EmuState::Run;
        }
        Ok(true)
    }

    /// Advances the emulator's clock by `dt_s` seconds (non-finite or negative: ignored).
    pub fn advance(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let mut left = dt_s;
        while left > 0.0 {
            let dt = left.min(STEP_S);
            left -= dt;
            self.time_s += dt;
            self.step(dt);
        }
    }

    fn step(&mut self, dt: f64) {
        match self.phase {
            Phase::Starting { remaining_s } => {
                if remaining_s <= dt {
                    self.finish_start();
                } else {
                    self.phase = Phase::Starting {
                        remaining_s: remaining_s - dt,
                    };
                }
            }
            Phase::Homing { remaining_s, axis } => {
                if remaining_s <= dt {
                    self.finish_homing(axis);
                } else {
                    self.phase = Phase::Homing {
                        remaining_s: remaining_s - dt,
                        axis,
                    };
                }
            }
            Phase::Running => self.step_motion(dt),
            Phase::Critical | Phase::Unplugged => {}
        }
    }

    fn step_motion(&mut self, dt: f64) {
        let stopping = self.cancelling_jog || matches!(self.state, EmuState::Hold { .. });
        if !matches!(
            self.state,
            EmuState::Run | EmuState::Jog | EmuState::Hold { stopped: false }
        ) {
            return;
        }
        let Some(block) = self.blocks.front() else {
            self.state = EmuState::Idle;
            self.speed_mm_per_s = 0.0;
            return;
        };
        let delta: Vec<f64> = block
            .target
            .iter()
            .zip(&self.mpos)
            .map(|(t, p)| t - p)
            .collect();
        let dist = delta.iter().map(|d| d * d).sum::<f64>().sqrt();
        let cruise = block.feed_mm_per_s;
        let v = match self.cfg.accel_mm_per_s2 {
            None => {
                if stopping {
                    0.0
                } else {
                    cruise
                }
            }
            Some(a) => {
                let braking = self.speed_mm_per_s * self.speed_mm_per_s / (2.0 * a);
                if stopping || braking >= dist {
                    (self.speed_mm_per_s - a * dt).max(0.0)
                } else {
                    (self.speed_mm_per_s + a * dt).min(cruise)
                }
            }
        };
        self.speed_mm_per_s = v;
        let step = (v * dt).min(dist);
        if dist - step <= ARRIVED_MM {
            self.mpos.clone_from(&block.target);
            self.blocks.pop_front();
            if self.cfg.accel_mm_per_s2.is_none() || self.blocks.is_empty() {
                self.speed_mm_per_s = 0.0;
            }
            if self.blocks.is_empty() {
                self.cancelling_jog = false;
                self.state = EmuState::Idle;
                self.speed_mm_per_s = 0.0;
                return;
            }
        } else if dist > 0.0 {
            for (p, d) in self.mpos.iter_mut().zip(&delta) {
                *p += d / dist * step;
            }
        }
        if stopping && self.speed_mm_per_s <= 0.0 {
            self.stop_reached();
        }
    }
}
