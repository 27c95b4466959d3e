//! The library's state words as the workbench shows them, in the interface's language.
//!
//! The library names its states in English for logs and the command line
//! ([`RailState::as_str`], [`Phase::as_str`], [`Termination`]'s `Display`); the workbench
//! shows them through the catalogue instead.

use crate::device::rail::RailState;
use crate::device::sequencer::Phase;
use crate::i18n::tr;
use crate::solver::solution::{Convergence, Termination};

/// What the rail is doing, in a word or two.
#[must_use]
pub fn rail_state(state: RailState) -> &'static str {
    match state {
        RailState::Disconnected => tr!("disconnected"),
        RailState::Connecting => tr!("connecting"),
        RailState::Homing => tr!("homing"),
        RailState::Idle => tr!("idle"),
        RailState::Moving => tr!("moving"),
        RailState::Hold => tr!("hold"),
        RailState::Alarm => tr!("alarm"),
    }
}

/// What the capture is doing.
#[must_use]
pub fn phase(phase: Phase) -> &'static str {
    match phase {
        Phase::Moving => tr!("moving"),
        Phase::Settling => tr!("settling"),
        Phase::Capturing => tr!("capturing"),
        Phase::Paused => tr!("paused"),
        Phase::Done => tr!("done"),
    }
}

/// Why the solver stopped.
#[must_use]
pub fn termination(t: &Termination) -> &'static str {
    match t {
        Termination::Converged { criterion } => match criterion {
            Convergence::StepSize => tr!("converged: step below tolerance"),
            Convergence::CostChange => tr!("converged: cost no longer falling"),
            Convergence::Gradient => tr!("converged: gradient below tolerance"),
            Convergence::NoFurtherDecrease => tr!("converged: no step lowers the cost"),
        },
        Termination::MaxIterations => tr!("stopped at the iteration limit, not converged"),
        Termination::Cancelled => tr!("cancelled"),
    }
}
