//! systemd `Type=notify` integration: READY once the ports are up, WATCHDOG at half the unit's
//! `WatchdogSec`, STOPPING on the way out. Outside systemd every call is a no-op.

use std::time::Duration;

use crate::clock::monotonic_ns;

pub struct SystemdNotifier {
    under_systemd: bool,
    watchdog_every_ns: Option<u64>,
    last_ping_ns: u64,
}

impl SystemdNotifier {
    pub fn from_env() -> Self {
        let under_systemd = std::env::var_os("NOTIFY_SOCKET").is_some();
        let watchdog_every_ns =
            sd_notify::watchdog_enabled().map(|d: Duration| (d.as_nanos() / 2) as u64);
        SystemdNotifier {
            under_systemd,
            watchdog_every_ns,
            last_ping_ns: 0,
        }
    }

    pub fn ready(&self) {
        if self.under_systemd {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        }
    }

    /// Called on every heartbeat; sends WATCHDOG=1 only when half the watchdog period has passed.
    pub fn alive(&mut self) {
        let Some(every) = self.watchdog_every_ns else {
            return;
        };
        let now = monotonic_ns();
        if now.saturating_sub(self.last_ping_ns) >= every {
            self.last_ping_ns = now;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
        }
    }

    pub fn stopping(&self) {
        if self.under_systemd {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
        }
    }
}
