//! The console of the long-running commands (`tdyn run`, `tdyn record`, `tdyn sweep`): one
//! progress line, drawn only when stderr is a terminal (indicatif), with every log line (this
//! process's and the children's) printed above it. Piped or redirected, there is no progress
//! line and no carriage return: only whole lines.
//!
//! One progress line at a time per process; [`Progress::start`] makes it the one that
//! [`line`] and the log writer ([`init_logging`]) print above.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The progress line in use, if any (what log lines must print above).
static ACTIVE: Mutex<Option<ProgressBar>> = Mutex::new(None);

fn active() -> Option<ProgressBar> {
    ACTIVE.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// Prints one line to stderr, above the progress line when there is one.
pub fn line(text: &str) {
    match active() {
        Some(bar) => bar.suspend(|| eprintln!("{text}")),
        None => eprintln!("{text}"),
    }
}

/// Whether a progress line is drawn for a command given `quiet`: never with `--quiet`, never
/// when stderr is not a terminal.
pub fn shows_progress(quiet: bool) -> bool {
    !quiet && std::io::stderr().is_terminal()
}

/// The progress line of one command.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    /// Starts the progress line (nothing is drawn with `quiet` or off a terminal).
    pub fn start(quiet: bool) -> Progress {
        if !shows_progress(quiet) {
            return Progress { bar: None };
        }
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr_with_hz(4));
        bar.set_style(
            ProgressStyle::with_template("  {spinner} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        *ACTIVE.lock().unwrap_or_else(|p| p.into_inner()) = Some(bar.clone());
        Progress { bar: Some(bar) }
    }

    /// Whether the line is drawn (so that the text is worth formatting).
    pub fn shown(&self) -> bool {
        self.bar.is_some()
    }

    /// Sets the text of the line; `text` is called only when the line is drawn.
    pub fn set(&self, text: impl FnOnce() -> String) {
        if let Some(bar) = &self.bar {
            bar.set_message(text());
            bar.tick();
        }
    }

    /// Removes the line (the log lines go straight to stderr again).
    pub fn finish(self) {}
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
            let mut a = ACTIVE.lock().unwrap_or_else(|p| p.into_inner());
            *a = None;
        }
    }
}

/// The log writer: whole log lines, printed above the progress line when one is drawn.
#[derive(Debug, Default)]
pub struct LogWriter {
    buf: Vec<u8>,
}

impl Write for LogWriter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        // tracing writes one event per writer: print it in one piece.
        let buf = std::mem::take(&mut self.buf);
        let out = || {
            let _ = std::io::stderr().write_all(&buf);
        };
        match active() {
            Some(bar) => bar.suspend(out),
            None => out(),
        }
    }
}

/// Logging as `tdyn_rt::process::init_logging` sets it up ($RUST_LOG, default `info`), but
/// through [`LogWriter`]; `quiet` makes the default `warn`.
pub fn init_logging(quiet: bool) {
    let default = if quiet { "warn" } else { "info" };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| default.into()),
        )
        .with_target(false)
        // Colour only on a terminal: piped logs stay plain text.
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(LogWriter::default)
        .init();
}

/// The `RUST_LOG` to give the children of a command: the user's own, else `warn` for a
/// `--quiet` one (none: their default, `info`).
pub fn child_log_filter(quiet: bool) -> Option<String> {
    match std::env::var("RUST_LOG") {
        Ok(v) => Some(v),
        Err(_) if quiet => Some("warn".into()),
        Err(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_a_terminal_there_is_no_progress_line() {
        // cargo test captures stderr: not a terminal.
        if std::io::stderr().is_terminal() {
            return;
        }
        let p = Progress::start(false);
        assert!(!p.shown());
        let mut formatted = false;
        p.set(|| {
            formatted = true;
            String::new()
        });
        assert!(!formatted, "nothing is formatted for a line not drawn");
        assert!(!Progress::start(true).shown());
    }
}
