//! The launcher's parts: configuration, restart back-off, child supervision, the console, the
//! iceoryx2 monitor and the report. `main.rs` wires them.

pub mod backoff;
pub mod config;
pub mod console;
pub mod monitor;
pub mod plots;
pub mod report;
pub mod reset;
pub mod supervisor;
