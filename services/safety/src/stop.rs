//! A Stop no single process can clear (DESIGN 5). Every control-side service that sees a Stop
//! (the watchdog's verdict, the bridge's own robot fault, a restarted peer) holds it itself
//! and writes it to the deployment's latch; only the operator's reset of the latch ends it.
//! A latch that cannot be written keeps the service in Stop for as long as it runs, says so in
//! its heartbeat ([`safety_faults::LATCH_UNWRITABLE`]) and tries again at every heartbeat.

use pp_runtime::config::Deployment;
use pp_runtime::latch::{Latch, StopLatch, StopRecord, now_unix_s};
use shared_types::{ServiceId, safety_faults};

/// What the latch says at a heartbeat, for a service to follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchSeen {
    /// No Stop, or the operator reset the one this service holds (a reset of a later
    /// generation): a stopped service may leave Stop.
    Clear,
    /// A Stop: this service's, another's, or a record gone missing or unreadable. A service
    /// not yet stopped goes to Stop.
    Stopped,
}

pub struct StopKeeper {
    latch: StopLatch,
    service: ServiceId,
    /// The Stop this process could not write yet.
    unwritten: Option<StopRecord>,
    /// The generation of the Stop this service holds: only a reset later than it ends it.
    held: Option<u64>,
    /// The generation of the last clear record seen.
    last_clear: u64,
    /// The record as last read, with its file's identity: a heartbeat re-reads the file only
    /// when a `stat` says it changed (every write is a new file, renamed into place).
    cached: Option<(FileStamp, Latch)>,
}

/// What tells one version of the latch file from another: device, inode, size, mtime (ns).
type FileStamp = (u64, u64, u64, i64, i64);

fn file_stamp(path: &std::path::Path) -> Option<FileStamp> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::symlink_metadata(path).ok()?;
    Some((m.dev(), m.ino(), m.size(), m.mtime(), m.mtime_nsec()))
}

impl StopKeeper {
    /// The keeper of `service`, and whether a Stop is latched now (or the record cannot be
    /// read): the service starts in Stop then. Not for a real-time loop: a file read.
    pub fn open(deployment: &Deployment, service: ServiceId) -> (StopKeeper, bool) {
        StopKeeper::in_latch(StopLatch::of(deployment), service)
    }

    pub fn in_latch(latch: StopLatch, service: ServiceId) -> (StopKeeper, bool) {
        let mut keeper = StopKeeper {
            latch,
            service,
            unwritten: None,
            held: None,
            last_clear: 0,
            cached: None,
        };
        let latched = match keeper.latch.read() {
            Latch::Stopped { cause, generation } => {
                tracing::warn!(reason = %cause.reason, by = %cause.by,
                    latch = %keeper.latch.path().display(),
                    "starting in Stop: a Stop is latched (pointpolicy reset clears it)");
                keeper.held = Some(generation);
                true
            }
            Latch::Clear { generation } => {
                keeper.last_clear = generation;
                false
            }
        };
        (keeper, latched)
    }

    /// Latches a Stop for `reason` (about `source`, at `cycle_id`); the first cause on disk
    /// is the one kept. A file read, write and fsync: call it once, as the Stop begins.
    pub fn stop(&mut self, reason: &str, source: Option<ServiceId>, cycle_id: u64) {
        let record = StopRecord {
            reason: reason.to_owned(),
            source: source.map(|s| s.as_str().to_owned()),
            cycle_id,
            unix_s: now_unix_s(),
            by: format!("{} (pid {})", self.service.as_str(), std::process::id()),
        };
        self.write(record);
    }

    fn write(&mut self, record: StopRecord) {
        match self.latch.latch(&record) {
            Ok(generation) => {
                self.unwritten = None;
                self.held = Some(generation);
            }
            Err(e) => {
                if self.unwritten.is_none() {
                    tracing::error!(error = %e, latch = %self.latch.path().display(),
                        "could not latch the Stop on disk: this service stays in Stop until it ends");
                }
                self.held.get_or_insert(self.last_clear);
                self.unwritten = Some(record);
            }
        }
    }

    /// At each heartbeat: an unwritten Stop is tried again, and the latch is read (a Stop
    /// another service latched, a record deleted, the operator's reset).
    pub fn on_heartbeat(&mut self) -> LatchSeen {
        if let Some(r) = self.unwritten.take() {
            self.write(r);
            return LatchSeen::Stopped;
        }
        match self.read_latch() {
            Latch::Stopped { generation, .. } => {
                self.held.get_or_insert(generation.max(self.last_clear));
                LatchSeen::Stopped
            }
            Latch::Clear { generation } => match self.held {
                Some(h) if generation <= h => LatchSeen::Stopped,
                _ => {
                    self.held = None;
                    self.last_clear = generation;
                    LatchSeen::Clear
                }
            },
        }
    }

    /// The latch now: one `stat`, and a read only where the file changed since the last.
    fn read_latch(&mut self) -> Latch {
        let stamp = file_stamp(&self.latch.path());
        if let (Some(s), Some((cached, latch))) = (stamp, &self.cached)
            && s == *cached
        {
            return latch.clone();
        }
        let latch = self.latch.read();
        self.cached = stamp.map(|s| (s, latch.clone()));
        latch
    }

    /// The heartbeat's fault code for the latch (0: none).
    pub fn fault(&self) -> u32 {
        if self.unwritten.is_some() {
            safety_faults::LATCH_UNWRITABLE
        } else {
            0
        }
    }

    pub fn latch(&self) -> &StopLatch {
        &self.latch
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pp_runtime::latch::Operator;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("pp-stop-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn operator() -> Operator {
        Operator {
            name: "alice".into(),
            uid: 1000,
            login_uid: Some(1000),
        }
    }

    fn installed(dir: &std::path::Path) -> StopLatch {
        let latch = StopLatch::in_dir(dir);
        latch.install("test").unwrap();
        latch
    }

    #[test]
    fn a_stop_is_latched_survives_a_new_process_and_ends_only_at_the_reset() {
        let dir = scratch("keep");
        let (mut k, latched) = StopKeeper::in_latch(installed(&dir), ServiceId::FrankaBridge);
        assert!(!latched);
        assert_eq!(k.on_heartbeat(), LatchSeen::Clear);
        k.stop("BridgeFault", Some(ServiceId::FrankaBridge), 7);
        assert_eq!(k.on_heartbeat(), LatchSeen::Stopped);
        let (_, latched) = StopKeeper::in_latch(StopLatch::in_dir(&dir), ServiceId::Controller);
        assert!(latched, "a new process starts in Stop");
        StopLatch::in_dir(&dir).reset(&operator()).unwrap();
        assert_eq!(
            k.on_heartbeat(),
            LatchSeen::Clear,
            "the operator's reset ends it"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_deleted_record_stops_a_running_service_and_an_old_reset_put_back_does_not_end_it() {
        let dir = scratch("deleted");
        let latch = installed(&dir);
        let (mut k, _) = StopKeeper::in_latch(StopLatch::in_dir(&dir), ServiceId::Watchdog);
        assert_eq!(k.on_heartbeat(), LatchSeen::Clear);
        std::fs::remove_file(latch.path()).unwrap();
        assert_eq!(
            k.on_heartbeat(),
            LatchSeen::Stopped,
            "a deleted latch is a Stop"
        );
        latch.reset(&operator()).unwrap();
        assert_eq!(k.on_heartbeat(), LatchSeen::Clear);
        // A Stop, then the reset record of before copied back over it: still a Stop.
        let old_reset = std::fs::read(latch.path()).unwrap();
        k.stop("ConsecutiveMisses", None, 3);
        assert_eq!(k.on_heartbeat(), LatchSeen::Stopped);
        std::fs::write(latch.path(), old_reset).unwrap();
        assert_eq!(
            k.on_heartbeat(),
            LatchSeen::Stopped,
            "a reset of an earlier generation"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_latch_that_cannot_be_written_keeps_the_stop_and_says_so() {
        let dir = scratch("unwritable");
        // A file where the state folder should be: nothing can be written under it.
        std::fs::write(&dir, b"not a folder").unwrap();
        let (mut k, latched) =
            StopKeeper::in_latch(StopLatch::in_dir(&dir.join("state")), ServiceId::Controller);
        assert!(latched, "an unreadable latch is a Stop");
        k.stop("ConsecutiveMisses", None, 3);
        assert_eq!(k.fault(), safety_faults::LATCH_UNWRITABLE);
        for _ in 0..3 {
            assert_eq!(k.on_heartbeat(), LatchSeen::Stopped);
            assert_eq!(k.fault(), safety_faults::LATCH_UNWRITABLE);
        }
        // The disk comes back: the Stop is written at the next heartbeat, and holds.
        std::fs::remove_file(&dir).unwrap();
        assert_eq!(k.on_heartbeat(), LatchSeen::Stopped);
        assert_eq!(k.fault(), 0);
        assert!(StopLatch::in_dir(&dir.join("state")).is_latched());
        assert_eq!(k.on_heartbeat(), LatchSeen::Stopped);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
