//! Restarted peers: every frame carries its publisher's [`Epoch`], the monotonic time its
//! process started ([`crate::clock::process_epoch`]), so a restart always has a larger one. A
//! consumer keeps one [`PeerEpoch`] per input and re-synchronises (and counts it) when the
//! epoch grows, instead of judging the restarted peer's sequence numbers against the dead
//! one's; a frame of an older epoch is a dead process's (a queue drained late, a replay) and
//! is refused.

use shared_types::Epoch;

/// What one frame's epoch says about its publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpochSeen {
    /// The process seen before (or the first one seen).
    Same,
    /// A later process: the peer restarted.
    Restarted,
    /// An earlier process than the one seen: not to be believed.
    Older,
    /// A process that started after now: no process of this host did. Refused, and taken
    /// for nothing: were it the newest, the true publisher's frames would all be older.
    Future,
}

impl EpochSeen {
    /// The frame is not to be believed (a dead process's, or an impossible one).
    pub fn refused(self) -> bool {
        matches!(self, EpochSeen::Older | EpochSeen::Future)
    }
}

/// The epoch last seen on one input.
#[derive(Debug, Clone, Copy, Default)]
pub struct PeerEpoch {
    seen: Option<Epoch>,
}

impl PeerEpoch {
    /// Judges `epoch`, of a frame received by `now_ns` (CLOCK_MONOTONIC, as the epoch),
    /// against the newest seen; a later one becomes the newest.
    pub fn see(&mut self, epoch: Epoch, now_ns: u64) -> EpochSeen {
        if epoch > now_ns {
            return EpochSeen::Future;
        }
        match self.seen {
            Some(e) if epoch < e => EpochSeen::Older,
            Some(e) if epoch > e => {
                self.seen = Some(epoch);
                EpochSeen::Restarted
            }
            _ => {
                self.seen = Some(epoch);
                EpochSeen::Same
            }
        }
    }

    /// Forgets the peer: the next epoch seen is its first (a consumer that starts over, and
    /// takes whatever process publishes next).
    pub fn forget(&mut self) {
        self.seen = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_000;

    #[test]
    fn a_later_epoch_is_a_restart_an_earlier_one_is_refused_and_the_first_is_neither() {
        let mut p = PeerEpoch::default();
        assert_eq!(p.see(10, NOW), EpochSeen::Same);
        assert_eq!(p.see(10, NOW), EpochSeen::Same);
        assert_eq!(p.see(20, NOW), EpochSeen::Restarted);
        assert_eq!(p.see(10, NOW), EpochSeen::Older, "the dead process's frame");
        assert_eq!(
            p.see(20, NOW),
            EpochSeen::Same,
            "the older frame changed nothing"
        );
        p.forget();
        assert_eq!(p.see(5, NOW), EpochSeen::Same);
    }

    #[test]
    fn an_epoch_after_now_is_refused_and_does_not_lock_the_true_publisher_out() {
        let mut p = PeerEpoch::default();
        assert_eq!(
            p.see(u64::MAX, NOW),
            EpochSeen::Future,
            "the first frame too"
        );
        assert_eq!(p.see(10, NOW), EpochSeen::Same);
        assert_eq!(p.see(NOW + 1, NOW), EpochSeen::Future);
        assert!(EpochSeen::Future.refused() && EpochSeen::Older.refused());
        assert_eq!(p.see(10, NOW), EpochSeen::Same, "still the publisher's");
    }
}
