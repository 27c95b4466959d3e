//! Background jobs for the workbench, all in one shape: a [`JobSlot`] is Idle, Running,
//! Done or Died, and counts its starts (its generation). A job is a closure on its own
//! named thread that reports progress and one result over channels, with a cancel flag;
//! the UI polls every frame and never waits. A job that panics is caught on its thread
//! and its message lands in the slot (`Died`), so a dead worker never leaves a button
//! grey or the app repainting for good.

use crate::i18n::tr;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::device::source::Waker;

/// Hands progress to the UI (dropped when the UI is behind: progress is for display).
pub struct Reporter<P> {
    tx: SyncSender<P>,
    waker: Waker,
}

impl<P> Reporter<P> {
    /// Sends `p` if the UI has room for it.
    pub fn report(&self, p: P) {
        if self.tx.try_send(p).is_ok() {
            (self.waker)();
        }
    }
}

/// Starts the workbench's jobs: the waker they call, and (for tests) a job to fail.
#[derive(Clone)]
pub struct Spawner {
    waker: Waker,
    fail_next: Arc<Mutex<Option<String>>>,
}

impl Spawner {
    /// Jobs that call `waker` after every message.
    #[must_use]
    pub fn new(waker: Waker) -> Self {
        Self {
            waker,
            fail_next: Arc::new(Mutex::new(None)),
        }
    }

    /// The waker the jobs call.
    #[must_use]
    pub fn waker(&self) -> &Waker {
        &self.waker
    }

    /// Makes the next job called `name` panic on its thread instead of working: the way
    /// tests check that a dead worker shows in its slot and gives its button back.
    pub fn panic_next(&self, name: &str) {
        if let Ok(mut f) = self.fail_next.lock() {
            *f = Some(name.to_owned());
        }
    }

    /// Whether the next job called `name` is to panic (and clears the request).
    fn take_panic(&self, name: &str) -> bool {
        let Ok(mut f) = self.fail_next.lock() else {
            return false;
        };
        if f.as_deref() == Some(name) {
            *f = None;
            true
        } else {
            false
        }
    }
}

/// Where a slot's job is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobStatus {
    /// Never started, or cleared.
    Idle,
    /// Working on its thread.
    Running,
    /// Finished; its result was handed out by [`JobSlot::poll`].
    Done,
    /// The thread panicked or ended without a result (the message says why).
    Died(String),
}

/// A job running on its own thread.
struct Job<P, T> {
    progress_rx: Receiver<P>,
    result_rx: Receiver<Result<T, String>>,
    cancel: Arc<AtomicBool>,
    started: Instant,
}

impl<P, T> Drop for Job<P, T> {
    /// A dropped job is cancelled; its thread finishes on its own (never joined here, so
    /// dropping never blocks a frame).
    fn drop(&mut self) {
        self.cancel.store(true, Ordering::SeqCst);
    }
}

/// The text of a panic's payload.
fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| tr!("no message").into())
}

/// One background job of the UI, restartable: Idle, Running, Done or Died.
pub struct JobSlot<T, P = ()> {
    name: &'static str,
    job: Option<Job<P, T>>,
    status: JobStatus,
    generation: u64,
}

impl<T, P> std::fmt::Debug for JobSlot<T, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobSlot")
            .field("name", &self.name)
            .field("status", &self.status)
            .field("generation", &self.generation)
            .finish_non_exhaustive()
    }
}

impl<T: Send + 'static, P: Send + 'static> JobSlot<T, P> {
    /// Starts `work` on a thread called `name` (cancelling a job still running here, whose result is then never
    /// seen) and returns the new generation.
    ///
    /// # Errors
    /// The OS refused a thread; the slot is then `Died` with the same message.
    pub fn start(
        &mut self,
        spawner: &Spawner,
        name: &'static str,
        work: impl FnOnce(&Reporter<P>, &Arc<AtomicBool>) -> T + Send + 'static,
    ) -> Result<u64, String> {
        self.job = None;
        self.name = name;
        self.generation += 1;
        let (ptx, progress_rx) = sync_channel(256);
        let (rtx, result_rx) = sync_channel(1);
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&cancel);
        let waker = Arc::clone(&spawner.waker);
        let fail = spawner.take_panic(name);
        // What the job says (errors, diagnostics, a report) is in the interface's language.
        let language = crate::i18n::language();
        let spawned = std::thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || {
                crate::i18n::set_language(language);
                let reporter = Reporter {
                    tx: ptx,
                    waker: Arc::clone(&waker),
                };
                let result = catch_unwind(AssertUnwindSafe(|| {
                    assert!(!fail, "{name}: a test asked this job to panic");
                    work(&reporter, &flag)
                }))
                .map_err(|p| panic_text(p.as_ref()));
                // The UI may have dropped the slot: nobody to tell then.
                rtx.send(result).ok();
                waker();
            });
        match spawned {
            Ok(_) => {
                self.job = Some(Job {
                    progress_rx,
                    result_rx,
                    cancel,
                    started: Instant::now(),
                });
                self.status = JobStatus::Running;
                Ok(self.generation)
            }
            Err(e) => {
                let text = tr!("cannot start the {name} thread: {e}");
                self.status = JobStatus::Died(text.clone());
                Err(text)
            }
        }
    }
}

impl<T, P> Default for JobSlot<T, P> {
    fn default() -> Self {
        Self {
            name: tr!("background"),
            job: None,
            status: JobStatus::Idle,
            generation: 0,
        }
    }
}

impl<T, P> JobSlot<T, P> {
    /// An idle slot.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes in what the job has sent: its result, once, when it is done (`Some(Ok)`), or
    /// why it died, once (`Some(Err)`; the slot keeps the message).
    pub fn poll(&mut self) -> Option<Result<T, String>> {
        let job = self.job.as_ref()?;
        let outcome = match job.result_rx.try_recv() {
            Ok(Ok(t)) => Ok(t),
            Ok(Err(panic)) => Err(tr!("the {} thread failed: {panic}", self.name)),
            Err(TryRecvError::Empty) => return None,
            Err(TryRecvError::Disconnected) => {
                Err(tr!("the {} thread ended without a result", self.name))
            }
        };
        self.job = None;
        self.status = match &outcome {
            Ok(_) => JobStatus::Done,
            Err(e) => JobStatus::Died(e.clone()),
        };
        Some(outcome)
    }

    /// Progress received since the last call.
    pub fn progress(&self) -> Vec<P> {
        self.job
            .as_ref()
            .map(|j| j.progress_rx.try_iter().collect())
            .unwrap_or_default()
    }

    /// Cancels a running job (its result is never seen) and makes the slot Idle.
    pub fn clear(&mut self) {
        if self.job.take().is_some() {
            self.generation += 1;
        }
        self.status = JobStatus::Idle;
    }

    /// Whether a job is running.
    #[must_use]
    pub fn is_running(&self) -> bool {
        self.job.is_some()
    }

    /// Where the slot is.
    #[must_use]
    pub fn status(&self) -> &JobStatus {
        &self.status
    }

    /// Why the last job died, if it did.
    #[must_use]
    pub fn died(&self) -> Option<&str> {
        match &self.status {
            JobStatus::Died(e) => Some(e),
            _ => None,
        }
    }

    /// How many jobs were started or cancelled here: tags the current one.
    #[must_use]
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Seconds since the running job started.
    #[must_use]
    pub fn elapsed_s(&self) -> Option<f64> {
        self.job.as_ref().map(|j| j.started.elapsed().as_secs_f64())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::source::no_waker;
    use std::time::Duration;

    fn wait<T, P>(slot: &mut JobSlot<T, P>) -> Result<T, String> {
        let start = Instant::now();
        loop {
            if let Some(t) = slot.poll() {
                return t;
            }
            assert!(start.elapsed() < Duration::from_secs(10), "job hung");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    #[test]
    fn a_job_reports_progress_then_its_result_once() {
        let mut slot = JobSlot::new();
        slot.start(&Spawner::new(no_waker()), "test", |r: &Reporter<u32>, _| {
            for i in 0..3 {
                r.report(i);
            }
            7
        })
        .expect("spawn");
        assert_eq!(slot.status(), &JobStatus::Running);
        let progress = {
            // Progress arrives before the result.
            let start = Instant::now();
            let mut got = Vec::new();
            while got.len() < 3 && start.elapsed() < Duration::from_secs(10) {
                got.extend(slot.progress());
            }
            got
        };
        assert_eq!(progress, vec![0, 1, 2]);
        assert_eq!(wait(&mut slot), Ok(7));
        assert_eq!(slot.poll(), None);
        assert_eq!(slot.status(), &JobStatus::Done);
        assert!(!slot.is_running());
    }

    #[test]
    fn cancel_reaches_the_job_and_a_restart_drops_the_old_result() {
        let spawner = Spawner::new(no_waker());
        let mut slot = JobSlot::new();
        let (tx, rx) = sync_channel(1);
        slot.start(&spawner, "test", move |_: &Reporter<()>, c| {
            while !c.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(1));
            }
            tx.send(()).ok();
            "first"
        })
        .expect("spawn");
        let g1 = slot.generation();
        let g2 = slot
            .start(&spawner, "test", |_, _| "second")
            .expect("spawn");
        assert!(g2 > g1);
        rx.recv_timeout(Duration::from_secs(10))
            .expect("the first job saw its cancel flag");
        assert_eq!(wait(&mut slot), Ok("second"));
    }

    #[test]
    fn a_panicking_job_dies_with_its_message_and_the_slot_can_start_again() {
        let spawner = Spawner::new(no_waker());
        let mut slot: JobSlot<u32> = JobSlot::new();
        slot.start(&spawner, "test", |_, _| panic!("boom at stop 3"))
            .expect("spawn");
        let err = wait(&mut slot).expect_err("the job died");
        assert!(err.contains("boom at stop 3"), "{err}");
        assert!(slot.died().is_some_and(|e| e.contains("boom")));
        assert!(!slot.is_running());
        slot.start(&spawner, "test", |_, _| 5).expect("spawn");
        assert_eq!(wait(&mut slot), Ok(5));
    }

    #[test]
    fn a_job_asked_to_panic_dies_once() {
        let spawner = Spawner::new(no_waker());
        spawner.panic_next("test");
        let mut slot: JobSlot<u32> = JobSlot::new();
        slot.start(&spawner, "test", |_, _| 1).expect("spawn");
        assert!(wait(&mut slot).is_err());
        slot.start(&spawner, "test", |_, _| 2).expect("spawn");
        assert_eq!(wait(&mut slot), Ok(2));
    }
}
