//! A frame from a peer, made a frame of this host: every stamp moved onto this host's clock
//! (by the peer's offset, [`crate::clock`]), so that each age check here means what it means for
//! a local frame; and a signed frame's MAC checked under its signer's key before, and written
//! again after, since the stamps it covers changed. The keys are the cell's (HMAC is symmetric:
//! the holder of a verifying key can sign, which the watchdog's holding of every service's key
//! already means); a frame whose MAC does not verify is refused, never re-signed.
//!
//! An epoch is a time too (its publisher's start, on its host's clock: an epoch later than now
//! is refused as impossible), but one that names a process: it must stay one value for all the
//! frames of that process, whatever the offset estimate does meanwhile. Each peer epoch is
//! mapped once, at its first frame, and kept ([`EpochMap`]); a restart's larger epoch maps to a
//! larger one here.

use pp_runtime::auth::{Key, Signed};
use shared_types::{
    ActionFrame, CycleStamps, Heartbeat, KeypointFrame, PlainData, RobotState, SafetyVerdict,
    ServiceId, StereoFrame, TargetCommand,
};

/// A peer's stamp on this host's clock. Zero is "not set" and stays so; a stamp that would
/// fall before this host's boot becomes the oldest there is (1): stale to every check.
pub fn stamp_to_local(t_ns: u64, offset_ns: i64) -> u64 {
    if t_ns == 0 {
        return 0;
    }
    (t_ns as i128 - offset_ns as i128).clamp(1, u64::MAX as i128) as u64
}

/// The epochs of one peer's processes and what they are here: a few, kept in a fixed table
/// (no allocation after start), the least recently seen replaced when full.
#[derive(Debug)]
pub struct EpochMap {
    /// (the peer's epoch, this host's, the sighting count when last seen).
    entries: [(u64, u64, u64); EpochMap::SIZE],
    seen: u64,
}

impl Default for EpochMap {
    fn default() -> Self {
        EpochMap {
            entries: [(0, 0, 0); EpochMap::SIZE],
            seen: 0,
        }
    }
}

impl EpochMap {
    /// Processes of a peer alive at once, with room for restarts: its services and gateway.
    const SIZE: usize = 32;

    /// The local epoch of the peer's `epoch`, mapped by `offset_ns` at its first sighting.
    pub fn local(&mut self, epoch: u64, offset_ns: i64) -> u64 {
        if epoch == 0 {
            return 0;
        }
        self.seen += 1;
        if let Some(e) = self.entries.iter_mut().find(|e| e.0 == epoch) {
            e.2 = self.seen;
            return e.1;
        }
        let oldest = self
            .entries
            .iter_mut()
            .min_by_key(|e| e.2)
            .expect("a table of SIZE entries");
        *oldest = (epoch, stamp_to_local(epoch, offset_ns), self.seen);
        oldest.1
    }
}

/// What moves a peer's frame onto this host's clock: the offset now, the peer's epochs.
pub struct Localize<'a> {
    pub offset_ns: i64,
    pub epochs: &'a mut EpochMap,
}

impl Localize<'_> {
    pub fn stamp(&self, t_ns: u64) -> u64 {
        stamp_to_local(t_ns, self.offset_ns)
    }

    pub fn epoch(&mut self, epoch: u64) -> u64 {
        self.epochs.local(epoch, self.offset_ns)
    }

    fn stamps(&mut self, s: &mut CycleStamps) {
        for t in &mut s.t_capture_ns {
            *t = self.stamp(*t);
        }
        for t in [
            &mut s.t_camera_publish_ns,
            &mut s.t_tracked_ns,
            &mut s.t_action_ns,
            &mut s.t_command_ns,
            &mut s.t_bridge_ns,
        ] {
            *t = self.stamp(*t);
        }
        s.cycle_epoch = self.epoch(s.cycle_epoch);
    }
}

/// Why a peer's frame was not published here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// Its MAC is not its signer's, or there is no key for the signer.
    NotSigned,
    /// A heartbeat of a service that does not run on the host it came from.
    WrongHost,
}

/// The cell's keys, by service id (`None`: no key here for that service).
pub struct Keys {
    keys: Vec<Option<Key>>,
}

impl Keys {
    pub fn new(keys: Vec<(ServiceId, Key)>) -> Keys {
        let mut all = vec![None; ServiceId::ALL.len() + 1];
        for (id, k) in keys {
            all[id as usize] = Some(k);
        }
        Keys { keys: all }
    }

    fn of(&self, id: ServiceId) -> Option<&Key> {
        self.keys.get(id as usize).and_then(Option::as_ref)
    }
}

/// What a gateway does to the frames it carries.
pub trait Carried: PlainData {
    /// The epoch of the frame's publisher (the camera's, for a cycle's stereo pair).
    fn epoch(&self) -> u64;

    /// Whether this host's gateway sends the frame to its peers: a frame of a service of this
    /// host (`here`), not one the gateway itself brought from a peer. Only heartbeats, which
    /// every host publishes, need asking.
    fn sent_from_here(&self, _here: &dyn Fn(ServiceId) -> bool) -> bool {
        true
    }

    /// Moves the frame's stamps and epochs onto this host's clock; checks and writes its MAC
    /// where it has one. `from_host` says whether a service runs on the host the frame came from.
    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        keys: &Keys,
        from_host: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused>;
}

/// Checks `frame`'s MAC under `signer`'s key, changes it, signs it again.
fn resign<T: Signed>(
    frame: &mut T,
    signer: Option<ServiceId>,
    keys: &Keys,
    change: impl FnOnce(&mut T),
) -> Result<(), Refused> {
    let key = signer.and_then(|s| keys.of(s)).ok_or(Refused::NotSigned)?;
    if !key.verify(frame) {
        return Err(Refused::NotSigned);
    }
    change(frame);
    key.sign(frame);
    Ok(())
}

impl Carried for StereoFrame {
    fn epoch(&self) -> u64 {
        self.header.stamps.cycle_epoch
    }
    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        _: &Keys,
        _: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused> {
        l.stamps(&mut self.header.stamps);
        Ok(())
    }
}

impl Carried for KeypointFrame {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        _: &Keys,
        _: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused> {
        self.epoch = l.epoch(self.epoch);
        l.stamps(&mut self.stamps);
        Ok(())
    }
}

impl Carried for ActionFrame {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        _: &Keys,
        _: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused> {
        self.epoch = l.epoch(self.epoch);
        l.stamps(&mut self.stamps);
        Ok(())
    }
}

impl Carried for RobotState {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        _: &Keys,
        _: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused> {
        self.epoch = l.epoch(self.epoch);
        self.t_ns = l.stamp(self.t_ns);
        l.stamps(&mut self.last_command_stamps);
        Ok(())
    }
}

impl Carried for TargetCommand {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        keys: &Keys,
        _: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused> {
        // The simulator's command topic carries no MAC (nothing judges by it): stamps only.
        let mut change = |c: &mut TargetCommand| {
            c.epoch = l.epoch(c.epoch);
            l.stamps(&mut c.stamps);
        };
        if self.mac == [0; 16] {
            change(self);
            return Ok(());
        }
        resign(self, Some(ServiceId::Controller), keys, change)
    }
}

impl Carried for SafetyVerdict {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        keys: &Keys,
        _: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused> {
        resign(self, Some(ServiceId::Watchdog), keys, |v| {
            v.epoch = l.epoch(v.epoch);
            v.t_ns = l.stamp(v.t_ns);
        })
    }
}

impl Carried for Heartbeat {
    fn epoch(&self) -> u64 {
        self.epoch
    }

    fn sent_from_here(&self, here: &dyn Fn(ServiceId) -> bool) -> bool {
        // Every host has a gateway, judged by its own host's watchdog: its heartbeats stay
        // there (a second "gateway" beating would be an impostor to the other's).
        ServiceId::try_from(self.service).is_ok_and(|s| s != ServiceId::Gateway && here(s))
    }

    fn make_local(
        &mut self,
        l: &mut Localize<'_>,
        keys: &Keys,
        from_host: &dyn Fn(ServiceId) -> bool,
    ) -> Result<(), Refused> {
        let service = ServiceId::try_from(self.service).ok();
        // A peer speaks for its own services only.
        if !service.is_some_and(from_host) {
            return Err(Refused::WrongHost);
        }
        resign(self, service, keys, |h| {
            h.epoch = l.epoch(h.epoch);
            h.t_ns = l.stamp(h.t_ns);
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{ServiceCounters, ServiceState};

    fn beat(service: ServiceId, t_ns: u64) -> Heartbeat {
        Heartbeat {
            seq: 3,
            epoch: 11,
            t_ns,
            last_cycle_id: 4,
            service: service as u32,
            state: ServiceState::Running as u32,
            fault: 0,
            pid: 99,
            counters: ServiceCounters::default(),
            mac: [0; 16],
        }
    }

    #[test]
    fn stamps_move_by_the_offset_and_unset_ones_stay_unset() {
        assert_eq!(stamp_to_local(5_000, 1_000), 4_000);
        assert_eq!(stamp_to_local(5_000, -1_000), 6_000);
        assert_eq!(stamp_to_local(0, 1_000), 0, "not set");
        assert_eq!(
            stamp_to_local(500, 1_000),
            1,
            "before this host's boot: stale"
        );
        let mut k: KeypointFrame = shared_types::zeroed();
        k.stamps.t_capture_ns = [10_000, 10_100];
        k.stamps.t_tracked_ns = 12_000;
        k.stamps.cycle_epoch = 777;
        let mut epochs = EpochMap::default();
        let mut l = Localize {
            offset_ns: -5_000,
            epochs: &mut epochs,
        };
        k.make_local(&mut l, &Keys::new(vec![]), &|_| true).unwrap();
        assert_eq!(k.stamps.t_capture_ns, [15_000, 15_100]);
        assert_eq!(k.stamps.t_tracked_ns, 17_000);
        assert_eq!(k.stamps.t_command_ns, 0);
        assert_eq!(k.stamps.cycle_epoch, 5_777);
    }

    #[test]
    fn a_heartbeat_is_checked_moved_and_signed_again() {
        let key = Key::from_bytes([5; 32]);
        let keys = Keys::new(vec![(ServiceId::Tracker, key.clone())]);
        let mut hb = beat(ServiceId::Tracker, 9_000);
        key.sign(&mut hb);
        let on_peer = |s: ServiceId| s == ServiceId::Tracker;
        let mut epochs = EpochMap::default();
        let mut l = Localize {
            offset_ns: 1_000,
            epochs: &mut epochs,
        };
        hb.make_local(&mut l, &keys, &on_peer).unwrap();
        assert_eq!(hb.t_ns, 8_000);
        assert!(key.verify(&hb), "signed again after the move");

        let mut forged = beat(ServiceId::Tracker, 9_000);
        forged.mac = [1; 16];
        assert_eq!(
            forged.make_local(&mut l, &keys, &on_peer),
            Err(Refused::NotSigned)
        );
        assert_eq!(forged.t_ns, 9_000, "left as it came");

        // A perception host's gateway forwarding a heartbeat "from the controller".
        let mut claimed = beat(ServiceId::Controller, 9_000);
        Key::from_bytes([6; 32]).sign(&mut claimed);
        assert_eq!(
            claimed.make_local(&mut l, &keys, &on_peer),
            Err(Refused::WrongHost)
        );
    }

    #[test]
    fn a_peer_epoch_keeps_its_first_mapping_and_a_restart_maps_later() {
        let mut m = EpochMap::default();
        let first = m.local(1_000_000, 400);
        assert_eq!(first, 999_600);
        // The offset estimate moves by microseconds: the process keeps its one epoch.
        assert_eq!(m.local(1_000_000, 431), first);
        let restarted = m.local(2_000_000, 380);
        assert!(restarted > first);
        assert_eq!(m.local(0, 5), 0, "not set");
        // More processes than the table: the least recently seen is forgotten, not the others.
        for e in 0..40u64 {
            m.local(3_000_000 + e, 0);
            m.local(2_000_000, 0);
        }
        assert_eq!(m.local(2_000_000, 999), restarted);
    }
}
