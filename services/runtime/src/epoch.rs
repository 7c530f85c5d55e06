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
}

/// The epoch last seen on one input.
#[derive(Debug, Clone, Copy, Default)]
pub struct PeerEpoch {
    seen: Option<Epoch>,
}

impl PeerEpoch {
    /// Judges `epoch` against the newest seen; a later one becomes the newest.
    pub fn see(&mut self, epoch: Epoch) -> EpochSeen {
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

    #[test]
    fn a_later_epoch_is_a_restart_an_earlier_one_is_refused_and_the_first_is_neither() {
        let mut p = PeerEpoch::default();
        assert_eq!(p.see(10), EpochSeen::Same);
        assert_eq!(p.see(10), EpochSeen::Same);
        assert_eq!(p.see(20), EpochSeen::Restarted);
        assert_eq!(p.see(10), EpochSeen::Older, "the dead process's frame");
        assert_eq!(
            p.see(20),
            EpochSeen::Same,
            "the older frame changed nothing"
        );
        p.forget();
        assert_eq!(p.see(5), EpochSeen::Same);
    }
}
