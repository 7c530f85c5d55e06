//! Nothing read from shared memory is believed on its word (DESIGN 5). Every process of the
//! services' user can publish on a topic, and a faulty one can publish anything: a stamp from
//! the future, a sequence number near `u64::MAX`, the epoch of a process that has died. These
//! are the checks every control-side consumer makes, in bounded work, before a frame counts.

use pp_runtime::epoch::{EpochSeen, PeerEpoch};
use shared_types::{Epoch, SafetyState};

/// How far past the consumer's clock a stamp may lie: every process stamps with the one
/// `CLOCK_MONOTONIC` of the host before it publishes, so a real frame's stamp is never later
/// than the consumer's reading after it received it; the bound covers a reading taken just
/// before the receive on another CPU.
pub const FUTURE_STAMP_BOUND_NS: u64 = 5_000_000;

/// Whether a stamp (`CLOCK_MONOTONIC` ns) lies past `now_ns` by more than the bound: such a
/// frame is refused and counted; its age would read as zero however old it is.
pub fn is_from_the_future(stamp_ns: u64, now_ns: u64) -> bool {
    stamp_ns > now_ns.saturating_add(FUTURE_STAMP_BOUND_NS)
}

/// The age of a stamp at `now_ns`; `None` for a stamp from the future or never stamped (0).
pub fn age_ns(stamp_ns: u64, now_ns: u64) -> Option<u64> {
    if stamp_ns == 0 || is_from_the_future(stamp_ns, now_ns) {
        None
    } else {
        Some(now_ns.saturating_sub(stamp_ns))
    }
}

/// Why a verdict was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Distrust {
    /// Stamped, or of an epoch, later than now.
    Future,
    /// A Run sent longer ago than its bound.
    Old,
    /// From an epoch older than the watchdog's last: a dead process's frame.
    OlderEpoch,
    /// Not newer than the last verdict of its watchdog (a replayed frame).
    Replayed,
}

/// What became of a verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VerdictTaken {
    Taken,
    /// Taken, and the first of a new watchdog process: if the last one did not say it was
    /// stopping, the caller latches a Stop (a restart is not a clean slate).
    Restarted {
        said_stopping: bool,
    },
    Refused(Distrust),
}

/// The watchdog's verdict as a control-side service holds it: a Run lets targets through for
/// `run_valid_ns` after it arrived, then counts as Hold until the next; a Hold or a Stop
/// counts whatever its age. Counts what it refused.
#[derive(Debug, Clone)]
pub struct VerdictWindow {
    run_valid_ns: u64,
    max_run_age_ns: u64,
    state: SafetyState,
    /// When the verdict in force arrived (none yet: Hold).
    arrived_ns: Option<u64>,
    watchdog: PeerEpoch,
    /// The last verdict said the watchdog is stopping (its clean shutdown).
    said_stopping: bool,
    /// The sequence number of the last verdict taken, in the watchdog's epoch.
    last_seq: Option<u64>,
    /// Verdicts refused, each cause counted.
    pub future: u64,
    pub old: u64,
    pub older_epoch: u64,
    pub replayed: u64,
}

impl VerdictWindow {
    /// `run_valid_ns` from `[envelope] run_valid_ms`; `max_run_age_ns`: a Run sent longer ago
    /// than this is refused (the topic keeps a dead watchdog's last verdict for new readers).
    pub fn new(run_valid_ns: u64, max_run_age_ns: u64) -> Self {
        VerdictWindow {
            run_valid_ns,
            max_run_age_ns,
            state: SafetyState::Hold,
            arrived_ns: None,
            watchdog: PeerEpoch::default(),
            said_stopping: false,
            last_seq: None,
            future: 0,
            old: 0,
            older_epoch: 0,
            replayed: 0,
        }
    }

    /// A verdict `state` (number `seq`) of the watchdog `epoch`, sent at `sent_ns`, read at
    /// `now_ns`; `stopping`: the watchdog says it shuts down (its last verdict).
    pub fn on_verdict(
        &mut self,
        state: SafetyState,
        seq: u64,
        sent_ns: u64,
        epoch: Epoch,
        stopping: bool,
        now_ns: u64,
    ) -> VerdictTaken {
        if is_from_the_future(sent_ns, now_ns) {
            self.future += 1;
            return VerdictTaken::Refused(Distrust::Future);
        }
        let seen = self.watchdog.see(epoch, now_ns);
        if seen == EpochSeen::Future {
            self.future += 1;
            return VerdictTaken::Refused(Distrust::Future);
        }
        if seen == EpochSeen::Older {
            self.older_epoch += 1;
            return VerdictTaken::Refused(Distrust::OlderEpoch);
        }
        if seen == EpochSeen::Same && self.last_seq.is_some_and(|last| seq <= last) {
            self.replayed += 1;
            return VerdictTaken::Refused(Distrust::Replayed);
        }
        if state == SafetyState::Run && now_ns.saturating_sub(sent_ns) > self.max_run_age_ns {
            self.old += 1;
            return VerdictTaken::Refused(Distrust::Old);
        }
        let taken = if seen == EpochSeen::Restarted {
            VerdictTaken::Restarted {
                said_stopping: self.said_stopping,
            }
        } else {
            VerdictTaken::Taken
        };
        self.state = state;
        self.last_seq = Some(seq);
        self.arrived_ns = Some(now_ns);
        self.said_stopping = stopping;
        taken
    }

    /// The verdict in force at `now_ns`: Run only while it is fresh.
    pub fn state(&self, now_ns: u64) -> SafetyState {
        match self.state {
            SafetyState::Run if !self.run_fresh(now_ns) => SafetyState::Hold,
            s => s,
        }
    }

    /// The last verdict was Run, and it has expired.
    pub fn run_expired(&self, now_ns: u64) -> bool {
        self.state == SafetyState::Run && !self.run_fresh(now_ns)
    }

    fn run_fresh(&self, now_ns: u64) -> bool {
        self.arrived_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= self.run_valid_ns)
    }

    /// The verdict as it last came, whatever its age.
    pub fn last(&self) -> SafetyState {
        self.state
    }

    /// Verdicts refused so far.
    pub fn refused(&self) -> u64 {
        self.future + self.old + self.older_epoch + self.replayed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const T: u64 = 10_000 * MS;

    #[test]
    fn a_future_stamp_has_no_age_and_is_refused() {
        assert_eq!(age_ns(T - 3 * MS, T), Some(3 * MS));
        assert_eq!(age_ns(T + MS, T), Some(0), "within the bound: now");
        assert_eq!(age_ns(T + 10 * MS, T), None);
        assert_eq!(age_ns(u64::MAX, T), None);
        assert_eq!(age_ns(0, T), None, "never stamped");
        assert!(!is_from_the_future(u64::MAX, u64::MAX), "no overflow");
        let mut w = VerdictWindow::new(100 * MS, 100 * MS);
        assert_eq!(
            w.on_verdict(SafetyState::Run, 1, u64::MAX, 1, false, T),
            VerdictTaken::Refused(Distrust::Future)
        );
        assert_eq!((w.state(T), w.future), (SafetyState::Hold, 1));
    }

    #[test]
    fn a_run_that_stops_coming_is_a_hold_within_its_validity() {
        let mut w = VerdictWindow::new(100 * MS, 100 * MS);
        assert_eq!(
            w.on_verdict(SafetyState::Run, 2, T, 1, false, T),
            VerdictTaken::Taken
        );
        assert_eq!(w.state(T + 100 * MS), SafetyState::Run);
        assert_eq!(w.state(T + 101 * MS), SafetyState::Hold);
        assert!(w.run_expired(T + 101 * MS));
        // A Stop holds whatever its age.
        w.on_verdict(SafetyState::Stop, 3, T + 200 * MS, 1, false, T + 200 * MS);
        assert_eq!(w.state(T + 100_000 * MS), SafetyState::Stop);
    }

    #[test]
    fn an_older_epoch_is_refused_and_a_restart_says_whether_the_last_one_said_stopping() {
        let mut w = VerdictWindow::new(100 * MS, 100 * MS);
        w.on_verdict(SafetyState::Run, 4, T, 20, false, T);
        assert_eq!(
            w.on_verdict(SafetyState::Run, 5, T, 10, false, T),
            VerdictTaken::Refused(Distrust::OlderEpoch)
        );
        assert_eq!(
            w.on_verdict(SafetyState::Hold, 6, T, 30, false, T),
            VerdictTaken::Restarted {
                said_stopping: false
            }
        );
        w.on_verdict(SafetyState::Hold, 7, T, 30, true, T);
        assert_eq!(
            w.on_verdict(SafetyState::Hold, 8, T, 40, false, T),
            VerdictTaken::Restarted {
                said_stopping: true
            }
        );
        assert_eq!(w.older_epoch, 1);
    }

    #[test]
    fn a_replayed_verdict_is_refused() {
        let mut w = VerdictWindow::new(100 * MS, 100 * MS);
        assert_eq!(
            w.on_verdict(SafetyState::Stop, 5, T, 1, false, T),
            VerdictTaken::Taken
        );
        assert_eq!(
            w.on_verdict(SafetyState::Run, 5, T, 1, false, T),
            VerdictTaken::Refused(Distrust::Replayed)
        );
        assert_eq!(w.state(T), SafetyState::Stop);
    }

    #[test]
    fn an_old_run_is_refused_but_an_old_stop_is_taken() {
        let mut w = VerdictWindow::new(100 * MS, 100 * MS);
        assert_eq!(
            w.on_verdict(SafetyState::Run, 9, T - 500 * MS, 1, false, T),
            VerdictTaken::Refused(Distrust::Old)
        );
        assert_eq!(
            w.on_verdict(SafetyState::Stop, 10, T - 500 * MS, 1, false, T),
            VerdictTaken::Taken
        );
        assert_eq!(w.state(T), SafetyState::Stop);
    }
}
