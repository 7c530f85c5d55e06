//! Heartbeats: every service says, at `heartbeat_hz` (DESIGN 3: at least 50 Hz), that it is
//! alive, how it is, which cycle it handled last, and its counters. The watchdog holds the arm
//! when one goes stale; the launcher shows them as the live status line.

use shared_types::{Heartbeat, ServiceCounters, ServiceId, ServiceState};

use crate::clock::{monotonic_ns, process_epoch};
use crate::error::Result;
use crate::ipc::{FramePublisher, Ipc};
use crate::systemd::SystemdNotifier;

pub struct HeartbeatSender {
    key: crate::auth::Key,
    out: FramePublisher<Heartbeat>,
    beat: Heartbeat,
    period_ns: u64,
    systemd: SystemdNotifier,
}

impl HeartbeatSender {
    /// `period`: the deployment's heartbeat period (what [`Self::due`] measures against);
    /// `key`: the service's own, which signs each heartbeat.
    pub fn new(
        ipc: &Ipc,
        service: ServiceId,
        period: core::time::Duration,
        key: crate::auth::Key,
    ) -> Result<Self> {
        Ok(HeartbeatSender {
            key,
            out: ipc.publisher::<Heartbeat>()?,
            period_ns: period.as_nanos() as u64,
            beat: Heartbeat {
                seq: 0,
                epoch: process_epoch(),
                t_ns: 0,
                last_cycle_id: shared_types::NO_CYCLE,
                service: service as u32,
                state: ServiceState::Starting as u32,
                fault: 0,
                pid: std::process::id(),
                counters: ServiceCounters::default(),
                mac: [0; 16],
            },
            systemd: SystemdNotifier::from_env(),
        })
    }

    /// A heartbeat period has gone by since the last one: a service working through a backlog
    /// of inputs (each `drain` callback) sends one between inputs, so that it does not look
    /// dead while it catches up.
    pub fn due(&self) -> bool {
        monotonic_ns().saturating_sub(self.beat.t_ns) >= self.period_ns
    }

    /// Sends one heartbeat (and pings systemd's watchdog when due). Allocation-free.
    pub fn send(
        &mut self,
        state: ServiceState,
        last_cycle_id: u64,
        counters: &ServiceCounters,
        fault: u32,
    ) -> Result<()> {
        self.beat.seq += 1;
        self.beat.t_ns = monotonic_ns();
        self.beat.state = state as u32;
        self.beat.last_cycle_id = last_cycle_id;
        self.beat.counters = *counters;
        self.beat.fault = fault;
        self.key.sign(&mut self.beat);
        self.out.publish(&self.beat)?;
        if state != ServiceState::Faulted {
            self.systemd.alive();
        }
        Ok(())
    }

    pub fn ready(&self) {
        self.systemd.ready();
    }

    /// Says the service ends on purpose (SIGTERM, its work done): one last heartbeat in
    /// `Stopping`, so that the watchdog tells a shutdown from a crash (a bridge that goes
    /// quiet after this is a Hold, one that goes quiet without it a Stop). It carries the final
    /// counters: the launcher's report counts what the service did to its last frame.
    pub fn stopping(&mut self, last_cycle_id: u64, counters: &ServiceCounters) {
        self.systemd.stopping();
        self.beat.seq += 1;
        self.beat.t_ns = monotonic_ns();
        self.beat.state = ServiceState::Stopping as u32;
        self.beat.last_cycle_id = last_cycle_id;
        self.beat.counters = *counters;
        self.key.sign(&mut self.beat);
        if let Err(e) = self.out.publish(&self.beat) {
            tracing::warn!(error = %e, "could not send the last heartbeat");
        }
    }
}
