//! `tracing` set-up: readable lines on a terminal (or under the launcher, which prefixes them
//! with the service name), structured fields in the journal under systemd.
//!
//! The filter comes from `POINTPOLICY_LOG` (same syntax as `RUST_LOG`), default `info`.
//! Hot loops log only on state changes; per-cycle figures go into heartbeats, not logs.

use tracing_subscriber::EnvFilter;
use tracing_subscriber::prelude::*;

/// Installs the global subscriber once; later calls do nothing.
pub fn init(service: &str) {
    let filter =
        EnvFilter::try_from_env("POINTPOLICY_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    // systemd sets JOURNAL_STREAM when stderr goes to the journal (systemd.exec(5)).
    let under_journal = std::env::var_os("JOURNAL_STREAM").is_some();
    if under_journal && let Ok(journald) = tracing_journald::layer() {
        let journald = journald.with_syslog_identifier(format!("pointpolicy-{service}"));
        let _ = tracing_subscriber::registry()
            .with(filter)
            .with(journald)
            .try_init();
        return;
    }
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false)
        .compact();
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(fmt)
        .try_init();
}
