//! Helpers shared by the multi-process tests.

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ExitStatus};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

/// A binary of the workspace, built beside this test (`cargo nextest run --workspace`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not built: run the tests of the whole workspace",
        path.display()
    );
    path
}

/// The lines a child writes to stdout, read on a thread, with a deadline per wait.
pub struct Lines {
    rx: Receiver<String>,
    pub seen: Vec<String>,
    /// Lines before this index were consumed by an earlier `wait_for`.
    cursor: usize,
}

impl Lines {
    pub fn of(child: &mut Child) -> Lines {
        let out = child.stdout.take().expect("stdout piped");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Lines {
            rx,
            seen: Vec::new(),
            cursor: 0,
        }
    }

    /// Waits until a line not yet consumed satisfies `pred` (or `timeout` passes); returns it
    /// and consumes it and the lines before it.
    pub fn wait_for(&mut self, timeout: Duration, pred: impl Fn(&str) -> bool) -> Option<String> {
        let end = Instant::now() + timeout;
        if let Some(i) = self.seen[self.cursor..].iter().position(|l| pred(l)) {
            self.cursor += i + 1;
            return Some(self.seen[self.cursor - 1].clone());
        }
        self.cursor = self.seen.len();
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok(l) => {
                    self.seen.push(l.clone());
                    self.cursor = self.seen.len();
                    if pred(&l) {
                        return Some(l);
                    }
                }
                Err(_) => return None,
            }
        }
        None
    }

    /// Everything until the writer closes its end (or `timeout`).
    pub fn drain(&mut self, timeout: Duration) {
        let end = Instant::now() + timeout;
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok(l) => self.seen.push(l),
                Err(_) => return,
            }
        }
    }
}

pub fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child, not yet reaped.
    unsafe { libc::kill(child.id() as i32, sig) };
}

/// Waits for `child` to exit, at most `timeout`; kills it and panics past that.
pub fn wait_with_deadline(child: &mut Child, timeout: Duration) -> ExitStatus {
    let end = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("process {} did not exit within {timeout:?}", child.id());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The state letter of a process in /proc (R, S, Z, ...), or None if it does not exist.
pub fn proc_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Format: pid (comm) S ...; comm may contain spaces, so split after the last ')'.
    stat.rsplit_once(')')
        .and_then(|(_, rest)| rest.trim_start().chars().next())
}

/// Writes the simulator's reference of `task` (`bread-on-plate`, ...) at `seed` into `out`: the
/// cameras' calibration and the annotated first stereo pair, what a user makes once per cell
/// (`pp-sim demos --count 0`; scripts/run.sh does it before the main job).
pub fn write_sim_reference(task: &str, seed: u64, out: &std::path::Path) {
    let made = std::process::Command::new(bin("pp-sim"))
        .args(["demos", "--task", task, "--count", "0", "--seed"])
        .arg(seed.to_string())
        .arg("--out")
        .arg(out)
        .output()
        .expect("run pp-sim demos");
    assert!(
        made.status.success(),
        "pp-sim demos: {}",
        String::from_utf8_lossy(&made.stderr)
    );
}

/// Starts `pp-<service>` on `config`, its output discarded.
pub fn start_quiet(service: &str, config: &std::path::Path) -> Child {
    std::process::Command::new(bin(&format!("pp-{service}")))
        .arg("--config")
        .arg(config)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("start pp-{service}: {e}"))
}

/// Sequence numbers of the stereo frames `sub` receives within `timeout`, at most `want`.
pub fn receive_stereo(
    sub: &pp_runtime::ipc::FrameSubscriber<shared_types::StereoFrame>,
    want: usize,
    timeout: Duration,
) -> Vec<u64> {
    let end = Instant::now() + timeout;
    let mut seqs = Vec::new();
    while seqs.len() < want && Instant::now() < end {
        sub.drain(|f| seqs.push(f.header.frame_seq))
            .expect("receive");
        std::thread::sleep(Duration::from_millis(5));
    }
    seqs
}
