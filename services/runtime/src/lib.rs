//! What every Point Policy service shares.
//!
//! A service's `main` only wires things together:
//!
//! ```text
//! let (ctx, cfg) = pp_runtime::start::<ControllerConfig>(ServiceId::Controller)?; // args, config, logs
//! let inputs = Inputs { actions: ctx.ipc.subscriber()?, .. };                      // ports
//! let mut task = Controller { out: ctx.ipc.publisher()?, .. };
//! pp_runtime::serve(&ctx, cfg.realtime(), &inputs, &mut task)?;                    // RT, READY, the loop
//! ```
//!
//! Layers, each using only the ones above it: [`clock`], [`error`]; [`config`]; [`logging`],
//! [`realtime`], [`systemd`]; [`shm_root`], [`ipc`]; [`heartbeat`], [`service`]; [`task`];
//! [`onnx`] for the services that run a model; [`contract`], the wire contract as data for
//! clients in other languages.

pub mod auth;
pub mod clock;
pub mod config;
pub mod contract;
pub mod epoch;
pub mod error;
pub mod heartbeat;
pub mod hosts;
pub mod ipc;
pub mod latch;
pub mod logging;
pub mod onnx;
pub mod realtime;
pub mod service;
pub mod shm_root;
pub mod systemd;
pub mod task;
pub mod testing;

pub use clock::{monotonic_ns, process_epoch};
pub use error::{Result, RuntimeError};
pub use service::{
    Configured, ServiceContext, ServiceSection, StopReason, configure, exit_on_error,
    process_alive, run_loop_until, start, termination_requested,
};
pub use task::{Beats, Health, Next, Task, Wakes, Woke, serve};
