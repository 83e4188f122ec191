//! Native work from Python: the GIL released, progress through a Python callback, Ctrl-C honoured.
//!
//! [`run`] moves the work to a scoped thread and keeps the calling (main) thread free to run Python's
//! signal handlers every [`POLL`]: a Ctrl-C there, or an exception raised by the callback, asks the work
//! to stop through [`Progress::stop_requested`]. The stages stop where what they wrote is consistent
//! (a database keeps its finished batches, training writes its checkpoint), and the exception is raised
//! once the work has returned, so that nothing runs on after the call.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use cairn_core::{Progress, Stage};
use pyo3::prelude::*;

/// How often the waiting thread runs Python's signal handlers.
const POLL: Duration = Duration::from_millis(50);

/// Progress forwarded to `callback(stage: str, done: int, total: int, message: str | None)`.
pub struct PyProgress {
    callback: Option<Py<PyAny>>,
    stage: Mutex<Stage>,
    total: AtomicU64,
    stop: AtomicBool,
    error: Mutex<Option<PyErr>>,
}

impl PyProgress {
    pub fn new(callback: Option<Py<PyAny>>) -> Self {
        Self {
            callback,
            stage: Mutex::new(Stage::Outputs),
            total: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            error: Mutex::new(None),
        }
    }

    fn stage(&self) -> Stage {
        *self.stage.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Keeps the first exception and asks the work to stop.
    fn fail(&self, err: PyErr) {
        let mut slot = self.error.lock().unwrap_or_else(|e| e.into_inner());
        if slot.is_none() {
            *slot = Some(err);
        }
        self.stop.store(true, Ordering::SeqCst);
    }

    fn call(&self, done: u64, message: Option<&str>) {
        let Some(callback) = &self.callback else {
            return;
        };
        if self.stop.load(Ordering::SeqCst) {
            return;
        }
        let stage = self.stage().name();
        let total = self.total.load(Ordering::Relaxed);
        Python::attach(|py| {
            if let Err(err) = callback.call1(py, (stage, done, total, message)) {
                self.fail(err);
            }
        });
    }

    fn take_error(&self) -> Option<PyErr> {
        self.error.lock().unwrap_or_else(|e| e.into_inner()).take()
    }
}

impl Progress for PyProgress {
    fn begin(&self, stage: Stage, total: u64) {
        *self.stage.lock().unwrap_or_else(|e| e.into_inner()) = stage;
        self.total.store(total, Ordering::Relaxed);
        self.call(0, None);
    }
    fn set_total(&self, total: u64) {
        self.total.store(total, Ordering::Relaxed);
    }
    fn advance_to(&self, done: u64) {
        self.call(done, None);
    }
    fn note(&self, message: &str) {
        self.call(u64::MAX, Some(message));
    }
    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

/// Runs `work` without the GIL on a worker thread while this thread watches for Ctrl-C; returns its
/// result, or the exception that stopped it (`KeyboardInterrupt`, or the callback's).
pub fn run<T: Send>(
    py: Python<'_>,
    callback: Option<Py<PyAny>>,
    work: impl FnOnce(&PyProgress) -> PyResult<T> + Send,
) -> PyResult<T> {
    let progress = PyProgress::new(callback);
    let outcome = py.detach(|| {
        std::thread::scope(|scope| {
            let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
            let progress = &progress;
            let worker = scope.spawn(move || {
                let result = work(progress);
                let _ = done_tx.send(());
                result
            });
            while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = done_rx.recv_timeout(POLL) {
                if !progress.stop_requested()
                    && let Err(err) = Python::attach(|py| py.check_signals())
                {
                    progress.fail(err);
                }
            }
            worker.join()
        })
    });
    let result = match outcome {
        Ok(result) => result,
        Err(panic) => std::panic::resume_unwind(panic),
    };
    match progress.take_error() {
        Some(err) => Err(err),
        None => result,
    }
}
