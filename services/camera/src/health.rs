//! What the camera reports of its frames, whichever backend fills them: the counters,
//! the heartbeat's state and the last control cycle marked. A frame with a flawed view
//! (dropped, frozen, a pair not of one instant) is counted and makes the camera Degraded until
//! a clean frame comes; a failed capture makes it Faulted for good (the device is gone; the
//! launcher restarts the service).

use shared_types::{NO_CYCLE, ServiceCounters, ServiceState, StereoFrame};

#[derive(Debug, Clone)]
pub struct FrameHealth {
    pub counters: ServiceCounters,
    pub state: ServiceState,
    pub last_cycle: u64,
}

impl Default for FrameHealth {
    fn default() -> Self {
        FrameHealth {
            counters: ServiceCounters::default(),
            state: ServiceState::Running,
            last_cycle: NO_CYCLE,
        }
    }
}

impl FrameHealth {
    /// A frame went out; `flawed` when a view of it carries a flag ([`crate::flag_pairing`]).
    pub fn published(&mut self, frame: &StereoFrame, flawed: bool) {
        if frame.header.cycle_id != NO_CYCLE {
            self.last_cycle = frame.header.cycle_id;
        }
        self.counters.handled += 1;
        if flawed {
            self.counters.rejected += 1;
            if self.state == ServiceState::Running {
                self.state = ServiceState::Degraded;
            }
        } else if self.state == ServiceState::Degraded {
            self.state = ServiceState::Running;
        }
    }

    /// A capture failed. Returns whether this is the first failure (to log it once).
    pub fn failed(&mut self) -> bool {
        self.counters.rejected += 1;
        let first = self.state != ServiceState::Faulted;
        self.state = ServiceState::Faulted;
        first
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(cycle_id: u64) -> Box<StereoFrame> {
        let mut f: Box<StereoFrame> = shared_types::zeroed_box();
        f.header.cycle_id = cycle_id;
        f
    }

    #[test]
    fn a_flawed_frame_degrades_until_a_clean_one_and_a_failure_faults_for_good() {
        let mut h = FrameHealth::default();
        h.published(&frame(4), false);
        assert_eq!((h.state, h.last_cycle), (ServiceState::Running, 4));
        h.published(&frame(NO_CYCLE), true);
        assert_eq!(h.state, ServiceState::Degraded);
        assert_eq!(
            h.last_cycle, 4,
            "a frame between cycle starts keeps the last cycle"
        );
        h.published(&frame(5), false);
        assert_eq!(h.state, ServiceState::Running);
        assert!(h.failed(), "the first failure is logged");
        assert!(!h.failed(), "and not the next");
        h.published(&frame(6), false);
        assert_eq!(h.state, ServiceState::Faulted);
        assert_eq!((h.counters.handled, h.counters.rejected), (4, 3));
    }
}
