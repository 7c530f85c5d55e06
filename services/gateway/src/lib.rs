//! The gateway between the hosts of a deployment: perception on a GPU box, control on the
//! robot PC. Each host runs one; it carries the topics that cross ([`pp_runtime::hosts`]) between
//! its iceoryx2 root and its peers over Zenoh, as their bytes, each frame's stamps moved onto
//! the receiving host's clock.

#![forbid(unsafe_code)]

pub mod clock;
pub mod config;
pub mod link;
pub mod ports;
pub mod translate;

pub use config::GatewayConfig;
