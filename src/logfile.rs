//! The daemon's field log: a `.tlog` (every frame in and out on every link, and the
//! decisions) with a JSON sidecar for `cmufc replay`, rotated by size.
//!
//! Flushing: records collect in memory and are written to the kernel at least every
//! `FLUSH_INTERVAL` (0.5 s), so a `kill -9` loses at most that much. A write error (disk
//! full, the card pulled) is reported once and counted; the vehicle keeps flying.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Longest time a record waits in memory before it is written out.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(500);

/// A rotating `.tlog` writer.
pub struct TlogFile {
    dir: PathBuf,
    stem: String,
    max_bytes: u64,
    index: u32,
    file: Option<File>,
    written: u64,
    buf: Vec<u8>,
    last_flush: Instant,
    sidecar: String,
    /// Bytes lost to write errors.
    pub dropped_bytes: u64,
    /// Records written (or queued).
    pub records: u64,
    warned: bool,
}

impl TlogFile {
    /// Creates `dir` if needed and opens `<stem>.tlog` (then `<stem>-001.tlog`, ... as it
    /// rotates); each file gets `sidecar` as `<file stem>.json`.
    pub fn open(dir: &Path, stem: &str, max_bytes: u64, sidecar: String) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create log folder {}: {e}", dir.display()))?;
        let mut t = Self {
            dir: dir.to_path_buf(),
            stem: stem.to_string(),
            max_bytes: max_bytes.max(64 * 1024),
            index: 0,
            file: None,
            written: 0,
            buf: Vec::with_capacity(256 * 1024),
            last_flush: Instant::now(),
            sidecar,
            dropped_bytes: 0,
            records: 0,
            warned: false,
        };
        t.open_file()?;
        Ok(t)
    }

    /// The path of the file being written.
    pub fn path(&self) -> PathBuf {
        self.dir.join(self.name("tlog"))
    }

    fn name(&self, ext: &str) -> String {
        if self.index == 0 {
            format!("{}.{ext}", self.stem)
        } else {
            format!("{}-{:03}.{ext}", self.stem, self.index)
        }
    }

    fn open_file(&mut self) -> anyhow::Result<()> {
        let p = self.path();
        let f =
            File::create(&p).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", p.display()))?;
        std::fs::write(self.dir.join(self.name("json")), &self.sidecar)
            .map_err(|e| anyhow::anyhow!("cannot write the log sidecar: {e}"))?;
        self.file = Some(f);
        self.written = 0;
        Ok(())
    }

    /// Queues one record; writes out when due.
    pub fn record(&mut self, t_us: u64, frame: &[u8]) {
        cmufc_core::tlog::append(&mut self.buf, t_us, frame);
        self.records += 1;
        if self.buf.len() >= 256 * 1024 {
            self.flush();
        }
    }

    /// Writes out if the oldest queued record is older than [`FLUSH_INTERVAL`].
    pub fn tick(&mut self) {
        if !self.buf.is_empty() && self.last_flush.elapsed() >= FLUSH_INTERVAL {
            self.flush();
        }
    }

    /// Writes everything queued to the kernel now.
    pub fn flush(&mut self) {
        self.last_flush = Instant::now();
        if self.buf.is_empty() {
            return;
        }
        if self.written + self.buf.len() as u64 > self.max_bytes && self.written > 0 {
            self.index += 1;
            if let Err(e) = self.open_file() {
                self.fail(&e.to_string());
            }
        }
        let res = match self.file.as_mut() {
            Some(f) => f.write_all(&self.buf),
            None => Err(std::io::Error::other("no log file")),
        };
        match res {
            Ok(()) => self.written += self.buf.len() as u64,
            Err(e) => self.fail(&e.to_string()),
        }
        self.buf.clear();
    }

    fn fail(&mut self, why: &str) {
        self.dropped_bytes += self.buf.len() as u64;
        if !self.warned {
            self.warned = true;
            tracing::warn!(
                "field log {}: {why}; logging suspended, flight continues",
                self.path().display()
            );
        }
    }
}

impl Drop for TlogFile {
    fn drop(&mut self) {
        self.flush();
        if let Some(f) = self.file.as_mut() {
            let _ = f.sync_all();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cmufc-logfile-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn rotates_by_size_and_every_file_has_its_sidecar() {
        let d = tmp("rotate");
        let mut t = TlogFile::open(&d, "v1", 64 * 1024, "{}\n".into()).unwrap();
        let frame = [0xFDu8; 100];
        for k in 0..3000u64 {
            t.record(k, &frame);
            if k % 500 == 0 {
                t.flush();
            }
        }
        t.flush();
        drop(t);
        let mut names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert!(
            names.contains(&"v1.tlog".to_string()) && names.contains(&"v1-001.tlog".to_string()),
            "{names:?}"
        );
        for n in names.iter().filter(|n| n.ends_with(".tlog")) {
            let side = d.join(n.replace(".tlog", ".json"));
            assert!(side.is_file(), "{side:?}");
            assert!(std::fs::metadata(d.join(n)).unwrap().len() <= 64 * 1024 + 500 * 108);
        }
        let total: u64 = names
            .iter()
            .filter(|n| n.ends_with(".tlog"))
            .map(|n| std::fs::metadata(d.join(n)).unwrap().len())
            .sum();
        assert_eq!(total, 3000 * 108);
    }

    #[test]
    fn a_full_disk_is_reported_and_counted_without_a_panic() {
        let d = tmp("full");
        let mut t = TlogFile::open(&d, "v1", 1 << 20, "{}\n".into()).unwrap();
        // /dev/full accepts the open and fails every write with ENOSPC.
        t.file = Some(
            std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/full")
                .unwrap(),
        );
        t.record(1, &[0xFD; 50]);
        t.flush();
        t.record(2, &[0xFD; 50]);
        t.flush();
        assert_eq!(t.dropped_bytes, 2 * 58);
        assert_eq!(t.records, 2);
    }
}
