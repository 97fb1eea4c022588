//! Logging to stderr (env_logger) that cooperates with the progress bar: while a bar is shown,
//! each log line is printed with the bar suspended, so lines never tear the bar.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use log::{LevelFilter, Log, Metadata, Record};
use std::io::IsTerminal;
use std::sync::Mutex;

/// The progress bar currently shown, if any.
static BAR: Mutex<Option<ProgressBar>> = Mutex::new(None);

struct BarLogger {
    inner: env_logger::Logger,
}

impl Log for BarLogger {
    fn enabled(&self, m: &Metadata) -> bool {
        self.inner.enabled(m)
    }

    fn log(&self, record: &Record) {
        if !self.inner.matches(record) {
            return;
        }
        let bar = BAR.lock().ok().and_then(|b| b.clone());
        match bar {
            Some(b) if !b.is_hidden() => b.suspend(|| self.inner.log(record)),
            _ => self.inner.log(record),
        }
    }

    fn flush(&self) {
        self.inner.flush();
    }
}

/// Installs the logger: default level warn, `-v` info, `-vv` debug, `-vvv` trace, `-q` error;
/// without `-v`/`-q`, `RUST_LOG` is honoured.
pub(crate) fn init(verbose: u8, quiet: bool) {
    let mut b = env_logger::Builder::new();
    let level = match (quiet, verbose) {
        (true, _) => LevelFilter::Error,
        (false, 0) => LevelFilter::Warn,
        (false, 1) => LevelFilter::Info,
        (false, 2) => LevelFilter::Debug,
        _ => LevelFilter::Trace,
    };
    b.filter_level(level);
    if !quiet && verbose == 0 {
        if let Ok(spec) = std::env::var("RUST_LOG") {
            b.parse_filters(&spec);
        }
    }
    b.format_target(false)
        .format_timestamp_secs()
        .target(env_logger::Target::Stderr);
    let inner = b.build();
    let max = inner.filter();
    if log::set_boxed_logger(Box::new(BarLogger { inner })).is_ok() {
        log::set_max_level(max);
    }
}

/// A progress bar over `len` frames on stderr; hidden when stderr is not a terminal (render
/// farm logs) or when `quiet`.
pub(crate) fn progress(len: u64, quiet: bool) -> ProgressBar {
    let visible = !quiet && std::io::stderr().is_terminal();
    let target = if visible {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(Some(len), target);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30.cyan/blue}] {pos}/{len} frames, eta {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    if let Ok(mut b) = BAR.lock() {
        *b = Some(bar.clone());
    }
    bar
}

/// Removes the progress bar (clears it from the terminal).
pub(crate) fn clear_progress() {
    if let Some(b) = BAR.lock().ok().and_then(|mut b| b.take()) {
        b.finish_and_clear();
    }
}
