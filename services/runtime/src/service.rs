//! The life cycle of a service process: start (arguments, configuration, logging, iceoryx2
//! node), ready (real-time set-up, systemd READY), the loop (the service's own), stop.
//!
//! Exit codes: 0 after SIGTERM / SIGINT, [`EXIT_CONFIG`] for a configuration mistake (the
//! launcher and the systemd units do not restart on it: a restart cannot fix a file), 1 for any
//! other failure.

use std::path::PathBuf;

use serde::de::DeserializeOwned;
use shared_types::ServiceId;

use crate::config::{ConfigError, ConfigFile, Deployment, FieldError, Validate};
use crate::error::{Result, RuntimeError};
use crate::heartbeat::HeartbeatSender;
use crate::ipc::Ipc;
use crate::realtime::{self, RealtimeConfig, RealtimeReport};

/// Exit status of a service stopped by a configuration mistake (`RestartPreventExitStatus=2`).
pub const EXIT_CONFIG: i32 = 2;

/// A service's configuration section: typed, validated, with its real-time settings.
pub trait ServiceSection: DeserializeOwned + Validate {
    fn realtime(&self) -> &RealtimeConfig;
}

/// What a running service holds besides its ports.
pub struct ServiceContext {
    pub id: ServiceId,
    /// This process's epoch, in every frame it publishes.
    pub epoch: shared_types::Epoch,
    /// The deployment file the service was started with (for messages about its settings).
    pub config: PathBuf,
    pub deployment: Deployment,
    pub ipc: Ipc,
}

/// The configuration path from `--config PATH` or `POINTPOLICY_CONFIG`.
pub fn config_path_from_args(args: &[String]) -> Result<PathBuf> {
    // The only argument there is: the first one decides.
    let mut it = args.iter().skip(1);
    if let Some(a) = it.next() {
        return match a.as_str() {
            "--config" | "-c" => it
                .next()
                .map(PathBuf::from)
                .ok_or_else(|| RuntimeError::Usage("--config needs a path".into())),
            other if other.starts_with("--config=") => {
                Ok(PathBuf::from(&other["--config=".len()..]))
            }
            other => Err(RuntimeError::Usage(format!(
                "unknown argument {other:?}; usage: --config PATH"
            ))),
        };
    }
    std::env::var_os("POINTPOLICY_CONFIG")
        .map(PathBuf::from)
        .ok_or_else(|| {
            RuntimeError::Usage(
                "no configuration: pass --config PATH or set POINTPOLICY_CONFIG".into(),
            )
        })
}

/// A service's configuration, read and validated, before any port exists.
pub struct Configured<S> {
    pub id: ServiceId,
    /// The deployment file the service was started with.
    pub config: PathBuf,
    pub deployment: Deployment,
    pub section: S,
}

impl<S> Configured<S> {
    /// As [`ServiceContext::config_error`], before the service has ports.
    pub fn config_error(&self, key: impl Into<String>, message: impl Into<String>) -> RuntimeError {
        config_error(&self.config, key.into(), message.into())
    }

    /// As [`ServiceContext::field_error`], before the service has ports.
    pub fn field_error(&self, section: &str, e: FieldError) -> RuntimeError {
        config_error(&self.config, format!("{section}.{}", e.key), e.message)
    }
}

fn config_error(path: &std::path::Path, key: String, message: String) -> RuntimeError {
    RuntimeError::Config(ConfigError {
        path: path.to_owned(),
        key: Some(key),
        message,
    })
}

/// Starts service `id`: reads its section of the deployment file, sets up logging and opens the
/// iceoryx2 node (cleaning up after dead nodes).
pub fn start<S: ServiceSection>(id: ServiceId) -> Result<(ServiceContext, S)> {
    open(configure(id)?)
}

/// The first half of [`start`]: logging, arguments and the configuration; no port, no node
/// (a service that hands its process to another program, the Python policy, opens none).
pub fn configure<S: ServiceSection>(id: ServiceId) -> Result<Configured<S>> {
    crate::clock::process_epoch();
    crate::logging::init(id.as_str());
    let args: Vec<String> = std::env::args().collect();
    let path = config_path_from_args(&args)?;
    let file = ConfigFile::read(&path)?;
    let deployment = file.deployment()?;
    if let Some(t) = &deployment.topology {
        let local = t.local();
        if id != ServiceId::Gateway && !local.services.contains(&id) {
            let elsewhere = t
                .host_of(id)
                .map(|h| format!("on host {}", t.hosts[h].name))
                .unwrap_or_else(|| "on no host".into());
            return Err(config_error(
                &path,
                format!("hosts.{}.services", local.name),
                format!(
                    "pp-{id} runs {elsewhere} by this file, not on {}",
                    local.name
                ),
            ));
        }
    }
    let section: S = file.section(id.as_str())?;
    Ok(Configured {
        id,
        config: path,
        deployment,
        section,
    })
}

/// The second half of [`start`]: the iceoryx2 node.
pub fn open<S: ServiceSection>(c: Configured<S>) -> Result<(ServiceContext, S)> {
    let ipc = Ipc::open(&c.deployment, c.id.as_str())?;
    Ok((
        ServiceContext {
            id: c.id,
            epoch: crate::clock::process_epoch(),
            config: c.config,
            deployment: c.deployment,
            ipc,
        },
        c.section,
    ))
}

impl ServiceContext {
    /// A mistake in this service's settings found once it runs (a model that does not load, a
    /// recording that cannot be played): exit 2, naming the file and `key`.
    pub fn config_error(&self, key: impl Into<String>, message: impl Into<String>) -> RuntimeError {
        config_error(&self.config, key.into(), message.into())
    }

    /// A check of section `section` (its [`FieldError`]) as such an error.
    pub fn field_error(&self, section: &str, e: FieldError) -> RuntimeError {
        config_error(&self.config, format!("{section}.{}", e.key), e.message)
    }

    /// The service's heartbeat, signed with its own key (a configuration mistake, exit 2,
    /// where the key is missing).
    pub fn heartbeat(&self) -> Result<HeartbeatSender> {
        let key = crate::auth::load_key(&self.deployment, self.id)?;
        HeartbeatSender::new(&self.ipc, self.id, self.deployment.heartbeat_period(), key)
    }

    /// Once the ports exist: real-time set-up (warnings, not failures), then READY to systemd.
    pub fn ready(&self, rt: &RealtimeConfig, heartbeat: &HeartbeatSender) -> RealtimeReport {
        let report = realtime::apply(rt);
        for w in &report.warnings {
            tracing::warn!("{w}");
        }
        tracing::info!(
            deployment = %self.deployment.name,
            memory_locked = report.memory_locked,
            fifo_priority = ?report.fifo_priority,
            cpus = ?report.cpus,
            cpu_dma_latency_us = ?report.cpu_dma_latency_us,
            "ready"
        );
        heartbeat.ready();
        report
    }
}

/// Whether process `pid` exists (it may belong to another user: `EPERM`).
pub fn process_alive(pid: u32) -> bool {
    // SAFETY: signal 0 sends nothing; it only checks that the process exists.
    let r = unsafe { libc::kill(pid as libc::pid_t, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Runs a service's `main` body: on error, one line on stderr and the matching exit status.
pub fn exit_on_error(service: ServiceId, body: impl FnOnce() -> Result<()>) -> ! {
    match body() {
        Ok(()) => std::process::exit(0),
        Err(e) => {
            let code = match e {
                RuntimeError::Config(_) | RuntimeError::Usage(_) => EXIT_CONFIG,
                _ => 1,
            };
            eprintln!("error: pp-{service}: {e}");
            std::process::exit(code)
        }
    }
}

/// Why a service loop ended without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGTERM (systemd stop, the launcher's shutdown) or SIGINT (Ctrl-C); no other signal.
    Signal,
    /// The service asked to stop.
    Requested,
}

/// Whether SIGTERM or SIGINT reached the process (iceoryx2's handler, installed by every
/// WaitSet of [`crate::ipc::Ipc`]).
pub fn termination_requested() -> bool {
    iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}

/// Runs a loop on `waitset` until SIGTERM / SIGINT, an error, or `on_wake` returning false (work
/// done: the simulator after its last evaluation episode). `on_wake` is called for every
/// attachment that woke the WaitSet; the cycle in progress always finishes, since the signal is
/// looked at only between wake-ups. A service runs it through [`crate::task::serve`].
pub fn run_loop_until(
    waitset: &iceoryx2::prelude::WaitSet<crate::ipc::IpcService>,
    mut on_wake: impl FnMut(
        iceoryx2::prelude::WaitSetAttachmentId<crate::ipc::IpcService>,
    ) -> Result<bool>,
) -> Result<StopReason> {
    use iceoryx2::prelude::CallbackProgression;
    use iceoryx2::waitset::WaitSetRunResult;
    let mut failure = None;
    let mut signalled = false;
    let mut done = false;
    loop {
        let result = waitset.wait_and_process(|id| {
            match on_wake(id) {
                Err(e) => {
                    failure = Some(e);
                    return CallbackProgression::Stop;
                }
                Ok(false) => {
                    done = true;
                    return CallbackProgression::Stop;
                }
                Ok(true) => {}
            }
            // A signal may land on another thread of the process (franka-rs' loop thread,
            // say), which leaves this thread's wait uninterrupted: look at the flag on every
            // wake-up.
            if termination_requested() {
                signalled = true;
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        if let Some(e) = failure {
            return Err(e);
        }
        if signalled {
            tracing::info!(reason = ?StopReason::Signal, "stopping");
            return Ok(StopReason::Signal);
        }
        if done {
            tracing::info!(reason = ?StopReason::Requested, "stopping");
            return Ok(StopReason::Requested);
        }
        let reason = match result.map_err(|e| RuntimeError::ipc("waitset", e))? {
            WaitSetRunResult::TerminationRequest => StopReason::Signal,
            // Any signal that lands during the wait interrupts it: SIGCONT after a SIGSTOP
            // (a debugger, `kill -STOP`, a frozen VM), SIGWINCH, SIGCHLD. Only SIGTERM and
            // SIGINT end a service (an exit 0 is not restarted by the launcher nor by
            // `Restart=on-failure`): anything else waits again.
            WaitSetRunResult::Interrupt if termination_requested() => StopReason::Signal,
            WaitSetRunResult::Interrupt => continue,
            WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {
                StopReason::Requested
            }
        };
        tracing::info!(?reason, "stopping");
        return Ok(reason);
    }
}
