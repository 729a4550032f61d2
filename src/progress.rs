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
        bar.set_draw_target(ProgressDrawTarget::term_like_with_hz(Box::new(LogLines::new(LOG_EVERY)), 1));
    }
    bar
}

/// A `TermLike` that turns redraws into occasional plain lines on stderr: cursor moves and
/// clears are dropped, and a drawn line is written only once `every` has passed since the
/// last one written.
#[derive(Debug)]
struct LogLines {
    every: Duration,
    last: Mutex<Option<Instant>>,
}

impl LogLines {
    fn new(every: Duration) -> Self {
        Self { every, last: Mutex::new(None) }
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
        writeln!(std::io::stderr().lock(), "{s}")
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
        std::io::stderr().flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_gets_a_line_at_most_every_interval() {
        let log = LogLines::new(Duration::from_secs(30));
        let t0 = Instant::now();
        assert!(log.due(t0), "the first line is written");
        assert!(!log.due(t0 + Duration::from_secs(29)));
        assert!(log.due(t0 + Duration::from_secs(30)));
        assert!(!log.due(t0 + Duration::from_secs(31)), "the interval restarts at each line written");
        assert!(log.due(t0 + Duration::from_secs(61)));
    }
}
