//! The Stop latch (DESIGN 5): a Stop outlives the process that decided it. The watchdog writes
//! it when its verdict becomes Stop; the watchdog and the bridge read it at start and start in
//! Stop while it is there; only the operator's `pointpolicy reset` removes it. One small JSON
//! file in the deployment's state folder (`[deployment] state_dir`, systemd's
//! `StateDirectory=`), written atomically: a crash mid-write leaves the old file or the new one.
//!
//! An unreadable latch file counts as latched: a Stop must not be lost to a torn disk write.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::Deployment;

const FILE: &str = "stop-latch.json";
const HISTORY: &str = "stop-history.log";

/// What latched the Stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StopRecord {
    /// The verdict's reason (`VerdictReason`'s name), or why the file could not be read.
    pub reason: String,
    /// The service the reason is about, if any.
    pub source: Option<String>,
    /// The newest control cycle at the Stop.
    pub cycle_id: u64,
    /// Wall-clock time of the Stop, seconds since the Unix epoch.
    pub unix_s: f64,
    /// The process that latched it.
    pub by: String,
}

/// The latch of one deployment.
#[derive(Debug, Clone)]
pub struct StopLatch {
    dir: PathBuf,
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

    /// The latched Stop, if any. Not for a real-time loop (a file read).
    pub fn read(&self) -> Option<StopRecord> {
        let path = self.path();
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
            Err(e) => return Some(unreadable(&path, &e.to_string())),
        };
        Some(serde_json::from_slice(&bytes).unwrap_or_else(|e| unreadable(&path, &e.to_string())))
    }

    /// Whether a Stop is latched: one `stat`, cheap enough to look at on a slow tick.
    pub fn is_latched(&self) -> bool {
        !matches!(std::fs::symlink_metadata(self.path()), Err(e) if e.kind() == std::io::ErrorKind::NotFound)
    }

    /// Latches `record` unless a Stop is latched already (the first cause is the one kept).
    pub fn latch(&self, record: &StopRecord) -> std::io::Result<()> {
        if self.is_latched() {
            return Ok(());
        }
        std::fs::create_dir_all(&self.dir)?;
        let tmp = self.dir.join(format!(".{FILE}.{}", std::process::id()));
        {
            let mut f = std::fs::OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .mode(0o600)
                .open(&tmp)?;
            f.write_all(&serde_json::to_vec_pretty(record).expect("a plain record"))?;
            f.sync_all()?;
        }
        std::fs::rename(&tmp, self.path())?;
        std::fs::File::open(&self.dir)?.sync_all()?;
        self.append_history(&format!(
            "{:.3} latched by {}: {} (source {}, cycle {})",
            record.unix_s,
            record.by,
            record.reason,
            record.source.as_deref().unwrap_or("-"),
            record.cycle_id
        ))
    }

    /// Removes the latch; `who` (the operator) goes into the history beside what was latched.
    pub fn reset(&self, who: &str) -> std::io::Result<Option<StopRecord>> {
        let was = self.read();
        match std::fs::remove_file(self.path()) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e),
        }
        std::fs::File::open(&self.dir)?.sync_all()?;
        if let Some(r) = &was {
            self.append_history(&format!(
                "{:.3} reset by {who} (was: {} from {})",
                now_unix_s(),
                r.reason,
                r.by
            ))?;
        }
        Ok(was)
    }

    fn append_history(&self, line: &str) -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .mode(0o600)
            .open(self.dir.join(HISTORY))?;
        writeln!(f, "{line}")?;
        f.sync_all()
    }
}

fn unreadable(path: &Path, why: &str) -> StopRecord {
    StopRecord {
        reason: format!("unreadable latch {}: {why}", path.display()),
        source: None,
        cycle_id: shared_types::NO_CYCLE,
        unix_s: 0.0,
        by: "unknown".into(),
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

    fn record(reason: &str) -> StopRecord {
        StopRecord {
            reason: reason.into(),
            source: Some("franka-bridge".into()),
            cycle_id: 42,
            unix_s: 1.0e9,
            by: "watchdog".into(),
        }
    }

    #[test]
    fn a_latched_stop_is_read_back_keeps_its_first_cause_and_resets_once() {
        let dir = std::env::temp_dir().join(format!("pp-latch-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let latch = StopLatch::in_dir(&dir.join("state"));
        assert_eq!(latch.read(), None);
        assert!(!latch.is_latched());
        latch.latch(&record("BridgeFault")).unwrap();
        latch.latch(&record("ConsecutiveMisses")).unwrap();
        assert!(latch.is_latched());
        assert_eq!(latch.read(), Some(record("BridgeFault")));
        // Another process (a restarted watchdog) sees the same.
        assert_eq!(
            StopLatch::in_dir(&dir.join("state")).read(),
            Some(record("BridgeFault"))
        );
        assert_eq!(latch.reset("alice").unwrap(), Some(record("BridgeFault")));
        assert_eq!(latch.reset("alice").unwrap(), None);
        assert!(!latch.is_latched());
        let history = std::fs::read_to_string(dir.join("state").join(HISTORY)).unwrap();
        assert!(
            history.contains("latched by watchdog: BridgeFault"),
            "{history}"
        );
        assert!(
            history.contains("reset by alice (was: BridgeFault"),
            "{history}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_torn_latch_file_still_means_stop() {
        let dir = std::env::temp_dir().join(format!("pp-latch-torn-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(FILE), b"{\"reason\": \"Brid").unwrap();
        let r = StopLatch::in_dir(&dir).read().expect("latched");
        assert!(r.reason.starts_with("unreadable latch"), "{}", r.reason);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
