//! The launcher's terminal: children's log lines, prefixed with their name, scroll above a
//! status block of one line per service. On a terminal the block is redrawn in place; into a
//! pipe or file it is printed every few seconds instead.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;

pub struct Console {
    state: Mutex<State>,
}

struct State {
    tty: bool,
    drawn_lines: usize,
    status: Vec<String>,
}

impl Console {
    pub fn new() -> Self {
        Console {
            state: Mutex::new(State {
                tty: std::io::stdout().is_terminal(),
                drawn_lines: 0,
                status: Vec::new(),
            }),
        }
    }

    pub fn is_tty(&self) -> bool {
        self.lock().tty
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// One log line from `source`.
    pub fn line(&self, source: &str, text: &str) {
        let mut s = self.lock();
        let mut out = std::io::stdout().lock();
        s.erase(&mut out);
        let _ = writeln!(out, "{source:>14} | {text}");
        s.draw(&mut out);
        let _ = out.flush();
    }

    /// Replaces the status block (redrawn at once on a terminal).
    pub fn set_status(&self, lines: Vec<String>) {
        let mut s = self.lock();
        let mut out = std::io::stdout().lock();
        s.erase(&mut out);
        s.status = lines;
        s.draw(&mut out);
        let _ = out.flush();
    }

    /// Prints the status block as ordinary lines (for non-terminal output).
    pub fn print_status(&self) {
        let s = self.lock();
        let mut out = std::io::stdout().lock();
        for l in &s.status {
            let _ = writeln!(out, "{:>14} | {l}", "status");
        }
        let _ = out.flush();
    }

    /// Removes the live block before the final report.
    pub fn finish(&self) {
        let mut s = self.lock();
        let mut out = std::io::stdout().lock();
        s.erase(&mut out);
        s.status.clear();
        let _ = out.flush();
    }
}

impl Default for Console {
    fn default() -> Self {
        Self::new()
    }
}

impl State {
    fn erase(&mut self, out: &mut impl Write) {
        if self.tty && self.drawn_lines > 0 {
            // Cursor up over the block, then clear to the end of the screen.
            let _ = write!(out, "\x1b[{}A\x1b[J", self.drawn_lines);
            self.drawn_lines = 0;
        }
    }

    fn draw(&mut self, out: &mut impl Write) {
        if self.tty {
            for l in &self.status {
                let _ = writeln!(out, "\x1b[7m{l}\x1b[0m");
            }
            self.drawn_lines = self.status.len();
        }
    }
}
