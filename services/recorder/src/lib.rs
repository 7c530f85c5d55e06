//! `pp-recorder`: every topic of a deployment into MCAP files that Foxglove opens as they are
//! (its well-known schemas), and the same channels live over Foxglove's WebSocket protocol.
//!
//! A service of its own, off the control path: nothing on the 6 Hz cycle waits for it. It
//! copies frames out of shared memory and hands them to a writer thread ([`writer`]); behind,
//! it drops views (counted), never points, commands or verdicts while its queue has room. A
//! failed write (a full disk) stops the recording and turns its heartbeat Degraded; the robot
//! goes on.

pub mod config;
pub mod file;
pub mod messages;
pub mod writer;

pub use config::RecorderConfig;
