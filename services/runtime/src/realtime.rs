//! Real-time set-up of a process from its configuration (DESIGN 4): lock memory, optionally
//! `SCHED_FIFO` at a priority and a CPU set. Where the process is not permitted (no
//! `LimitRTPRIO`, `LimitMEMLOCK` too low) each step warns and the service goes on: a development
//! machine must still run, and the warning says what the unit file needs.

use serde::Deserialize;

use crate::config::{FieldError, Validate, check_range};

/// The highest `SCHED_FIFO` priority a service may ask for: the units' `LimitRTPRIO`
/// (deploy/systemd), so that a configuration that passes validation also starts under
/// systemd. Above it are the kernel's own threads' priorities a lab may keep.
pub const MAX_FIFO_PRIORITY: i32 = 90;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` after start-up, so no page fault stalls the loop.
    #[serde(default = "yes")]
    pub lock_memory: bool,
    /// `SCHED_FIFO` priority 1..=[`MAX_FIFO_PRIORITY`] for the service's loop (the thread that
    /// is ready, and the threads it starts after); unset keeps `SCHED_OTHER`. The workers it
    /// started while setting up (the tracker's reacquisition, the gripper's, the recorder's
    /// writer) keep theirs: a background worker must never preempt its own loop.
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    /// CPUs the process may run on, every thread of it; empty keeps the inherited set.
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// Ask the kernel's cpuidle for at most this wake-up latency while the process runs
    /// (`/dev/cpu_dma_latency`, as tuned's latency-performance profile does); 0 keeps idle CPUs
    /// polling, so a sleeping loop wakes in microseconds. Unset leaves power management alone.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
}

fn yes() -> bool {
    true
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            lock_memory: true,
            fifo_priority: None,
            cpus: Vec::new(),
            cpu_dma_latency_us: None,
        }
    }
}

impl Validate for RealtimeConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if let Some(p) = self.fifo_priority {
            check_range("fifo_priority", p, 1, MAX_FIFO_PRIORITY)?;
        }
        if let Some(us) = self.cpu_dma_latency_us {
            check_range("cpu_dma_latency_us", us, 0, 10_000)?;
        }
        let n = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .max(libc::CPU_SETSIZE as usize);
        for (i, cpu) in self.cpus.iter().enumerate() {
            check_range(&format!("cpus[{i}]"), *cpu, 0, n - 1)?;
        }
        Ok(())
    }
}

impl RealtimeConfig {
    /// [`Validate::validate`] for the `realtime` sub-table of a service section: the key comes
    /// back as `realtime.<key>`.
    pub fn validate_nested(&self) -> Result<(), FieldError> {
        self.validate()
            .map_err(|e| FieldError::new(format!("realtime.{}", e.key), e.message))
    }
}

/// What [`apply`] achieved, for the start-up log line and the report.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RealtimeReport {
    pub memory_locked: bool,
    pub fifo_priority: Option<i32>,
    pub cpus: Vec<usize>,
    pub cpu_dma_latency_us: Option<u32>,
    pub warnings: Vec<String>,
}

/// The open `/dev/cpu_dma_latency`: the request holds while the file stays open, so it is kept
/// for the life of the process.
static CPU_DMA_LATENCY: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

fn request_cpu_dma_latency(us: u32) -> std::io::Result<()> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")?;
    f.write_all(&(us as i32).to_ne_bytes())?;
    let _ = CPU_DMA_LATENCY.set(f);
    Ok(())
}

/// Pins every thread of the process to `cpus`. Affinity is a thread's own, and a service
/// starts its workers before it is ready (the recorder's writer, the tracker's reacquisition,
/// ONNX Runtime's pool): pinning the calling thread alone would leave the recorder's encoding
/// free to run on the cores given to the control path.
fn pin_every_thread(cpus: &[usize]) -> std::io::Result<()> {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET stays inside it (validated).
    let set = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &cpu in cpus {
            libc::CPU_SET(cpu, &mut set);
        }
        set
    };
    for task in std::fs::read_dir("/proc/self/task")? {
        let Some(tid) = task?
            .file_name()
            .to_str()
            .and_then(|t| t.parse::<libc::pid_t>().ok())
        else {
            continue;
        };
        // SAFETY: plain system call on a thread of this process with a valid set.
        if unsafe { libc::sched_setaffinity(tid, std::mem::size_of_val(&set), &set) } != 0 {
            let e = std::io::Error::last_os_error();
            // ESRCH: the thread ended since the listing.
            if e.raw_os_error() != Some(libc::ESRCH) {
                return Err(e);
            }
        }
    }
    Ok(())
}

/// Applies `cfg` to the calling process. Never fails: what is not permitted becomes a warning.
pub fn apply(cfg: &RealtimeConfig) -> RealtimeReport {
    let mut report = RealtimeReport::default();
    if cfg.lock_memory {
        // SAFETY: plain system call on the calling process.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            report.memory_locked = true;
        } else {
            report.warnings.push(format!(
                "memory not locked ({}): raise LimitMEMLOCK (systemd) or `ulimit -l`",
                std::io::Error::last_os_error()
            ));
        }
    }
    if !cfg.cpus.is_empty() {
        match pin_every_thread(&cfg.cpus) {
            Ok(()) => report.cpus = cfg.cpus.clone(),
            Err(e) => report
                .warnings
                .push(format!("CPU affinity {:?} not set ({e})", cfg.cpus)),
        }
    }
    if let Some(us) = cfg.cpu_dma_latency_us {
        match request_cpu_dma_latency(us) {
            Ok(()) => report.cpu_dma_latency_us = Some(us),
            Err(e) => report
                .warnings
                .push(format!("/dev/cpu_dma_latency not set to {us} us ({e})")),
        }
    }
    if let Some(priority) = cfg.fifo_priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: plain system call on the calling process with a valid parameter.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            report.fifo_priority = Some(priority);
        } else {
            report.warnings.push(format!(
                "SCHED_FIFO {priority} not set ({}): needs LimitRTPRIO={priority} or CAP_SYS_NICE",
                std::io::Error::last_os_error()
            ));
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priority_out_of_range_is_refused() {
        let cfg = RealtimeConfig {
            fifo_priority: Some(120),
            ..Default::default()
        };
        assert_eq!(cfg.validate().unwrap_err().key, "fifo_priority");
    }

    #[test]
    fn affinity_and_wake_up_latency_are_applied_or_warned_never_fatal() {
        // The settings are process-wide: apply them in a forked child, not the test harness.
        // SAFETY: the child only makes system calls and exits.
        let pid = unsafe { libc::fork() };
        if pid == 0 {
            let r = apply(&RealtimeConfig {
                lock_memory: false,
                fifo_priority: None,
                cpus: vec![0],
                cpu_dma_latency_us: Some(0),
            });
            let pinned = r.cpus == vec![0] || r.warnings.iter().any(|w| w.contains("affinity"));
            let latency = r.cpu_dma_latency_us == Some(0)
                || r.warnings.iter().any(|w| w.contains("cpu_dma_latency"));
            let code = if pinned && latency { 0 } else { 1 };
            unsafe { libc::_exit(code) };
        }
        let mut status = 0;
        unsafe { libc::waitpid(pid, &mut status, 0) };
        assert!(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0);
    }

    /// The CPUs the calling thread may run on.
    fn own_cpus() -> Vec<usize> {
        // SAFETY: a zeroed cpu_set_t is a valid buffer for the kernel to fill.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::sched_getaffinity(0, std::mem::size_of_val(&set), &mut set);
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect()
        }
    }

    #[test]
    fn cpus_reach_the_workers_started_before() {
        // In a forked child, as above. A worker started at set-up (the recorder's writer) is
        // pinned with the loop: it is the worker that would take the control path's cores.
        // SAFETY: the child starts one thread, makes system calls and exits.
        let pid = unsafe { libc::fork() };
        if pid == 0 {
            let (go, wait) = std::sync::mpsc::channel::<()>();
            let worker = std::thread::spawn(move || {
                let _ = wait.recv();
                own_cpus()
            });
            let r = apply(&RealtimeConfig {
                lock_memory: false,
                cpus: vec![0],
                ..Default::default()
            });
            let _ = go.send(());
            let worker_cpus = worker.join().unwrap_or_default();
            let code = if r.cpus == vec![0] && worker_cpus == vec![0] && own_cpus() == vec![0] {
                0
            } else {
                1
            };
            unsafe { libc::_exit(code) };
        }
        let mut status = 0;
        unsafe { libc::waitpid(pid, &mut status, 0) };
        assert!(
            libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
            "a thread started before apply is not pinned to CPU 0"
        );
    }
}
