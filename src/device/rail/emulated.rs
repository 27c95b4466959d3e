//! [`EmulatedGrblRail`]: a [`GrblRail`] wired in-process to a [`GrblEmulator`], driven by a
//! monotonic clock. The full GRBL protocol path without a port: a simulated rail that the
//! rest of the program cannot tell from a real one at the [`RailLogic`] level.

use super::{EmulatorConfig, GrblConfig, GrblEmulator, GrblRail, RailError, RailLogicVia};

/// Exchange step between controller and emulator, s.
const EXCHANGE_STEP_S: f64 = 0.005;
/// Most simulated time one [`EmulatedGrblRail::tick`] catches up, s; a longer gap (a paused
/// process) is skipped, so the controller does not see it as silence.
const MAX_CATCH_UP_S: f64 = 5.0;

/// A GRBL rail talking to an emulated GRBL 1.1 (see the module docs).
#[derive(Debug, Clone)]
pub struct EmulatedGrblRail {
    rail: GrblRail,
    emu: GrblEmulator,
    /// Simulated time, s (advances with the caller's clock, minus skipped gaps).
    sim_s: f64,
    last_now_s: Option<f64>,
}

impl EmulatedGrblRail {
    /// A controller with `cfg` and an emulator with `emu`, already connecting (the emulator
    /// powers up and prints its banner after its boot delay).
    ///
    /// # Errors
    /// As [`GrblRail::new`].
    pub fn new(cfg: GrblConfig, emu: EmulatorConfig) -> Result<Self, RailError> {
        let mut rail = GrblRail::new(cfg)?;
        rail.connect();
        Ok(Self {
            rail,
            emu: GrblEmulator::new(emu),
            sim_s: 0.0,
            last_now_s: None,
        })
    }

    /// Advances both sides to the caller's monotonic time `now_s`, exchanging bytes every
    /// few milliseconds of simulated time.
    pub fn tick(&mut self, now_s: f64) {
        if !now_s.is_finite() {
            return;
        }
        let gap = self.last_now_s.map_or(0.0, |last| now_s - last);
        self.last_now_s = Some(now_s);
        let mut left = gap.clamp(0.0, MAX_CATCH_UP_S);
        loop {
            let dt = left.min(EXCHANGE_STEP_S);
            self.emu.advance(dt);
            self.sim_s += dt;
            left -= dt;
            let out = self.emu.take_output();
            self.rail.on_bytes(&out, self.sim_s);
            let tx = self.rail.poll(self.sim_s);
            self.emu.receive(&tx);
            if left <= 0.0 {
                break;
            }
        }
    }

    /// The controller (for its GRBL-specific calls: `unlock`, `reset`, settings …).
    #[must_use]
    pub fn controller(&self) -> &GrblRail {
        &self.rail
    }

    /// The controller, mutably.
    pub fn controller_mut(&mut self) -> &mut GrblRail {
        &mut self.rail
    }

    /// The emulated firmware (to inject faults).
    pub fn emulator_mut(&mut self) -> &mut GrblEmulator {
        &mut self.emu
    }

    /// The emulated firmware.
    #[must_use]
    pub fn emulator(&self) -> &GrblEmulator {
        &self.emu
    }
}

impl RailLogicVia for EmulatedGrblRail {
    type Logic = GrblRail;
    fn logic(&self) -> &GrblRail {
        &self.rail
    }
    fn logic_mut(&mut self) -> &mut GrblRail {
        &mut self.rail
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::rail::{RailEvent, RailLogic, RailState};

    #[test]
    fn moves_through_the_protocol_at_caller_time() {
        let mut r =
            EmulatedGrblRail::new(GrblConfig::default(), EmulatorConfig::default()).unwrap();
        // 30 Hz caller.
        let mut now = 100.0;
        for _ in 0..30 {
            now += 1.0 / 30.0;
            r.tick(now);
        }
        assert_eq!(r.state(), RailState::Idle);
        r.move_to(20.0).unwrap();
        let mut done_at = None;
        for _ in 0..300 {
            now += 1.0 / 30.0;
            r.tick(now);
            while let Some(ev) = r.next_event() {
                if let RailEvent::MoveDone { position_mm, .. } = ev {
                    assert_eq!(position_mm, 20.0);
                    done_at = Some(now);
                }
            }
        }
        // 20 mm at 600 mm/min: 2 s.
        let t = done_at.unwrap() - 101.0;
        assert!((2.0..2.5).contains(&t), "{t}");
        assert_eq!(r.emulator().mpos_mm()[2], 20.0);
    }

    #[test]
    fn a_long_pause_is_skipped_not_seen_as_silence() {
        let mut r =
            EmulatedGrblRail::new(GrblConfig::default(), EmulatorConfig::default()).unwrap();
        r.tick(0.0);
        r.tick(1.0);
        assert_eq!(r.state(), RailState::Idle);
        r.tick(1000.0);
        r.tick(1000.1);
        assert_eq!(r.state(), RailState::Idle);
        assert!(r.controller().position_mm().is_some());
    }
}
