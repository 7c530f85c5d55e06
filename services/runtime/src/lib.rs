//! What every Point Policy service shares.
//!
//! A service's `main` only wires things together:
//!
//! ```text
//! let (ctx, cfg) = pp_runtime::start::<CameraConfig>(ServiceId::Camera)?;   // args, config, logs, RT
//! let out = ctx.ipc.publisher::<StereoFrame>()?;                              // ports
//! let mut beat = ctx.heartbeat()?;
//! let waitset = ctx.ipc.waitset()?;  ...  waitset.wait_and_process(..)        // the loop
//! ```
//!
//! Layers, each using only the ones above it: [`clock`], [`error`]; [`config`]; [`logging`],
//! [`realtime`], [`systemd`]; [`ipc`]; [`heartbeat`], [`service`]; [`onnx`] for the services
//! that run a model; [`contract`], the wire contract as data for clients in other languages.

pub mod clock;
pub mod config;
pub mod contract;
pub mod epoch;
pub mod error;
pub mod heartbeat;
pub mod ipc;
pub mod latch;
pub mod logging;
pub mod onnx;
pub mod realtime;
pub mod service;
pub mod systemd;
pub mod testing;

pub use clock::{monotonic_ns, process_epoch};
pub use error::{Result, RuntimeError};
pub use service::{
    Configured, ServiceContext, ServiceSection, StopReason, configure, exit_on_error,
    process_alive, run_loop, run_loop_until, start, termination_requested,
};
