//! Progress bars for long work. On a terminal the bar redraws in place; when stderr is a file or
//! a pipe (a log, `2> run.log`, `nohup`), the bar's line is written as a plain line at most once
//! every [`LOG_EVERY`], the first after that long, so a long run's log shows it moving and a
//! short one's stays as it was. Work of one item shows no bar.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

/// How often a bar writes its line into a log.
pub const LOG_EVERY: Duration = Duration::from_secs(30);

/// A bar of `len` steps labelled `what`.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    if len <= 1 {
        return ProgressBar::hidden();
    }
    let target = if on_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        let lines = LogLines::new(Box::new(std::io::stderr()), LOG_EVERY);
        ProgressDrawTarget::term_like_with_hz(Box::new(lines), 1)
    };
    let bar = ProgressBar::with_draw_target(Some(len), target);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    bar
}

/// Whether bars draw in place on a terminal; when not, lines meant for the log (a training's
/// epochs) go straight to stderr rather than through the bar, which writes only now and then.
pub fn on_terminal() -> bool {
    std::io::stderr().is_terminal()
}

/// A bar's drawing as log lines: the latest frame is kept and written, as one line, when
/// `every` has passed since the last one written (or since the start).
pub struct LogLines {
    sink: Mutex<Box<dyn Write + Send>>,
    every: Duration,
    state: Mutex<(Instant, String)>,
}

impl LogLines {
    /// Lines into `sink`, at most one every `every`.
    pub fn new(sink: Box<dyn Write + Send>, every: Duration) -> LogLines {
        LogLines {
            sink: Mutex::new(sink),
            every,
            state: Mutex::new((Instant::now(), String::new())),
        }
    }

    fn frame(&self, f: impl FnOnce(&mut String)) {
        if let Ok(mut s) = self.state.lock() {
            f(&mut s.1);
        }
    }
}

impl std::fmt::Debug for LogLines {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogLines")
            .field("every", &self.every)
            .finish()
    }
}

impl TermLike for LogLines {
    fn width(&self) -> u16 {
        100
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
        self.frame(|f| {
            f.push_str(s);
            f.push(' ');
        });
        Ok(())
    }

    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.frame(|f| f.push_str(s));
        Ok(())
    }

    /// A new frame begins by clearing the last one's line.
    fn clear_line(&self) -> std::io::Result<()> {
        self.frame(String::clear);
        Ok(())
    }

    fn flush(&self) -> std::io::Result<()> {
        let Ok(mut state) = self.state.lock() else {
            return Ok(());
        };
        let line = state.1.trim().trim_start_matches('\r').trim().to_owned();
        if line.is_empty() || state.0.elapsed() < self.every {
            return Ok(());
        }
        state.0 = Instant::now();
        let Ok(mut sink) = self.sink.lock() else {
            return Ok(());
        };
        // A log that cannot be written to loses a progress line, not the work.
        let _ = writeln!(sink, "{line}");
        let _ = sink.flush();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// A sink the test can read.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn logged_bar(every: Duration) -> (ProgressBar, Shared) {
        let sink = Shared::default();
        let lines = LogLines::new(Box::new(sink.clone()), every);
        let bar =
            ProgressBar::with_draw_target(Some(10), ProgressDrawTarget::term_like(Box::new(lines)));
        bar.set_style(ProgressStyle::with_template("{msg} {pos}/{len}").unwrap());
        bar.set_message("synth");
        (bar, sink)
    }

    #[test]
    fn a_log_gets_whole_lines_of_the_bar_and_none_before_the_interval() {
        let (bar, sink) = logged_bar(Duration::ZERO);
        for _ in 0..3 {
            bar.inc(1);
            bar.tick();
        }
        let text = String::from_utf8(sink.0.lock().unwrap().clone()).unwrap();
        assert!(text.lines().count() >= 2, "{text:?}");
        assert!(
            text.lines()
                .all(|l| l.starts_with("synth ") && l.ends_with("/10")),
            "{text:?}"
        );
        assert!(text.contains("synth 3/10\n"), "{text:?}");
        assert!(!text.contains('\r') && !text.contains('\x1b'), "{text:?}");
        // With an hour between lines, a short job writes nothing.
        let (bar, sink) = logged_bar(Duration::from_secs(3600));
        for _ in 0..10 {
            bar.inc(1);
            bar.tick();
        }
        bar.finish_and_clear();
        assert!(sink.0.lock().unwrap().is_empty());
    }
}
