//! `pointpolicy`: runs a deployment's services as child processes, the way the systemd units
//! run them on a robot PC (same restart policy), with their logs and a live status, and ends
//! with a report.
//!
//! ```text
//! pointpolicy run --config deploy/config/skeleton.toml --duration 20 --report-json report.json
//! ```

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use pp_launcher::backoff::Backoff;
use pp_launcher::config::LauncherConfig;
use pp_launcher::console::Console;
use pp_launcher::monitor::{Monitor, Observed};
use pp_launcher::report::{final_report, status_lines};
use pp_launcher::supervisor::{ChildSpec, Supervisor};
use pp_runtime::config::ConfigFile;
use pp_runtime::ipc::Ipc;
use pp_runtime::ipc::attach_tick;
use pp_runtime::service::EXIT_CONFIG;
use pp_runtime::{Result, RuntimeError};
use shared_types::ServiceId;

#[derive(Parser)]
#[command(
    name = "pointpolicy",
    about = "Run the Point Policy runtime's services"
)]
struct Cli {
    /// The host of the cell this is, where the deployment runs on several (`[hosts.<name>]`):
    /// `run` starts this host's services and its gateway. Also `POINTPOLICY_HOST`.
    #[arg(long, global = true)]
    host: Option<String>,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start every configured service, supervise them, report at the end.
    Run {
        /// The deployment file.
        #[arg(long, short)]
        config: PathBuf,
        /// Stop after this many seconds (default: until Ctrl-C / SIGTERM).
        #[arg(long)]
        duration: Option<f64>,
        /// Also write the report as JSON here.
        #[arg(long)]
        report_json: Option<PathBuf>,
        /// Also draw the run here (SVG): latency over time with the verdicts, its histogram.
        #[arg(long)]
        plots: Option<PathBuf>,
    },
    /// End a latched Stop: shows its cause; refuses unless the watchdog is up and the arm is
    /// at rest in the bridge's control; records who reset it (uid, login uid).
    Reset {
        /// The deployment file.
        #[arg(long, short)]
        config: PathBuf,
    },
    /// Write the deployment's first Stop-latch record ("never latched"), as an installation
    /// does; keeps a record that exists. Without one, the services start in Stop.
    Init {
        /// The deployment file.
        #[arg(long, short)]
        config: PathBuf,
    },
}

fn main() {
    let cli = Cli::parse();
    if let Some(host) = &cli.host {
        // SAFETY: before any thread of the launcher starts; every child inherits it.
        unsafe { std::env::set_var(pp_runtime::hosts::HOST_ENV, host) };
    }
    let result = match cli.command {
        Cmd::Run {
            config,
            duration,
            report_json,
            plots,
        } => run(&config, duration, report_json.as_deref(), plots.as_deref()),
        Cmd::Reset { config } => ConfigFile::read(&config)
            .and_then(|f| f.deployment())
            .map_err(RuntimeError::from)
            .and_then(|d| {
                // Who ran it, by the kernel's account, before root is dropped: then the
                // deployment's /dev/shm, and its services' user, so that the ports this
                // command opens are theirs to open too.
                let operator = pp_launcher::reset::operator();
                pp_runtime::shm_root::enter(&d)?;
                pp_runtime::shm_root::become_owner_of(&d.state_dir)?;
                pp_runtime::logging::init("reset");
                pp_launcher::reset::reset(&d, &operator)
            }),
        Cmd::Init { config } => ConfigFile::read(&config)
            .and_then(|f| f.deployment())
            .map_err(RuntimeError::from)
            .and_then(|d| pp_launcher::reset::init(&d)),
    };
    if let Err(e) = result {
        eprintln!("error: pointpolicy: {e}");
        let code = match e {
            RuntimeError::Config(_) | RuntimeError::Usage(_) => EXIT_CONFIG,
            _ => 1,
        };
        std::process::exit(code);
    }
}

fn make_keys(dir: &Path) -> Result<()> {
    pp_runtime::auth::make_keys(dir, &pp_runtime::auth::SIGNERS).map_err(|e| RuntimeError::Io {
        path: dir.to_owned(),
        source: e,
    })
}

fn bin_dir(cfg: &LauncherConfig) -> PathBuf {
    cfg.bin_dir.clone().unwrap_or_else(|| {
        std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from("."))
    })
}

fn child_specs(cfg: &LauncherConfig, config_path: &Path) -> Vec<ChildSpec> {
    let dir = bin_dir(cfg);
    let config = config_path.display().to_string();
    let mut specs: Vec<ChildSpec> = cfg
        .services
        .iter()
        .map(|name| ChildSpec {
            name: name.clone(),
            program: dir.join(format!("pp-{name}")),
            args: vec!["--config".into(), config.clone()],
            service: ServiceId::from_name(name),
        })
        .collect();
    for extra in &cfg.extra {
        let mut words = extra.command.iter().map(|w| w.replace("{config}", &config));
        specs.push(ChildSpec {
            name: extra.name.clone(),
            program: PathBuf::from(words.next().unwrap_or_default()),
            args: words.collect(),
            service: None,
        });
    }
    specs
}

fn run(
    config_path: &Path,
    duration: Option<f64>,
    report_json: Option<&Path>,
    plots: Option<&Path>,
) -> Result<()> {
    let file = ConfigFile::read(config_path)?;
    let deployment = file.deployment()?;
    // First, while the launcher has one thread: the deployment's own /dev/shm, which every
    // child inherits.
    pp_runtime::shm_root::enter(&deployment)?;
    let mut cfg: LauncherConfig = file.section("launcher")?;
    if let Some(t) = &deployment.topology {
        // This host's part of the cell: its gateway first (stopped last), then its services.
        cfg.services = std::iter::once(ServiceId::Gateway)
            .chain(t.local().services.iter().copied())
            .map(|s| s.as_str().to_owned())
            .collect();
        if cfg
            .until_exits
            .as_ref()
            .is_some_and(|u| !cfg.services.contains(u))
        {
            cfg.until_exits = None;
        }
        if deployment.key_dir.is_none() {
            return Err(RuntimeError::Config(pp_runtime::config::ConfigError {
                path: config_path.to_owned(),
                key: Some("deployment.key_dir".into()),
                message:
                    "a deployment on several hosts signs with the cell's keys: set key_dir to \
                          a folder holding the same keys on every host"
                        .into(),
            }));
        }
    }
    let config_path = std::fs::canonicalize(config_path).map_err(|e| RuntimeError::Io {
        path: config_path.to_owned(),
        source: e,
    })?;

    // A state folder that does not exist is a new installation (a development cell, the
    // simulator's fresh world): its first latch record. An existing folder keeps what it holds,
    // a missing record in it included, which is a Stop.
    if !deployment.state_dir.exists() {
        pp_launcher::reset::init(&deployment)?;
    }
    // The control frames' keys: those of the file's key folder (made where missing), else a
    // set of this run's own, which the children find through $CREDENTIALS_DIRECTORY as under
    // systemd, and which goes with the run.
    let run_keys = match &deployment.key_dir {
        Some(dir) => {
            make_keys(dir)?;
            None
        }
        None => {
            let dir = std::env::temp_dir().join(format!(
                "pointpolicy-keys-{}-{}",
                deployment.name.as_str(),
                std::process::id()
            ));
            make_keys(&dir)?;
            // SAFETY: before any thread of the launcher starts.
            unsafe { std::env::set_var("CREDENTIALS_DIRECTORY", &dir) };
            Some(dir)
        }
    };
    let console = Arc::new(Console::new());
    let ipc = Ipc::open(&deployment, "launcher")?;
    let monitor = Monitor::new(&ipc)?;
    let mut observed = Observed::new();
    let backoff = Backoff::new(
        Duration::from_millis(cfg.restart_delay_ms),
        Duration::from_millis(cfg.restart_delay_max_ms),
        Duration::from_millis(cfg.restart_reset_after_ms),
    );
    let mut sup = Supervisor::new(
        child_specs(&cfg, &config_path),
        cfg.restart,
        backoff,
        console.clone(),
    );
    console.line(
        "launcher",
        &format!(
            "deployment {} from {}",
            deployment.name,
            config_path.display()
        ),
    );
    let started = Instant::now();
    if let Err(e) = sup.start_all() {
        sup.stop_all(Duration::from_millis(cfg.stop_timeout_ms));
        return Err(RuntimeError::failed("cannot start a service", e));
    }

    let waitset = ipc.waitset()?;
    let tick = attach_tick(&waitset, Duration::from_millis(100), "tick")?;
    let mut guards = Vec::new();
    for l in monitor.listeners() {
        guards.push(
            waitset
                .attach_notification(l)
                .map_err(|e| RuntimeError::ipc("attach monitor", e))?,
        );
    }
    let until = duration.map(|s| started + Duration::from_secs_f64(s));
    let status_every = Duration::from_millis(if console.is_tty() {
        250
    } else {
        cfg.status_every_ms
    });
    let mut last_status = Instant::now();
    // The runtime's loop: only SIGTERM / SIGINT end it (any other signal that interrupts the
    // wait is waited through), or the deployment's end, or a monitor failure.
    let result = pp_runtime::run_loop_until(&waitset, |id| {
        let now = Instant::now();
        observed.poll(&monitor, now)?;
        if id.has_event_from(&tick) {
            sup.poll(now);
            if now - last_status >= status_every {
                last_status = now;
                console.set_status(status_lines(&sup, &observed, now));
                if !console.is_tty() {
                    console.print_status();
                }
            }
        }
        let over = cfg
            .until_exits
            .as_deref()
            .is_some_and(|name| sup.exited(name));
        Ok(!(over || until.is_some_and(|u| now >= u)))
    });
    drop(guards);
    let why = match &result {
        Ok(r) => format!("{r:?}"),
        Err(e) => format!("{e}"),
    };
    console.finish();
    console.line("launcher", &format!("stopping all services ({why})"));
    let ran_for = started.elapsed();
    let killed = sup.stop_all(Duration::from_millis(cfg.stop_timeout_ms));
    let _ = observed.poll(&monitor, Instant::now());
    let (text, json) = final_report(deployment.name.as_str(), ran_for, &sup, &observed, &killed);
    println!("{text}");
    if let Some(dir) = &run_keys {
        let _ = std::fs::remove_dir_all(dir);
    }
    if let Some(r) = pp_runtime::latch::StopLatch::of(&deployment).latched() {
        println!(
            "Stop latched: {} (source {}, by {}); `pointpolicy reset --config {}` ends it",
            r.reason,
            r.source.as_deref().unwrap_or("-"),
            r.by,
            config_path.display()
        );
    }
    if let Some(dir) = plots {
        match pp_launcher::plots::write(dir, &observed, ran_for.as_secs_f32()) {
            Ok(files) => {
                for f in files {
                    println!("plot: {}", f.display());
                }
            }
            Err(e) => eprintln!("error: pointpolicy: plots in {}: {e}", dir.display()),
        }
    }
    if let Some(path) = report_json {
        std::fs::write(
            path,
            serde_json::to_string_pretty(&json).unwrap_or_default(),
        )
        .map_err(|e| RuntimeError::Io {
            path: path.to_owned(),
            source: e,
        })?;
    }
    result.map(drop)
}
