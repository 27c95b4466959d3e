//! [`ManualRail`]: the operator moves the carriage by hand and confirms (or types) where it
//! is at each stop. Same vocabulary as the GRBL rail, so the sequencer can drive either:
//! [`move_to`](RailLogic::move_to) emits [`RailEvent::AwaitingOperator`] and enters
//! [`RailState::Moving`]; [`ManualRail::confirm`] (the position the operator read off the
//! scale) completes it with [`RailEvent::MoveDone`].

use std::collections::VecDeque;

use super::{RailError, RailEvent, RailLogic, RailState, TravelLimits};

/// A rail moved by hand.
#[derive(Debug, Clone)]
pub struct ManualRail {
    limits: TravelLimits,
    state: RailState,
    position_mm: Option<f64>,
    target_mm: Option<f64>,
    events: VecDeque<RailEvent>,
}

impl ManualRail {
    /// A manual rail with `limits`; its position is unknown until the first confirmation.
    #[must_use]
    pub fn new(limits: TravelLimits) -> Self {
        let mut events = VecDeque::new();
        events.push_back(RailEvent::Connected {
            firmware: "manual rail (moved by the operator)".to_owned(),
        });
        events.push_back(RailEvent::State(RailState::Idle));
        Self {
            limits,
            state: RailState::Idle,
            position_mm: None,
            target_mm: None,
            events,
        }
    }

    /// The target the operator was asked for, while a move is pending.
    #[must_use]
    pub fn pending_target_mm(&self) -> Option<f64> {
        self.target_mm
    }

    /// The operator says the carriage is at `position_mm` (typed, or the target when they
    /// just press "done"). Completes a pending move with [`RailEvent::MoveDone`] carrying
    /// the confirmed position; without one it just records the position.
    ///
    /// # Errors
    /// [`RailError::InvalidTarget`] / [`RailError::OutOfTravel`] for a position that is not
    /// finite or outside the limits (the move stays pending, so the operator can retype).
    pub fn confirm(&mut self, position_mm: f64) -> Result<(), RailError> {
        self.limits.check(position_mm)?;
        self.position_mm = Some(position_mm);
        self.events.push_back(RailEvent::Position {
            position_mm,
            received_s: None,
        });
        if let Some(target_mm) = self.target_mm.take() {
            self.events.push_back(RailEvent::MoveDone {
                target_mm,
                position_mm,
            });
            self.set_state(RailState::Idle);
        }
        Ok(())
    }

    /// Confirms that the carriage is exactly at the pending target.
    ///
    /// # Errors
    /// [`RailError::Unsupported`] when no move is pending.
    pub fn confirm_at_target(&mut self) -> Result<(), RailError> {
        match self.target_mm {
            Some(t) => self.confirm(t),
            None => Err(RailError::Unsupported(
                "no move is waiting for confirmation",
            )),
        }
    }

    fn set_state(&mut self, s: RailState) {
        if s != self.state {
            self.state = s;
            self.events.push_back(RailEvent::State(s));
        }
    }
}

impl RailLogic for ManualRail {
    fn limits(&self) -> TravelLimits {
        self.limits
    }

    fn state(&self) -> RailState {
        self.state
    }

    fn position_mm(&self) -> Option<f64> {
        self.position_mm
    }

    /// Asks the operator to move to `target_mm` ([`RailEvent::AwaitingOperator`]).
    fn move_to(&mut self, target_mm: f64) -> Result<(), RailError> {
        self.limits.check(target_mm)?;
        if let Some(t) = self.target_mm {
            return Err(RailError::Busy {
                state: self.state,
                doing: format!("waiting for the operator to confirm {t} mm"),
            });
        }
        self.target_mm = Some(target_mm);
        self.set_state(RailState::Moving);
        self.events
            .push_back(RailEvent::AwaitingOperator { target_mm });
        Ok(())
    }

    /// Withdraws the pending request: the move fails with [`RailError::Cancelled`].
    fn stop_now(&mut self) {
        if let Some(target_mm) = self.target_mm.take() {
            self.events.push_back(RailEvent::MoveFailed {
                target_mm,
                error: RailError::Cancelled,
            });
            self.set_state(RailState::Idle);
        }
    }

    /// A manual rail has no hold: nothing to resume.
    fn resume(&mut self) -> Result<(), RailError> {
        Err(RailError::NotHeld { state: self.state })
    }

    fn home(&mut self) -> Result<(), RailError> {
        Err(RailError::Unsupported(
            "a manual rail has no homing: move it by hand and confirm the position",
        ))
    }

    fn next_event(&mut self) -> Option<RailEvent> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drain(r: &mut ManualRail) -> Vec<RailEvent> {
        std::iter::from_fn(|| r.next_event()).collect()
    }

    #[test]
    fn move_confirm_cycle() {
        let mut r = ManualRail::new(TravelLimits::new(0.0, 100.0).unwrap());
        drain(&mut r);
        assert_eq!(r.position_mm(), None);
        r.move_to(20.0).unwrap();
        assert_eq!(r.state(), RailState::Moving);
        assert_eq!(
            drain(&mut r),
            [
                RailEvent::State(RailState::Moving),
                RailEvent::AwaitingOperator { target_mm: 20.0 }
            ]
        );
        assert!(matches!(r.move_to(30.0), Err(RailError::Busy { .. })));
        assert!(matches!(
            r.confirm(150.0),
            Err(RailError::OutOfTravel { .. })
        ));
        assert_eq!(r.state(), RailState::Moving);
        r.confirm(20.4).unwrap();
        assert_eq!(r.state(), RailState::Idle);
        assert_eq!(r.position_mm(), Some(20.4));
        assert_eq!(
            drain(&mut r),
            [
                RailEvent::Position {
                    position_mm: 20.4,
                    received_s: None
                },
                RailEvent::MoveDone {
                    target_mm: 20.0,
                    position_mm: 20.4
                },
                RailEvent::State(RailState::Idle)
            ]
        );
    }

    #[test]
    fn refuses_out_of_travel_and_cancels() {
        let mut r = ManualRail::new(TravelLimits::new(0.0, 100.0).unwrap());
        drain(&mut r);
        assert!(matches!(
            r.move_to(-1.0),
            Err(RailError::OutOfTravel { .. })
        ));
        assert!(matches!(
            r.move_to(f64::NAN),
            Err(RailError::InvalidTarget { .. })
        ));
        assert!(drain(&mut r).is_empty());
        r.move_to(50.0).unwrap();
        r.stop_now();
        let ev = drain(&mut r);
        assert!(ev.contains(&RailEvent::MoveFailed {
            target_mm: 50.0,
            error: RailError::Cancelled
        }));
        assert_eq!(r.state(), RailState::Idle);
        assert!(r.confirm_at_target().is_err());
        assert!(r.home().is_err());
        assert!(r.resume().is_err());
        r.move_to(60.0).unwrap();
        r.confirm_at_target().unwrap();
        assert_eq!(r.position_mm(), Some(60.0));
    }
}
