//! Restarted peers: every frame carries its publisher's [`Epoch`]; a consumer keeps one
//! [`PeerEpoch`] per input and re-synchronises (and counts it) when the epoch changes, instead
//! of judging the restarted peer's sequence numbers against the dead one's.

use shared_types::Epoch;

/// The epoch last seen on one input.
#[derive(Debug, Clone, Copy, Default)]
pub struct PeerEpoch {
    seen: Option<Epoch>,
}

impl PeerEpoch {
    /// Records `epoch`; true when it differs from the one seen before (the peer restarted).
    /// The first epoch seen is no restart.
    pub fn restarted(&mut self, epoch: Epoch) -> bool {
        let restarted = self.seen.is_some_and(|e| e != epoch);
        self.seen = Some(epoch);
        restarted
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_epoch_is_a_restart_but_the_first_is_not() {
        let mut p = PeerEpoch::default();
        assert!(!p.restarted(10));
        assert!(!p.restarted(10));
        assert!(p.restarted(20));
        assert!(!p.restarted(20));
    }
}
