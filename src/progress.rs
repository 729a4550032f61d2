//! Progress bars for long work, on a terminal or in a log.
//!
//! On a terminal, `indicatif` redraws a bar in place. When stderr is a file or a pipe (a
//! batch job, `nohup`, CI, a Slurm log) it draws nothing, so a long run looked stalled for
//! minutes. There the bar is written as a plain line instead, at most every
//! [`LOG_EVERY`], so a log shows how far the work has got without filling up.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

/// How often a bar is written as a line when stderr is not a terminal.
pub const LOG_EVERY: Duration = Duration::from_secs(30);

/// A bar of `len` steps drawn with `template` (an `indicatif` template, e.g.
/// `"{elapsed_precise} [{bar:30}] {pos}/{len}"`): in place on a terminal, as a line every
/// [`LOG_EVERY`] otherwise.
///
/// # Panics
/// If `template` is not a valid `indicatif` template (the callers' templates are
/// constants).
pub fn bar(len: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(ProgressStyle::with_template(template).expect("a valid template").progress_chars("=> "));
    if !std::io::stderr().is_terminal() {
        let log = LogLines::new(LOG_EVERY, Box::new(std::io::stderr()));
        bar.set_draw_target(ProgressDrawTarget::term_like_with_hz(Box::new(log), 1));
    }
    bar
}

/// A `TermLike` that turns redraws into occasional plain lines on `out` (stderr): cursor
/// moves and clears are dropped, and a drawn line is written only once `every` has passed
/// since the last one written.
struct LogLines {
    every: Duration,
    last: Mutex<Option<Instant>>,
    out: Mutex<Box<dyn Write + Send>>,
}

impl std::fmt::Debug for LogLines {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogLines").field("every", &self.every).finish_non_exhaustive()
    }
}

impl LogLines {
    fn new(every: Duration, out: Box<dyn Write + Send>) -> Self {
        Self { every, last: Mutex::new(None), out: Mutex::new(out) }
    }

    /// Whether a line drawn now is due, noting it as written if so.
    fn due(&self, now: Instant) -> bool {
        let mut last = self.last.lock().unwrap_or_else(|p| p.into_inner());
        let due = last.is_none_or(|t| now.duration_since(t) >= self.every);
        if due {
            *last = Some(now);
        }
        due
    }

    fn line(&self, s: &str) -> std::io::Result<()> {
        let s = s.trim_end();
        if s.is_empty() || !self.due(Instant::now()) {
            return Ok(());
        }
        writeln!(self.out.lock().unwrap_or_else(|p| p.into_inner()), "{s}")
    }
}

impl TermLike for LogLines {
    fn width(&self) -> u16 {
        120
    }
    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        self.line(s)
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.line(s)
    }
    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        self.out.lock().unwrap_or_else(|p| p.into_inner()).flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer whose bytes the test can read back.
    #[derive(Clone, Default)]
    struct Shared(std::sync::Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_redraw_becomes_one_plain_line_and_blank_redraws_use_no_slot() {
        let out = Shared::default();
        let log = LogLines::new(Duration::from_secs(3600), Box::new(out.clone()));
        // indicatif's carriage returns and padding, then a bar, then a redraw within the hour.
        for s in ["\r", "   ", ""] {
            log.write_str(s).unwrap();
        }
        log.clear_line().unwrap();
        log.write_str("results 00:01 [==>  ] 3/24   ").unwrap();
        log.move_cursor_up(1).unwrap();
        log.write_line("results 00:02 [===> ] 4/24").unwrap();
        let text = String::from_utf8(out.0.lock().unwrap().clone()).unwrap();
        assert_eq!(text, "results 00:01 [==>  ] 3/24\n");
    }

    #[test]
    fn a_bar_is_drawn_also_when_stderr_is_not_a_terminal() {
        // Under `cargo test` stderr is captured, not a terminal (as in CI and batch logs),
        // where indicatif's own target hides the bar.
        let bar = bar(10, "{pos}/{len}");
        assert!(!bar.is_hidden(), "stderr is a terminal: {}", std::io::stderr().is_terminal());
    }

    #[test]
    fn a_log_gets_a_line_at_most_every_interval() {
        let log = LogLines::new(Duration::from_secs(30), Box::new(std::io::sink()));
        let t0 = Instant::now();
        assert!(log.due(t0), "the first line is written");
        assert!(!log.due(t0 + Duration::from_secs(29)));
        assert!(log.due(t0 + Duration::from_secs(30)));
        assert!(!log.due(t0 + Duration::from_secs(31)), "the interval restarts at each line written");
        assert!(log.due(t0 + Duration::from_secs(61)));
    }
}
