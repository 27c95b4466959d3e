//! Background jobs for the workbench: a closure on its own named thread that reports
//! progress and one result over a channel, with a cancel flag. The UI polls every frame
//! and never waits.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::time::Instant;

use crate::device::source::Waker;

/// What a running job sends back.
enum Message<P, T> {
    Progress(P),
    Done(T),
}

/// Hands progress to the UI (dropped when the UI is behind: progress is for display).
pub struct Reporter<P> {
    tx: SyncSender<Message<P, ()>>,
    waker: Waker,
}

impl<P> Reporter<P> {
    /// Sends `p` if the UI has room for it.
    pub fn report(&self, p: P) {
        if self.tx.try_send(Message::Progress(p)).is_ok() {
            (self.waker)();
        }
    }
}

/// A job running on its own thread.
pub struct Job<P, T> {
    progress_rx: Receiver<Message<P, ()>>,
    result_rx: Receiver<Message<(), T>>,
    cancel: Arc<AtomicBool>,
    started: Instant,
    done: bool,
}

impl<P, T> std::fmt::Debug for Job<P, T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Job")
            .field("elapsed", &self.started.elapsed())
            .field("done", &self.done)
            .finish_non_exhaustive()
    }
}

impl<P: Send + 'static, T: Send + 'static> Job<P, T> {
    /// Starts `work` on a thread called `name`; `waker` is called after every message.
    ///
    /// # Errors
    /// The OS refused a thread.
    pub fn spawn(
        name: &str,
        waker: Waker,
        work: impl FnOnce(&Reporter<P>, &Arc<AtomicBool>) -> T + Send + 'static,
    ) -> std::io::Result<Self> {
        let (ptx, progress_rx) = sync_channel(256);
        let (rtx, result_rx) = sync_channel(1);
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&cancel);
        std::thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || {
                let reporter = Reporter {
                    tx: ptx,
                    waker: Arc::clone(&waker),
                };
                let result = work(&reporter, &flag);
                rtx.send(Message::Done(result)).ok();
                waker();
            })?;
        Ok(Self {
            progress_rx,
            result_rx,
            cancel,
            started: Instant::now(),
            done: false,
        })
    }
}

impl<P, T> Job<P, T> {
    /// Progress received since the last call.
    pub fn progress(&self) -> Vec<P> {
        let mut out = Vec::new();
        while let Ok(Message::Progress(p)) = self.progress_rx.try_recv() {
            out.push(p);
        }
        out
    }

    /// The result, once, when the job has finished. A job whose thread died without a
    /// result yields `None` and [`Job::is_finished`] turns true.
    pub fn result(&mut self) -> Option<T> {
        if self.done {
            return None;
        }
        match self.result_rx.try_recv() {
            Ok(Message::Done(t)) => {
                self.done = true;
                Some(t)
            }
            Ok(Message::Progress(())) | Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                self.done = true;
                None
            }
        }
    }

    /// Whether the job is over: its result was taken, or its thread died without one.
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.done
    }

    /// Asks the job to stop early (it checks the flag when it can).
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
    }

    /// Whether cancellation was asked for.
    #[must_use]
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }

    /// Seconds since the job started.
    #[must_use]
    pub fn elapsed_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

impl<P, T> Drop for Job<P, T> {
    /// A dropped job is cancelled; its thread finishes on its own (never joined here, so
    /// dropping never blocks a frame).
    fn drop(&mut self) {
        self.cancel();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::source::no_waker;
    use std::time::Duration;

    fn wait<P, T>(job: &mut Job<P, T>) -> T {
        let start = Instant::now();
        loop {
            if let Some(t) = job.result() {
                return t;
            }
            assert!(start.elapsed() < Duration::from_secs(10), "job hung");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    #[test]
    fn a_job_reports_progress_then_its_result_once() {
        let mut job = Job::spawn("test", no_waker(), |r: &Reporter<u32>, _| {
            for i in 0..3 {
                r.report(i);
            }
            7
        })
        .expect("spawn");
        assert_eq!(wait(&mut job), 7);
        assert_eq!(job.progress(), vec![0, 1, 2]);
        assert_eq!(job.result(), None);
        assert!(job.is_finished());
    }

    #[test]
    fn cancel_reaches_the_job() {
        let mut job = Job::spawn("test", no_waker(), |_: &Reporter<()>, c| {
            while !c.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(1));
            }
            "stopped"
        })
        .expect("spawn");
        job.cancel();
        assert_eq!(wait(&mut job), "stopped");
    }
}
