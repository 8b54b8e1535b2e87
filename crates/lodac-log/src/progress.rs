//! Progress reporting for long loops (training steps, dataset generation, evaluation episodes).
//!
//! Why two modes: on a terminal a live bar with rate and ETA is the most useful thing; in a log file,
//! a CI job or under `nohup` a bar is a mess of carriage returns, and nobody is watching anyway. So
//! when stderr is not a terminal, or quiet mode is on (the CLI's `-q`, via [`set_quiet`]), no bar is
//! drawn; instead a `tracing::info!` line with position, rate and ETA is emitted every 10% of the
//! total or every [`log_interval`] (30 s unless set), whichever comes first.
//!
//! While a bar is visible, other output to stderr garbles it; wrap such prints in
//! [`Progress::suspend`].

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Default interval between log lines in log mode when 10% steps are slower than this.
pub const LOG_INTERVAL: Duration = Duration::from_secs(30);

static QUIET: AtomicBool = AtomicBool::new(false);
static LOG_INTERVAL_MS: AtomicU64 = AtomicU64::new(30_000);

/// Set the interval between log lines in log mode for the whole process (config key
/// `log.progress_interval_secs`).
pub fn set_log_interval(interval: Duration) {
    LOG_INTERVAL_MS.store(interval.as_millis().max(1) as u64, Ordering::Relaxed);
}

/// The interval between log lines in log mode (see [`set_log_interval`]).
pub fn log_interval() -> Duration {
    Duration::from_millis(LOG_INTERVAL_MS.load(Ordering::Relaxed))
}

/// Turn quiet mode on or off for the whole process: no progress bars, log lines only.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// Whether quiet mode is on (see [`set_quiet`]).
pub fn is_quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// How a [`Progress`] reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProgressMode {
    /// A live `indicatif` bar on stderr.
    Bar,
    /// Periodic `tracing::info!` lines.
    Log,
}

impl ProgressMode {
    /// [`ProgressMode::Bar`] if stderr is a terminal and quiet mode is off, else [`ProgressMode::Log`].
    pub fn detect() -> Self {
        if !is_quiet() && std::io::stderr().is_terminal() {
            Self::Bar
        } else {
            Self::Log
        }
    }
}

/// State of log mode.
struct LogState {
    label: String,
    total: u64,
    pos: u64,
    /// The position this process started from ([`Progress::resume_at`]): rates and the ETA count the
    /// items done since, not the ones a resumed run's earlier processes did.
    first: u64,
    message: String,
    start: Instant,
    last_log: Instant,
    /// Tenths of `total` already reported.
    last_decile: u64,
    lines: u64,
}

impl LogState {
    fn maybe_log(&mut self) {
        let decile = (self.pos.min(self.total) * 10)
            .checked_div(self.total)
            .unwrap_or(0);
        let now = Instant::now();
        if decile > self.last_decile || now.duration_since(self.last_log) >= log_interval() {
            self.last_decile = decile;
            self.log(now, false);
        }
    }

    /// Items per second over `elapsed`, counting only this process's items.
    fn rate(&self, elapsed: Duration) -> f64 {
        if elapsed.as_secs_f64() > 0.0 {
            self.pos.saturating_sub(self.first) as f64 / elapsed.as_secs_f64()
        } else {
            0.0
        }
    }

    fn log(&mut self, now: Instant, done: bool) {
        self.last_log = now;
        self.lines += 1;
        let elapsed = now.duration_since(self.start);
        let rate = self.rate(elapsed);
        let msg = if self.message.is_empty() {
            String::new()
        } else {
            format!(" | {}", self.message)
        };
        let label = &self.label;
        let pos = self.pos;
        if done {
            let this_run = if self.first > 0 {
                format!(" ({} this run)", pos.saturating_sub(self.first))
            } else {
                String::new()
            };
            tracing::info!(
                "{label}: done, {pos}{this_run} in {} ({rate:.1}/s){msg}",
                format_duration(elapsed)
            );
        } else if self.total > 0 {
            let total = self.total;
            let pct = 100.0 * pos as f64 / total as f64;
            let eta = if rate > 0.0 {
                format_duration(Duration::from_secs_f64(
                    total.saturating_sub(pos) as f64 / rate,
                ))
            } else {
                "?".to_owned()
            };
            tracing::info!(
                "{label}: {pos}/{total} ({pct:.0}%), {rate:.1}/s, elapsed {}, ETA {eta}{msg}",
                format_duration(elapsed)
            );
        } else {
            tracing::info!(
                "{label}: {pos}, {rate:.1}/s, elapsed {}{msg}",
                format_duration(elapsed)
            );
        }
    }
}

enum Inner {
    Bar(ProgressBar),
    Log(LogState),
}

/// A progress reporter for a loop of `total` items (0: unknown total, shown as a spinner/count).
///
/// ```no_run
/// let mut p = lodac_log::Progress::new(1000, "train");
/// for step in 0..1000 {
///     p.inc(1);
///     if step % 100 == 0 {
///         p.set_message(format!("loss {:.3}", 0.5));
///     }
/// }
/// p.finish();
/// ```
pub struct Progress {
    inner: Inner,
    finished: bool,
}

impl Progress {
    /// A progress reporter in the mode given by [`ProgressMode::detect`].
    pub fn new(total: u64, label: impl Into<String>) -> Self {
        Self::with_mode(total, label, ProgressMode::detect())
    }

    /// A progress reporter in an explicit mode.
    pub fn with_mode(total: u64, label: impl Into<String>, mode: ProgressMode) -> Self {
        let label = label.into();
        let inner = match mode {
            ProgressMode::Bar => {
                let (bar, template) = if total > 0 {
                    (
                        ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr()),
                        "{prefix} [{elapsed_precise}] {wide_bar} {human_pos}/{human_len} \
                         {per_sec} ETA {eta} {msg}",
                    )
                } else {
                    (
                        ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr()),
                        "{spinner} {prefix} [{elapsed_precise}] {human_pos} {per_sec} {msg}",
                    )
                };
                if let Ok(style) = ProgressStyle::with_template(template) {
                    bar.set_style(style);
                }
                bar.set_prefix(label);
                bar.enable_steady_tick(Duration::from_millis(250));
                Inner::Bar(bar)
            }
            ProgressMode::Log => {
                let now = Instant::now();
                Inner::Log(LogState {
                    label,
                    total,
                    pos: 0,
                    first: 0,
                    message: String::new(),
                    start: now,
                    last_log: now,
                    last_decile: 0,
                    lines: 0,
                })
            }
        };
        Progress {
            inner,
            finished: false,
        }
    }

    /// The mode of this reporter.
    pub fn mode(&self) -> ProgressMode {
        match self.inner {
            Inner::Bar(_) => ProgressMode::Bar,
            Inner::Log(_) => ProgressMode::Log,
        }
    }

    /// Advance by `n` items.
    pub fn inc(&mut self, n: u64) {
        match &mut self.inner {
            Inner::Bar(bar) => bar.inc(n),
            Inner::Log(state) => {
                state.pos = state.pos.saturating_add(n);
                state.maybe_log();
            }
        }
    }

    /// Set the position, reported as [`Progress::inc`] reports (a loop that counts its own steps).
    /// A resumed run's jump to its first step is [`Progress::resume_at`].
    pub fn set_position(&mut self, pos: u64) {
        match &mut self.inner {
            Inner::Bar(bar) => bar.set_position(pos),
            Inner::Log(state) => {
                state.pos = pos;
                state.maybe_log();
            }
        }
    }

    /// Start at `pos`, the step a resumed run continues from: the position jumps there, and the rate,
    /// the ETA and the final line count only the items this process does.
    pub fn resume_at(&mut self, pos: u64) {
        match &mut self.inner {
            // A forced tick records the jump, then the rate estimator forgets it.
            Inner::Bar(bar) => {
                bar.set_position(pos);
                bar.tick();
                bar.reset_eta();
            }
            Inner::Log(state) => {
                state.pos = pos;
                state.first = pos;
                state.start = Instant::now();
                // The deciles the jump skipped are not progress (a resume at 60% is not reported).
                state.last_decile = (pos.min(state.total) * 10)
                    .checked_div(state.total)
                    .unwrap_or(0);
            }
        }
    }

    /// The current position.
    pub fn position(&self) -> u64 {
        match &self.inner {
            Inner::Bar(bar) => bar.position(),
            Inner::Log(state) => state.pos,
        }
    }

    /// Set the message shown after the bar (or at the end of log lines), e.g. current losses.
    pub fn set_message(&mut self, message: impl Into<String>) {
        match &mut self.inner {
            Inner::Bar(bar) => bar.set_message(message.into()),
            Inner::Log(state) => state.message = message.into(),
        }
    }

    /// Run `f` with the bar hidden, so that its output to stderr is not garbled.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.inner {
            Inner::Bar(bar) => bar.suspend(f),
            Inner::Log(_) => f(),
        }
    }

    /// Finish: the bar stays visible at its current position; log mode emits a final line with the
    /// elapsed time and mean rate. Calling it again does nothing.
    pub fn finish(&mut self) {
        if std::mem::replace(&mut self.finished, true) {
            return;
        }
        match &mut self.inner {
            // `abandon`, not `finish`: keep the real position if the loop ended early.
            Inner::Bar(bar) => bar.abandon(),
            Inner::Log(state) => state.log(Instant::now(), true),
        }
    }

    /// Number of log lines emitted so far (log mode; 0 for a bar).
    pub fn lines_logged(&self) -> u64 {
        match &self.inner {
            Inner::Bar(_) => 0,
            Inner::Log(state) => state.lines,
        }
    }
}

/// Format a duration as `h:mm:ss` (or `m:ss` under an hour).
pub fn format_duration(d: Duration) -> String {
    let s = d.as_secs();
    let (h, m, s) = (s / 3600, (s / 60) % 60, s % 60);
    if h > 0 {
        format!("{h}:{m:02}:{s:02}")
    } else {
        format!("{m}:{s:02}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_mode_reports_every_tenth_and_does_not_panic() {
        let mut p = Progress::with_mode(1000, "test", ProgressMode::Log);
        assert_eq!(p.mode(), ProgressMode::Log);
        for i in 0..1000 {
            p.inc(1);
            if i % 100 == 0 {
                p.set_message(format!("loss {:.3}", 1.0 / (i + 1) as f64));
            }
        }
        assert_eq!(p.position(), 1000);
        assert_eq!(p.lines_logged(), 10);
        p.inc(5); // past the end: no panic, no extra decile
        assert_eq!(p.lines_logged(), 10);
        p.finish();
        p.finish();
        assert_eq!(p.lines_logged(), 11);
    }

    #[test]
    fn unknown_total_and_resume_position() {
        let mut p = Progress::with_mode(0, "gen", ProgressMode::Log);
        p.inc(3);
        p.finish();
        let mut p = Progress::with_mode(100, "train", ProgressMode::Log);
        p.resume_at(65);
        p.inc(1);
        assert_eq!(p.lines_logged(), 0, "the jump to 65% is not reported");
        p.inc(4);
        assert_eq!(p.lines_logged(), 1);
        // A loop that sets its own position is reported as one that counts up.
        p.set_position(79);
        assert_eq!(p.lines_logged(), 1);
        p.set_position(80);
        assert_eq!(p.lines_logged(), 2);
        assert_eq!(p.suspend(|| 7), 7);
    }

    #[test]
    fn a_resumed_loop_rates_only_the_items_this_process_did() {
        let mut p = Progress::with_mode(1000, "train", ProgressMode::Log);
        p.resume_at(600);
        p.inc(100);
        let Inner::Log(state) = &p.inner else {
            unreachable!("log mode")
        };
        assert_eq!((state.pos, state.first), (700, 600));
        assert_eq!(state.rate(Duration::from_secs(10)), 10.0);
        assert_eq!(p.lines_logged(), 1, "700 is the first decile after 600");
        let mut bar = Progress::with_mode(1000, "bar", ProgressMode::Bar);
        bar.resume_at(600);
        bar.inc(1);
        assert_eq!(bar.position(), 601);
    }

    #[test]
    fn quiet_and_non_terminal_mean_log_mode() {
        set_quiet(true);
        assert!(is_quiet());
        let mut p = Progress::new(10, "quiet");
        assert_eq!(p.mode(), ProgressMode::Log);
        p.inc(10);
        p.finish();
        set_quiet(false);
        // Under `cargo test` stderr is captured or a terminal; either way new() must not panic.
        let mut p = Progress::new(10, "auto");
        p.inc(10);
        p.finish();
    }

    #[test]
    fn bar_mode_does_not_panic() {
        let mut p = Progress::with_mode(5, "bar", ProgressMode::Bar);
        p.inc(2);
        p.set_message("x");
        p.finish();
        assert_eq!(p.position(), 2);
    }

    #[test]
    fn durations() {
        assert_eq!(format_duration(Duration::from_secs(59)), "0:59");
        assert_eq!(format_duration(Duration::from_secs(3600 + 61)), "1:01:01");
    }
}
