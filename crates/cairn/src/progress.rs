//! Progress drawing: the library reports through `cairn_core::Progress`; this draws a bar per stage with
//! its rate and ETA on a terminal (indicatif draws nothing when stderr is not one), and nothing with `-q`.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

use cairn_core::{Progress, Stage};
use indicatif::{ProgressBar, ProgressStyle};

/// Set by the first Ctrl-C: the running stage stops at its next consistent point.
static STOP: AtomicBool = AtomicBool::new(false);

/// The first Ctrl-C asks the running stage to stop where what it wrote is consistent
/// ([`Progress::stop_requested`]: a database keeps its finished batches, dense keeps its finished maps,
/// training writes its checkpoint); a second one ends the process at once. Exit status 130 either way.
pub fn stop_on_ctrl_c() {
    // Should the handler not install, Ctrl-C ends the process at once, as without it.
    let _ = ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        let _ = writeln!(
            LogWriter,
            "\nstopping at the next consistent point (Ctrl-C again to quit at once)"
        );
    });
}

/// Whether Ctrl-C asked the work to stop.
pub fn stop_was_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// The bar on screen, if any: log lines are printed above it instead of through it.
fn current() -> &'static Mutex<Option<ProgressBar>> {
    static CURRENT: OnceLock<Mutex<Option<ProgressBar>>> = OnceLock::new();
    CURRENT.get_or_init(|| Mutex::new(None))
}

/// Draws one bar per stage on stderr; `quiet` draws nothing. One at a time: a new stage replaces the
/// last one's bar.
pub struct Bars {
    quiet: bool,
}

impl Bars {
    pub fn new(quiet: bool) -> Self {
        Self { quiet }
    }

    fn with_bar(&self, f: impl FnOnce(&ProgressBar)) {
        if let Ok(guard) = current().lock()
            && let Some(bar) = guard.as_ref()
        {
            f(bar);
        }
    }
}

/// The log's writer: stderr, with the bar on screen lifted out of the way for each line.
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let bar = current().lock().ok().and_then(|g| g.clone());
        match bar {
            Some(bar) => bar.suspend(|| std::io::stderr().write_all(buf))?,
            None => std::io::stderr().write_all(buf)?,
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

impl Progress for Bars {
    fn begin(&self, stage: Stage, total: u64) {
        if self.quiet {
            return;
        }
        let bar = if total == 0 {
            let bar = ProgressBar::new_spinner();
            bar.set_style(
                ProgressStyle::with_template("{prefix:>13} {spinner} {elapsed_precise} {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_spinner()),
            );
            bar
        } else {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>13} {bar:30} {pos}/{len} {elapsed_precise} eta {eta} {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar
        };
        bar.set_prefix(stage.name());
        bar.enable_steady_tick(Duration::from_millis(200));
        if let Ok(mut guard) = current().lock()
            && let Some(old) = guard.replace(bar)
        {
            old.finish_and_clear();
        }
    }

    fn advance_to(&self, done: u64) {
        // Workers finish out of order: the bar only moves forward.
        self.with_bar(|bar| {
            if done > bar.position() {
                bar.set_position(done);
            }
        });
    }

    fn set_total(&self, total: u64) {
        self.with_bar(|bar| bar.set_length(total));
    }

    fn note(&self, message: &str) {
        self.with_bar(|bar| bar.set_message(message.to_string()));
    }

    fn end(&self) {
        if let Ok(mut guard) = current().lock()
            && let Some(bar) = guard.take()
        {
            bar.finish_and_clear();
        }
    }

    fn stop_requested(&self) -> bool {
        stop_was_requested()
    }
}
