//! The `[gateway]` section: how the hosts' gateways authenticate each other and keep time.

use std::path::PathBuf;

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayConfig {
    /// The certificate authority (PEM) that signed every host's certificate
    /// (`[hosts.<name>] certificate`): a peer whose certificate it did not sign is refused.
    #[serde(default)]
    pub ca_certificate: Option<PathBuf>,
    /// Plain TCP, no authentication and no access control: only where the file says so (a
    /// bench between namespaces), with a warning at every start.
    #[serde(default)]
    pub insecure: bool,
    /// How often each peer's clock is asked for (NTP-style request and response).
    #[serde(default = "default_clock_hz")]
    pub clock_hz: f64,
    /// The clock samples the offset is taken from: the one of least round trip among the
    /// newest this many.
    #[serde(default = "default_clock_window")]
    pub clock_window: usize,
    /// A peer that answered no clock request for this long is down: the gateway says Faulted
    /// (the watchdog holds) and forwards nothing from it until it answers again. With
    /// `clock_hz`, how soon a pulled cable holds the arm: five answers missed in a row at the
    /// defaults, so that one late answer on a loaded host is no fault.
    #[serde(default = "default_link_timeout")]
    pub link_timeout_ms: f64,
    /// Frames received from the peers and not yet published here (a bounded queue; a full
    /// one drops the newest, counted).
    #[serde(default = "default_queue")]
    pub queue: usize,
    /// Where the gateway writes, as it ends, what it measured (clock offsets and their
    /// uncertainty, per topic counts and one-hop latency); `{host}` in it is the host's name.
    #[serde(default)]
    pub summary_path: Option<PathBuf>,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_clock_hz() -> f64 {
    50.0
}
fn default_clock_window() -> usize {
    16
}
fn default_link_timeout() -> f64 {
    100.0
}
fn default_queue() -> usize {
    256
}

impl Validate for GatewayConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("clock_hz", self.clock_hz, 1.0, 100.0)?;
        check_range("clock_window", self.clock_window, 1, 256)?;
        check_range("link_timeout_ms", self.link_timeout_ms, 50.0, 60_000.0)?;
        check_range("queue", self.queue, 8, 65_536)?;
        if !self.insecure && self.ca_certificate.is_none() {
            return Err(FieldError::new(
                "ca_certificate",
                "expected the certificate authority of the hosts' certificates (or insecure = true, \
                 which leaves the link unauthenticated)",
            ));
        }
        Ok(())
    }
}

impl ServiceSection for GatewayConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
