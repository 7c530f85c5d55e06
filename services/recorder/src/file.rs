//! The MCAP files of a recording: chunked, written out at least once per `flush_ms`, closed and
//! the next begun past a size or an age, and stopped (never retried) at the first failed write.

use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use foxglove::{Context, McapCompression, McapWriteOptions, McapWriter, McapWriterHandle};

/// When a file is closed and the next one begun.
#[derive(Debug, Clone, Copy)]
pub struct Rotation {
    pub max_bytes: u64,
    pub max_age: Duration,
    /// The folder's recordings are kept under this many bytes, the file being begun counted
    /// at `max_bytes`: the oldest go first. A disk filled by recordings must not be the one
    /// on which a Stop cannot be latched.
    pub max_total_bytes: u64,
}

/// The first write error of a file, kept: Foxglove's SDK logs a failed write and goes on, and
/// the recorder must know that its disk is full.
#[derive(Debug, Default, Clone)]
pub struct WriteFailure(Arc<Mutex<Option<String>>>);

impl WriteFailure {
    pub fn get(&self) -> Option<String> {
        // A poisoned lock still holds the error (a panic ends the process anyway).
        self.0.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    fn set(&self, e: &io::Error) {
        let mut slot = self.0.lock().unwrap_or_else(|p| p.into_inner());
        if slot.is_none() {
            *slot = Some(e.to_string());
        }
    }
}

/// A file that remembers its first failed write and refuses every write after it (a file with
/// a hole is worse than a short one).
struct Guarded {
    file: File,
    failure: WriteFailure,
}

impl Write for Guarded {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.failure.get().is_some() {
            return Err(io::Error::other("an earlier write to this file failed"));
        }
        self.file.write(buf).inspect_err(|e| self.failure.set(e))
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.flush().inspect_err(|e| self.failure.set(e))
    }
}

impl Seek for Guarded {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}

/// The file being written, registered as a sink of the recorder's Foxglove context.
pub struct Recording {
    ctx: Arc<Context>,
    folder: PathBuf,
    prefix: String,
    chunk_bytes: u64,
    rotation: Rotation,
    handle: Option<McapWriterHandle<BufWriter<Guarded>>>,
    path: PathBuf,
    opened: Instant,
    failure: WriteFailure,
    /// Files begun so far (the index in the next name).
    files: u32,
    /// Bytes of the files closed so far.
    closed_bytes: u64,
    /// Old recordings removed to keep the folder under its cap.
    removed: u64,
}

impl Recording {
    /// Begins the first file under `folder` (created if absent), named
    /// `<prefix>_<UTC start>_<index>.mcap`.
    pub fn begin(
        ctx: &Arc<Context>,
        folder: &Path,
        prefix: &str,
        chunk_bytes: u64,
        rotation: Rotation,
    ) -> io::Result<Recording> {
        std::fs::create_dir_all(folder)?;
        let mut r = Recording {
            ctx: ctx.clone(),
            folder: folder.to_owned(),
            prefix: prefix.to_owned(),
            chunk_bytes,
            rotation,
            handle: None,
            path: PathBuf::new(),
            opened: Instant::now(),
            failure: WriteFailure::default(),
            files: 0,
            closed_bytes: 0,
            removed: 0,
        };
        r.open_next()?;
        Ok(r)
    }

    /// Removes the oldest recordings of the folder (by modification time, then name) until
    /// they and a new file of `max_bytes` fit under `max_total_bytes`.
    fn make_room(&mut self) -> io::Result<()> {
        let mut files: Vec<(SystemTime, PathBuf, u64)> = std::fs::read_dir(&self.folder)?
            .filter_map(|e| {
                let e = e.ok()?;
                let path = e.path();
                let meta = e.metadata().ok()?;
                (meta.is_file() && path.extension().is_some_and(|x| x == "mcap"))
                    .then(|| (meta.modified().unwrap_or(UNIX_EPOCH), path, meta.len()))
            })
            .collect();
        files.sort();
        let mut total: u64 = files.iter().map(|f| f.2).sum();
        for (_, path, len) in files {
            if total.saturating_add(self.rotation.max_bytes) <= self.rotation.max_total_bytes {
                break;
            }
            std::fs::remove_file(&path)?;
            tracing::warn!(file = %path.display(), "an old recording removed: the folder is at its cap (max_total_mb)");
            total -= len;
            self.removed += 1;
        }
        Ok(())
    }

    /// Old recordings removed so far to keep the folder under its cap.
    pub fn removed(&self) -> u64 {
        self.removed
    }

    fn open_next(&mut self) -> io::Result<()> {
        self.make_room()?;
        let path = self.folder.join(format!(
            "{}_{}_{:03}.mcap",
            self.prefix,
            utc_stamp(SystemTime::now()),
            self.files
        ));
        let file = File::create_new(&path)?;
        let failure = WriteFailure::default();
        let guarded = Guarded {
            file,
            failure: failure.clone(),
        };
        let options = McapWriteOptions::new()
            .chunk_size(Some(self.chunk_bytes))
            .compression(Some(McapCompression::Lz4));
        let handle = McapWriter::with_options(options)
            .context(&self.ctx)
            .create(BufWriter::new(guarded))
            .map_err(io::Error::other)?;
        self.handle = Some(handle);
        self.path = path;
        self.failure = failure;
        self.opened = Instant::now();
        self.files += 1;
        Ok(())
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The first failed write of the current file, if one failed.
    pub fn failure(&self) -> Option<String> {
        self.failure.get()
    }

    /// Bytes written by every file of the recording.
    pub fn bytes(&self) -> u64 {
        self.closed_bytes + self.current_bytes()
    }

    fn current_bytes(&self) -> u64 {
        // What reached the file; the open chunk is in memory until the next flush.
        match self.handle {
            Some(_) => std::fs::metadata(&self.path).map_or(0, |m| m.len()),
            None => 0,
        }
    }

    /// Writes the open chunk out (a kill after this loses nothing before it), then begins the
    /// next file when this one is due. Returns the path of a file it closed.
    pub fn flush_and_rotate(&mut self) -> io::Result<Option<PathBuf>> {
        let Some(handle) = self.handle.as_ref() else {
            return Ok(None);
        };
        handle.flush().map_err(io::Error::other)?;
        if let Some(e) = self.failure() {
            return Err(io::Error::other(e));
        }
        let size = std::fs::metadata(&self.path)?.len();
        if size < self.rotation.max_bytes && self.opened.elapsed() < self.rotation.max_age {
            return Ok(None);
        }
        let closed = self.path.clone();
        self.close()?;
        self.open_next()?;
        Ok(Some(closed))
    }

    /// Ends the current file with its summary (a reader seeks it by its index).
    pub fn close(&mut self) -> io::Result<()> {
        if let Some(handle) = self.handle.take() {
            handle.close().map_err(io::Error::other)?;
            self.closed_bytes += std::fs::metadata(&self.path).map_or(0, |m| m.len());
        }
        match self.failure() {
            Some(e) => Err(io::Error::other(e)),
            None => Ok(()),
        }
    }

    /// Stops recording after a failure: the sink leaves the context, nothing more is written.
    pub fn abandon(&mut self) {
        if let Some(handle) = self.handle.take() {
            // The file is short of its summary: a reader takes it up to the last chunk.
            let _ = handle.close();
        }
    }
}

/// `YYYYmmddTHHMMSSZ` of `t`.
fn utc_stamp(t: SystemTime) -> String {
    let s = t.duration_since(UNIX_EPOCH).unwrap_or_default().as_secs() as i64;
    let (days, rem) = (s.div_euclid(86_400), s.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// The proleptic Gregorian date of `days` since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::ChannelBuilder;
    use foxglove::schemas::Log;

    const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

    fn folder(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pp-recorder-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_file_past_its_size_is_closed_with_its_summary_and_the_next_begun() {
        let dir = folder("rotate");
        let ctx = Context::new();
        let ch = ChannelBuilder::new("/log").context(&ctx).build::<Log>();
        let rotation = Rotation {
            max_bytes: 20_000,
            max_age: Duration::from_secs(3600),
            max_total_bytes: u64::MAX,
        };
        let mut r = Recording::begin(&ctx, &dir, "t", 4096, rotation).unwrap();
        let mut closed = vec![];
        // Text LZ4 cannot shrink (a xorshift's digits): the file grows as it is written.
        let mut x = 0x2545_f491_4f6c_dd1du64;
        for i in 0..400 {
            let noise: String = (0..8)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    format!("{x:016x}")
                })
                .collect();
            ch.log(&Log {
                message: format!("message {i} {noise}"),
                ..Default::default()
            });
            if i % 20 == 19
                && let Some(c) = r.flush_and_rotate().unwrap()
            {
                closed.push(c);
            }
        }
        r.close().unwrap();
        assert!(closed.len() >= 2, "{closed:?}");
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        assert_eq!(files.len(), closed.len() + 1);
        for f in &files {
            let bytes = std::fs::read(f).unwrap();
            // Whole files: the magic at both ends (the footer written).
            assert!(
                bytes.starts_with(MCAP_MAGIC) && bytes.ends_with(MCAP_MAGIC),
                "{f:?}"
            );
        }
        assert!(r.bytes() >= 40_000, "{}", r.bytes());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_first_failed_write_is_kept_and_no_later_write_lands() {
        // /dev/full: every write fails as on a full disk (ENOSPC).
        let failure = WriteFailure::default();
        let mut g = Guarded {
            file: File::options().write(true).open("/dev/full").unwrap(),
            failure: failure.clone(),
        };
        assert!(g.write(b"chunk").is_err());
        let first = failure.get().expect("kept");
        assert!(first.contains("No space left"), "{first}");
        assert!(g.write(b"next").is_err());
        assert_eq!(failure.get().unwrap(), first, "the first error stays");
    }

    #[test]
    fn file_names_carry_the_utc_start() {
        assert_eq!(utc_stamp(UNIX_EPOCH), "19700101T000000Z");
        // 2026-12-17 15:21:38 UTC.
        let t = UNIX_EPOCH + Duration::from_secs(1_797_520_898);
        assert_eq!(utc_stamp(t), "20261217T152138Z");
        // A leap day.
        let t = UNIX_EPOCH + Duration::from_secs(951_782_400);
        assert_eq!(utc_stamp(t), "20000229T000000Z");
    }

    #[test]
    fn the_oldest_recordings_go_first_when_the_folder_is_at_its_cap() {
        let dir = folder("cap");
        std::fs::create_dir_all(&dir).unwrap();
        // Three old recordings of 30 kB, oldest first, and a file that is no recording.
        for (i, name) in ["a_old.mcap", "b_mid.mcap", "c_new.mcap"]
            .iter()
            .enumerate()
        {
            let f = File::create(dir.join(name)).unwrap();
            f.set_len(30_000).unwrap();
            let t = UNIX_EPOCH + Duration::from_secs(1_000_000 + i as u64 * 60);
            f.set_modified(t).unwrap();
        }
        std::fs::write(dir.join("notes.txt"), vec![b'x'; 50_000]).unwrap();
        let ctx = Context::new();
        let rotation = Rotation {
            max_bytes: 20_000,
            max_age: Duration::from_secs(3600),
            // Room for two old files and the new one: the oldest goes.
            max_total_bytes: 85_000,
        };
        let mut r = Recording::begin(&ctx, &dir, "t", 4096, rotation).unwrap();
        assert_eq!(r.removed(), 1);
        assert!(!dir.join("a_old.mcap").exists());
        assert!(dir.join("b_mid.mcap").exists() && dir.join("c_new.mcap").exists());
        assert!(
            dir.join("notes.txt").exists(),
            "only recordings are removed"
        );
        r.close().unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
