//! Child processes: started with their output piped to the console, reaped when they exit,
//! restarted by policy with back-off, stopped with SIGTERM then SIGKILL. Every child is waited
//! for, so none is left running or as a zombie; each also gets `PR_SET_PDEATHSIG` so that it
//! ends if the launcher itself is killed.

use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pp_runtime::service::EXIT_CONFIG;
use shared_types::ServiceId;

use crate::backoff::Backoff;
use crate::config::RestartPolicy;
use crate::console::Console;

pub struct ChildSpec {
    pub name: String,
    pub program: PathBuf,
    pub args: Vec<String>,
    /// The pipeline service it is, for matching its heartbeats.
    pub service: Option<ServiceId>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChildState {
    Running,
    /// Exited; restarts at the instant given.
    Restarting(Instant),
    /// Exited and will not be restarted (policy, or a configuration error).
    Exited,
}

pub struct Supervised {
    pub spec: ChildSpec,
    pub state: ChildState,
    pub pid: Option<u32>,
    pub started: Option<Instant>,
    pub restarts: u32,
    pub last_exit: Option<String>,
    child: Option<Child>,
    backoff: Backoff,
    readers: Vec<JoinHandle<()>>,
}

pub struct Supervisor {
    pub children: Vec<Supervised>,
    policy: RestartPolicy,
    console: Arc<Console>,
}

/// `exit 1`, `signal 9 (SIGKILL)`.
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => "unknown status".into(),
    }
}

impl Supervisor {
    pub fn new(
        specs: Vec<ChildSpec>,
        policy: RestartPolicy,
        backoff: Backoff,
        console: Arc<Console>,
    ) -> Self {
        let children = specs
            .into_iter()
            .map(|spec| Supervised {
                spec,
                state: ChildState::Exited,
                pid: None,
                started: None,
                restarts: 0,
                last_exit: None,
                child: None,
                backoff: backoff.clone(),
                readers: Vec::new(),
            })
            .collect();
        Supervisor {
            children,
            policy,
            console,
        }
    }

    /// Starts every child, in order.
    pub fn start_all(&mut self) -> std::io::Result<()> {
        for i in 0..self.children.len() {
            self.start(i)?;
        }
        Ok(())
    }

    fn start(&mut self, i: usize) -> std::io::Result<()> {
        let c = &mut self.children[i];
        let mut cmd = Command::new(&c.spec.program);
        cmd.args(&c.spec.args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                // Own process group: a terminal's Ctrl-C reaches the launcher, which stops the
                // children in order, rather than every process at once.
                libc::setpgid(0, 0);
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let mut child = cmd.spawn().map_err(|e| {
            std::io::Error::new(e.kind(), format!("{}: {e}", c.spec.program.display()))
        })?;
        let name = c.spec.name.clone();
        c.readers.retain(|r| !r.is_finished());
        if let Some(out) = child.stdout.take() {
            c.readers
                .push(pipe_lines(out, name.clone(), self.console.clone()));
        }
        if let Some(err) = child.stderr.take() {
            c.readers
                .push(pipe_lines(err, name.clone(), self.console.clone()));
        }
        c.pid = Some(child.id());
        c.started = Some(Instant::now());
        c.state = ChildState::Running;
        self.console
            .line("launcher", &format!("started {name} (pid {})", child.id()));
        c.child = Some(child);
        Ok(())
    }

    /// Reaps children that exited, schedules their restarts, starts those that are due.
    pub fn poll(&mut self, now: Instant) {
        for i in 0..self.children.len() {
            let c = &mut self.children[i];
            if let Some(child) = c.child.as_mut()
                && let Ok(Some(status)) = child.try_wait()
            {
                c.child = None;
                let uptime = c.started.map(|s| now - s).unwrap_or_default();
                let what = describe(status);
                c.last_exit = Some(what.clone());
                let restart = match self.policy {
                    RestartPolicy::No => false,
                    RestartPolicy::OnFailure => !status.success(),
                    RestartPolicy::Always => true,
                } && status.code() != Some(EXIT_CONFIG);
                if restart {
                    let delay = c.backoff.delay_after(uptime);
                    c.state = ChildState::Restarting(now + delay);
                    self.console.line(
                        "launcher",
                        &format!(
                            "{} exited ({what}) after {:.1} s; restarting in {} ms",
                            c.spec.name,
                            uptime.as_secs_f64(),
                            delay.as_millis()
                        ),
                    );
                } else {
                    c.state = ChildState::Exited;
                    let why = if status.code() == Some(EXIT_CONFIG) {
                        ": configuration error, not restarted"
                    } else {
                        ""
                    };
                    self.console
                        .line("launcher", &format!("{} exited ({what}){why}", c.spec.name));
                }
            }
            if let ChildState::Restarting(at) = self.children[i].state
                && now >= at
            {
                self.children[i].restarts += 1;
                if let Err(e) = self.start(i) {
                    self.console.line(
                        "launcher",
                        &format!("cannot restart {}: {e}", self.children[i].spec.name),
                    );
                    self.children[i].state = ChildState::Exited;
                }
            }
        }
    }

    /// Whether child `name` has exited and will not be started again.
    pub fn exited(&self, name: &str) -> bool {
        self.children
            .iter()
            .any(|c| c.spec.name == name && c.state == ChildState::Exited)
    }

    /// Stops every child in reverse start order, one after the other: SIGTERM, then SIGKILL if
    /// it is still up after `timeout`, and reaped before the next is signalled. Those started
    /// first (the recorder, the simulator) see everything the later ones did to the end.
    /// Returns the names of those that needed SIGKILL.
    pub fn stop_all(&mut self, timeout: Duration) -> Vec<String> {
        for c in self.children.iter_mut() {
            c.state = ChildState::Exited;
        }
        let mut killed = Vec::new();
        for c in self.children.iter_mut().rev() {
            let Some(mut child) = c.child.take() else {
                continue;
            };
            if let Some(pid) = c.pid {
                // SAFETY: signalling our own, not yet reaped, child.
                unsafe { libc::kill(pid as i32, libc::SIGTERM) };
            }
            let deadline = Instant::now() + timeout;
            loop {
                match child.try_wait() {
                    Ok(Some(status)) => {
                        c.last_exit = Some(describe(status));
                        break;
                    }
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(2))
                    }
                    _ => {
                        let _ = child.kill();
                        let status = child.wait();
                        c.last_exit = status.ok().map(describe);
                        killed.push(c.spec.name.clone());
                        break;
                    }
                }
            }
        }
        for c in self.children.iter_mut() {
            for r in c.readers.drain(..) {
                let _ = r.join();
            }
        }
        killed
    }
}

fn pipe_lines(
    stream: impl Read + Send + 'static,
    name: String,
    console: Arc<Console>,
) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let reader = BufReader::new(stream);
        for line in reader.lines() {
            match line {
                Ok(l) => console.line(&name, &l),
                Err(_) => break,
            }
        }
    })
}
