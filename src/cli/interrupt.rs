//! Ctrl-C for long commands: the process's SIGINT handler only raises a flag, and a command
//! that can stop cleanly (`railcal capture`) polls it. Commands that do not poll keep the
//! default behaviour of dying at once, which is right for them (they write files
//! atomically), so the handler is installed only by the process's own `main`, never by
//! in-process callers of [`super::run`] such as the tests.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Raised by the handler.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);
/// How many commands are polling the flag; with none, Ctrl-C ends the process at once.
static POLLERS: AtomicUsize = AtomicUsize::new(0);
/// Whether the handler is installed (only once per process).
static INSTALLED: OnceLock<bool> = OnceLock::new();

/// Installs the SIGINT handler (idempotent). While no command polls, a Ctrl-C exits with
/// 130 at once, as without a handler.
pub fn install() {
    INSTALLED.get_or_init(|| {
        ctrlc::set_handler(|| {
            if POLLERS.load(Ordering::SeqCst) == 0 {
                std::process::exit(130);
            }
            INTERRUPTED.store(true, Ordering::SeqCst);
        })
        .is_ok()
    });
}

/// A command's claim on Ctrl-C: while it lives, Ctrl-C raises [`Watch::interrupted`]
/// instead of ending the process.
#[derive(Debug)]
pub struct Watch(());

impl Watch {
    /// Starts watching (clears an earlier interrupt).
    #[must_use]
    pub fn start() -> Watch {
        INTERRUPTED.store(false, Ordering::SeqCst);
        POLLERS.fetch_add(1, Ordering::SeqCst);
        Watch(())
    }

    /// Whether Ctrl-C was pressed since [`Watch::start`].
    #[must_use]
    pub fn interrupted(&self) -> bool {
        INTERRUPTED.load(Ordering::SeqCst)
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        POLLERS.fetch_sub(1, Ordering::SeqCst);
    }
}
