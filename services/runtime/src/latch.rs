//! The Stop latch (DESIGN 5): a Stop outlives the processes that saw it. One small JSON record
//! in the deployment's state folder (`[deployment] state_dir`, systemd's `StateDirectory=`),
//! written atomically (a temporary file, fsync, rename, fsync of the folder: a crash mid-write
//! leaves the old record or the new one), and a line for each change in `stop-history.log`.
//!
//! The record says one of three things, each with a **generation** that only grows:
//! `installed` (never latched: the installation writes it, `pointpolicy init`), `stop` (with
//! its cause: the first one written stays until a reset) and `reset` (the operator's, with who
//! it was by the kernel's account). Only a reset of a later generation than a Stop ends it. A
//! missing, unreadable or corrupt record is a Stop: a deleted file, a torn disk or a full one
//! never reads as a reset.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::Deployment;

const FILE: &str = "stop-latch.json";
const HISTORY: &str = "stop-history.log";

/// What the record says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LatchState {
    /// Never latched since the installation.
    Installed,
    Stop,
    /// The operator ended the Stop of the generation before.
    Reset,
}

/// The latch file's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatchRecord {
    pub state: LatchState,
    /// Larger than every generation before it (see [`next_generation`]).
    pub generation: u64,
    /// Stop: the verdict's reason (`VerdictReason`'s name); reset: the reason of the Stop it
    /// ended; installed: "installed".
    pub reason: String,
    /// The service the reason is about, if any.
    pub source: Option<String>,
    /// The newest control cycle at the Stop.
    pub cycle_id: u64,
    /// Wall-clock time of the record, seconds since the Unix epoch.
    pub unix_s: f64,
    /// The process (a Stop) or the operator (a reset) that wrote it.
    pub by: String,
    /// A reset's operator: the real uid and the login uid, from the kernel (not from the
    /// environment, which anyone sets).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uid: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub login_uid: Option<u32>,
}

/// What latched a Stop: the cause a service passes to [`StopLatch::latch`].
#[derive(Debug, Clone, PartialEq)]
pub struct StopRecord {
    pub reason: String,
    pub source: Option<String>,
    pub cycle_id: u64,
    pub unix_s: f64,
    pub by: String,
}

/// The latch as it reads now.
#[derive(Debug, Clone, PartialEq)]
pub enum Latch {
    /// No Stop: the installation's record or a reset, of this generation.
    Clear { generation: u64 },
    /// A Stop, with its cause; generation 0 for a record that could not be read (missing,
    /// unreadable, corrupt), which the cause says.
    Stopped { cause: StopRecord, generation: u64 },
}

/// Who ends a Stop.
#[derive(Debug, Clone, PartialEq)]
pub struct Operator {
    /// As shown: the login name behind the login uid, else the uids.
    pub name: String,
    pub uid: u32,
    /// `None` where the kernel keeps no login uid (a process outside any login session).
    pub login_uid: Option<u32>,
}

/// The latch of one deployment.
#[derive(Debug, Clone)]
pub struct StopLatch {
    dir: PathBuf,
}

/// A generation after `previous`: the wall clock in nanoseconds, or one more than `previous`
/// where the clock is behind it. A reset written over a missing record (generation unknown)
/// is thereby later than every record written before it.
pub fn next_generation(previous: u64) -> u64 {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    now.max(previous.saturating_add(1))
}

/// A Stop for a record that could not be read: the cause says why.
fn stopped(why: String) -> Latch {
    Latch::Stopped {
        cause: StopRecord {
            reason: why,
            source: None,
            cycle_id: shared_types::NO_CYCLE,
            unix_s: 0.0,
            by: "unknown".into(),
        },
        generation: 0,
    }
}

impl StopLatch {
    pub fn of(deployment: &Deployment) -> StopLatch {
        StopLatch::in_dir(&deployment.state_dir)
    }

    pub fn in_dir(dir: &Path) -> StopLatch {
        StopLatch {
            dir: dir.to_owned(),
        }
    }

    pub fn path(&self) -> PathBuf {
        self.dir.join(FILE)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The latch now. A file read of a few hundred bytes: for start-up and a heartbeat tick,
    /// not for a cycle's path.
    pub fn read(&self) -> Latch {
        let path = self.path();
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return stopped(format!(
                    "no latch record at {} (a Stop until `pointpolicy reset`; `pointpolicy init` writes the installation's)",
                    path.display()
                ));
            }
            Err(e) => return stopped(format!("unreadable latch {}: {e}", path.display())),
        };
        Self::parse(&path, &bytes)
    }

    /// The latch a record's bytes hold, read from `path` (named in the cause): a Stop unless
    /// they are a whole record of a state that is not one.
    pub fn parse(path: &Path, bytes: &[u8]) -> Latch {
        match serde_json::from_slice::<LatchRecord>(bytes) {
            Ok(r) if r.state == LatchState::Stop => Latch::Stopped {
                generation: r.generation,
                cause: StopRecord {
                    reason: r.reason,
                    source: r.source,
                    cycle_id: r.cycle_id,
                    unix_s: r.unix_s,
                    by: r.by,
                },
            },
            Ok(r) => Latch::Clear {
                generation: r.generation,
            },
            Err(e) => stopped(format!("corrupt latch {}: {e}", path.display())),
        }
    }

    /// The latched Stop's cause, if the latch holds one (a missing or unreadable record does).
    pub fn latched(&self) -> Option<StopRecord> {
        match self.read() {
            Latch::Stopped { cause, .. } => Some(cause),
            Latch::Clear { .. } => None,
        }
    }

    pub fn is_latched(&self) -> bool {
        matches!(self.read(), Latch::Stopped { .. })
    }

    /// Latches a Stop for `cause` unless a Stop record is there already (the first cause is
    /// the one kept); returns the generation of the Stop on disk. Over a missing or corrupt
    /// record, the Stop is written. An error where it could not be.
    pub fn latch(&self, cause: &StopRecord) -> std::io::Result<u64> {
        let previous = match self.read() {
            Latch::Stopped { generation, .. } if generation != 0 => return Ok(generation),
            Latch::Stopped { .. } => 0,
            Latch::Clear { generation } => generation,
        };
        let record = LatchRecord {
            state: LatchState::Stop,
            generation: next_generation(previous),
            reason: cause.reason.clone(),
            source: cause.source.clone(),
            cycle_id: cause.cycle_id,
            unix_s: cause.unix_s,
            by: cause.by.clone(),
            uid: None,
            login_uid: None,
        };
        self.write(&record)?;
        // The Stop is on disk: a history that cannot be written is said, and costs nothing
        // else.
        if let Err(e) = self.append_history(&format!(
            "{:.3} latched by {}: {} (source {}, cycle {}, generation {})",
            record.unix_s,
            record.by,
            record.reason,
            record.source.as_deref().unwrap_or("-"),
            record.cycle_id,
            record.generation
        )) {
            tracing::warn!(error = %e, "the Stop is latched; its history line could not be written");
        }
        Ok(record.generation)
    }

    /// Ends the latched Stop (a record that could not be read counts as one): writes a reset
    /// of a later generation, by `who`, into the latch and the history. Returns the Stop's
    /// cause; `None` where nothing was latched.
    pub fn reset(&self, who: &Operator) -> std::io::Result<Option<StopRecord>> {
        let Latch::Stopped { cause, generation } = self.read() else {
            return Ok(None);
        };
        let record = LatchRecord {
            state: LatchState::Reset,
            generation: next_generation(generation),
            reason: cause.reason.clone(),
            source: cause.source.clone(),
            cycle_id: cause.cycle_id,
            unix_s: now_unix_s(),
            by: who.name.clone(),
            uid: Some(who.uid),
            login_uid: who.login_uid,
        };
        self.write(&record)?;
        self.append_history(&format!(
            "{:.3} reset by {} (uid {}, login uid {}; was: {} from {}, generation {})",
            record.unix_s,
            who.name,
            who.uid,
            who.login_uid
                .map(|u| u.to_string())
                .unwrap_or_else(|| "-".into()),
            cause.reason,
            cause.by,
            record.generation
        ))?;
        Ok(Some(cause))
    }

    /// Writes the installation's record (never latched) where there is none; `false` where a
    /// record exists already (an installation again keeps a latched Stop).
    pub fn install(&self, by: &str) -> std::io::Result<bool> {
        match std::fs::symlink_metadata(self.path()) {
            Ok(_) => return Ok(false),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let record = LatchRecord {
            state: LatchState::Installed,
            generation: next_generation(0),
            reason: "installed".into(),
            source: None,
            cycle_id: shared_types::NO_CYCLE,
            unix_s: now_unix_s(),
            by: by.into(),
            uid: None,
            login_uid: None,
        };
        self.write(&record)?;
        self.append_history(&format!(
            "{:.3} installed by {by} (generation {})",
            record.unix_s, record.generation
        ))?;
        Ok(true)
    }

    fn write(&self, record: &LatchRecord) -> std::io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        let tmp = self.dir.join(format!(".{FILE}.{}", std::process::id()));
        {
            let mut f = std::fs::OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                // Readable by the services' user whoever writes it (root's `pointpolicy
                // reset`): the folder (0700, the services' user's) keeps others out.
                .mode(0o644)
                .open(&tmp)?;
            let text = serde_json::to_vec_pretty(record).map_err(std::io::Error::other)?;
            f.write_all(&text)?;
            f.sync_all()?;
        }
        std::fs::rename(&tmp, self.path())?;
        std::fs::File::open(&self.dir)?.sync_all()
    }

    fn append_history(&self, line: &str) -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .mode(0o644)
            .open(self.dir.join(HISTORY))?;
        writeln!(f, "{line}")?;
        f.sync_all()
    }
}

pub fn now_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cause(reason: &str) -> StopRecord {
        StopRecord {
            reason: reason.into(),
            source: Some("franka-bridge".into()),
            cycle_id: 42,
            unix_s: 1.0e9,
            by: "watchdog".into(),
        }
    }

    fn alice() -> Operator {
        Operator {
            name: "alice".into(),
            uid: 1000,
            login_uid: Some(1000),
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("pp-latch-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_latched_stop_keeps_its_first_cause_and_only_a_later_reset_ends_it() {
        let dir = scratch("keep");
        let latch = StopLatch::in_dir(&dir.join("state"));
        assert!(latch.install("test").unwrap());
        assert!(!latch.install("test").unwrap(), "installed once");
        let Latch::Clear { generation: g0 } = latch.read() else {
            panic!("installed is clear")
        };
        let g1 = latch.latch(&cause("BridgeFault")).unwrap();
        assert!(g1 > g0);
        assert_eq!(latch.latch(&cause("ConsecutiveMisses")).unwrap(), g1);
        assert_eq!(latch.latched(), Some(cause("BridgeFault")));
        // Another process (a restarted watchdog) sees the same.
        assert_eq!(
            StopLatch::in_dir(&dir.join("state")).latched(),
            Some(cause("BridgeFault"))
        );
        // Installing again keeps the Stop.
        assert!(!latch.install("test").unwrap());
        assert!(latch.is_latched());
        assert_eq!(latch.reset(&alice()).unwrap(), Some(cause("BridgeFault")));
        let Latch::Clear { generation: g2 } = latch.read() else {
            panic!("reset is clear")
        };
        assert!(g2 > g1, "a reset of a later generation");
        assert_eq!(latch.reset(&alice()).unwrap(), None);
        let text = std::fs::read_to_string(latch.path()).unwrap();
        assert!(text.contains("\"login_uid\": 1000"), "{text}");
        let history = std::fs::read_to_string(dir.join("state").join(HISTORY)).unwrap();
        assert!(
            history.contains("latched by watchdog: BridgeFault"),
            "{history}"
        );
        assert!(
            history.contains("reset by alice (uid 1000, login uid 1000; was: BridgeFault"),
            "{history}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_missing_or_corrupt_record_is_a_stop_and_a_reset_over_it_is_later_than_all_before() {
        let dir = scratch("torn");
        let latch = StopLatch::in_dir(&dir);
        let missing = latch.latched().expect("no record: a Stop");
        assert!(
            missing.reason.starts_with("no latch record"),
            "{}",
            missing.reason
        );
        latch.install("test").unwrap();
        let g = latch.latch(&cause("StaleHeartbeat")).unwrap();
        latch.reset(&alice()).unwrap();
        // The record deleted while running: a Stop, not a reset.
        std::fs::remove_file(latch.path()).unwrap();
        assert!(latch.is_latched());
        let Some(_) = latch.reset(&alice()).unwrap() else {
            panic!("a missing record is a Stop to reset")
        };
        let Latch::Clear { generation } = latch.read() else {
            panic!("reset")
        };
        assert!(generation > g);
        // Torn mid-write: a Stop; latching over it writes a real one.
        std::fs::write(latch.path(), b"{\"state\": \"re").unwrap();
        let torn = latch.latched().expect("latched");
        assert!(torn.reason.starts_with("corrupt latch"), "{}", torn.reason);
        latch.latch(&cause("ServiceRestarted")).unwrap();
        assert_eq!(latch.latched(), Some(cause("ServiceRestarted")));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
