//! The one worker-thread handle that every device thread sits behind ([`Worker`]): a
//! small bounded command channel in, a bounded event channel out, a cancel flag, and the
//! thread's join handle.
//!
//! - [`Worker::send`] never blocks: a full queue is reported ([`SendError::Full`]), never
//!   waited on, so the UI can call it in a frame. Worker threads that may wait (the capture
//!   sequencer driving the rail) use [`Worker::send_waiting`].
//! - Dropping a handle sets the cancel flag, closes the command channel and detaches the
//!   thread, which sees either within its poll interval and ends on its own: a drop never
//!   joins, so it never blocks a frame. Code off the UI thread that must know the thread
//!   is gone (the CLI, tests, giving devices back) calls [`Worker::shutdown`], which joins.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{
    Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError, sync_channel,
};
use std::thread::JoinHandle;
use std::time::Duration;

/// The worker thread's ends of the channels.
pub struct WorkerEnds<C, E> {
    /// Commands from the handle; disconnected once the handle is dropped.
    pub commands: Receiver<C>,
    /// Events to the handle.
    pub events: SyncSender<E>,
    /// Set when the handle is dropped or shut down.
    pub cancel: Arc<AtomicBool>,
}

/// Why a command was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// The queue is full (the thread is behind); nothing was queued.
    #[error("the {0} thread is busy (its command queue is full)")]
    Full(&'static str),
    /// The thread has ended.
    #[error("the {0} thread has ended")]
    Ended(&'static str),
}

/// A thread with a command channel, an event channel and a cancel flag; `R` is what the
/// thread gives back when it ends.
pub struct Worker<C, E, R = ()> {
    name: &'static str,
    cmd_tx: Option<SyncSender<C>>,
    event_rx: Receiver<E>,
    cancel: Arc<AtomicBool>,
    join: Option<JoinHandle<R>>,
}

impl<C, E, R> std::fmt::Debug for Worker<C, E, R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Worker")
            .field("name", &self.name)
            .field("running", &self.is_running())
            .finish_non_exhaustive()
    }
}

impl<C: Send + 'static, E: Send + 'static, R: Send + 'static> Worker<C, E, R> {
    /// Runs `body` on a thread called `name`, with room for `commands` queued commands and
    /// `events` undelivered events (each at least 1).
    ///
    /// # Errors
    /// The OS refused to start a thread.
    pub fn spawn(
        name: &'static str,
        commands: usize,
        events: usize,
        body: impl FnOnce(WorkerEnds<C, E>) -> R + Send + 'static,
    ) -> std::io::Result<Self> {
        let (cmd_tx, cmd_rx) = sync_channel(commands.max(1));
        let (event_tx, event_rx) = sync_channel(events.max(1));
        let cancel = Arc::new(AtomicBool::new(false));
        let ends = WorkerEnds {
            commands: cmd_rx,
            events: event_tx,
            cancel: Arc::clone(&cancel),
        };
        // What the thread reports in words is in the language of the thread that started it
        // (the workbench's, or the command line's English).
        let language = crate::i18n::language();
        let join = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                crate::i18n::set_language(language);
                body(ends)
            })?;
        Ok(Self {
            name,
            cmd_tx: Some(cmd_tx),
            event_rx,
            cancel,
            join: Some(join),
        })
    }
}

impl<C, E, R> Worker<C, E, R> {
    /// Queues a command without waiting.
    ///
    /// # Errors
    /// The queue is full, or the thread has ended.
    pub fn send(&self, cmd: C) -> Result<(), SendError> {
        let tx = self.cmd_tx.as_ref().ok_or(SendError::Ended(self.name))?;
        tx.try_send(cmd).map_err(|e| match e {
            TrySendError::Full(_) => SendError::Full(self.name),
            TrySendError::Disconnected(_) => SendError::Ended(self.name),
        })
    }

    /// Queues a command, waiting for room while the thread runs. Not for the UI thread.
    ///
    /// # Errors
    /// The thread has ended.
    pub fn send_waiting(&self, cmd: C) -> Result<(), SendError> {
        self.cmd_tx
            .as_ref()
            .ok_or(SendError::Ended(self.name))?
            .send(cmd)
            .map_err(|_| SendError::Ended(self.name))
    }

    /// The next event if one is waiting.
    ///
    /// # Errors
    /// [`TryRecvError::Empty`] when none is waiting, [`TryRecvError::Disconnected`] when
    /// the thread has ended and every event was read.
    pub fn try_recv(&self) -> Result<E, TryRecvError> {
        self.event_rx.try_recv()
    }

    /// The next event, waiting at most `timeout`.
    ///
    /// # Errors
    /// As [`Receiver::recv_timeout`].
    pub fn recv_timeout(&self, timeout: Duration) -> Result<E, RecvTimeoutError> {
        self.event_rx.recv_timeout(timeout)
    }

    /// Whether the thread is still running.
    #[must_use]
    pub fn is_running(&self) -> bool {
        self.join.as_ref().is_some_and(|j| !j.is_finished())
    }

    /// Asks the thread to stop (it checks the flag within its poll interval).
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
    }

    /// Stops the thread and waits for it: what it gave back, or `None` if it panicked.
    /// Blocks until the thread sees the cancel flag; call it from a worker thread, the CLI
    /// or a test, or once [`Worker::is_running`] is false.
    #[must_use]
    pub fn shutdown(mut self) -> Option<R> {
        self.stop();
        self.join.take().and_then(|j| j.join().ok())
    }

    fn stop(&mut self) {
        self.cancel();
        self.cmd_tx = None;
    }
}

impl<C, E, R> Drop for Worker<C, E, R> {
    /// Cancels and detaches: the thread ends on its own, and the drop never waits.
    fn drop(&mut self) {
        self.stop();
        self.join = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn echo(capacity: usize) -> Worker<u32, u32, u32> {
        Worker::spawn("echo", capacity, 4, |ends: WorkerEnds<u32, u32>| {
            let mut last = 0;
            while !ends.cancel.load(Ordering::SeqCst) {
                match ends.commands.recv_timeout(Duration::from_millis(5)) {
                    Ok(c) => {
                        last = c;
                        if ends.events.send(c * 2).is_err() {
                            break;
                        }
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            last
        })
        .expect("spawn")
    }

    #[test]
    fn commands_go_in_events_come_out_and_shutdown_gives_the_result() {
        let w = echo(4);
        w.send(3).expect("queued");
        assert_eq!(w.recv_timeout(Duration::from_secs(5)), Ok(6));
        assert_eq!(w.shutdown(), Some(3));
    }

    #[test]
    fn the_thread_speaks_the_language_of_the_thread_that_started_it() {
        use crate::i18n::{Language, language, with_language};
        for lang in Language::ALL {
            let w: Worker<(), (), Language> = with_language(lang, || {
                Worker::spawn("speaker", 1, 1, |_: WorkerEnds<(), ()>| language())
            })
            .expect("spawn");
            assert_eq!(w.shutdown(), Some(lang));
        }
    }

    #[test]
    fn a_full_queue_is_reported_not_waited_on() {
        // A thread that never reads its commands.
        let w: Worker<u32, (), ()> = Worker::spawn("deaf", 1, 1, |ends: WorkerEnds<u32, ()>| {
            while !ends.cancel.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(2));
            }
        })
        .expect("spawn");
        w.send(1).expect("room for one");
        let t0 = Instant::now();
        assert_eq!(w.send(2), Err(SendError::Full("deaf")));
        assert!(t0.elapsed() < Duration::from_millis(100));
        assert!(w.shutdown().is_some());
    }

    #[test]
    fn dropping_never_waits_and_the_thread_still_ends() {
        let (tx, rx) = sync_channel(1);
        let w: Worker<(), (), ()> = Worker::spawn("slow", 1, 1, move |ends: WorkerEnds<(), ()>| {
            while !ends.cancel.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(2));
            }
            // Slow to wind down: a joining drop would wait for this.
            std::thread::sleep(Duration::from_millis(300));
            tx.send(()).ok();
        })
        .expect("spawn");
        let t0 = Instant::now();
        drop(w);
        assert!(t0.elapsed() < Duration::from_millis(100));
        rx.recv_timeout(Duration::from_secs(5))
            .expect("the detached thread ended on its own");
    }

    #[test]
    fn sending_to_an_ended_thread_is_an_error() {
        let w: Worker<u32, (), ()> = Worker::spawn("brief", 1, 1, |_| {}).expect("spawn");
        let t0 = Instant::now();
        while w.is_running() {
            assert!(t0.elapsed() < Duration::from_secs(5));
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(w.send(1), Err(SendError::Ended("brief")));
    }
}
