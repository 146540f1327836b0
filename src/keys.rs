//! The formation's signing key and the signing timestamp on disk (docs/security.md):
//! `cmufc keygen`, loading a key file (refused when group or others can read it), and the
//! timestamp file that keeps signing timestamps rising across restarts.

use crate::config::DaemonConfig;
use cmufc_core::signing::{self, SigningKey, TICKS_PER_S};
use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The timestamp file is rewritten at most this often while signing, and at exit.
pub const PERSIST_EVERY: Duration = Duration::from_secs(10);
/// Added at start-up to a timestamp that was not written at a clean exit, signing units
/// (20 s, twice [`PERSIST_EVERY`]): covers the timestamps used after the last write
/// before a crash, even when the clock restarts behind them (no RTC). After a clean exit
/// the stored timestamp is the last one used and nothing is added, so restarts do not
/// push the timestamps ahead of the clock.
pub const STARTUP_MARGIN: u64 = 20 * TICKS_PER_S;

/// What the timestamp file held at start-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stored {
    /// The timestamp (0: none).
    pub ts: u64,
    /// Written at a clean exit (the last timestamp used), not while running.
    pub clean: bool,
}

/// Arguments of `cmufc keygen`.
#[derive(clap::Args, Debug, Clone)]
pub struct KeygenArgs {
    /// The key file to write (mode 0600). Copy the same file to every vehicle of the
    /// formation, over a secure channel.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing key file (every vehicle then needs the new one).
    #[arg(long)]
    pub force: bool,
}

/// 32 bytes from the operating system's random source.
fn random_key() -> anyhow::Result<SigningKey> {
    let mut b = [0u8; signing::KEY_LEN];
    let mut f = std::fs::File::open("/dev/urandom")
        .map_err(|e| anyhow::anyhow!("cannot open /dev/urandom: {e}"))?;
    std::io::Read::read_exact(&mut f, &mut b)
        .map_err(|e| anyhow::anyhow!("cannot read /dev/urandom: {e}"))?;
    let k = SigningKey::from_bytes(b);
    b.fill(0);
    Ok(k)
}

/// Writes a new key to `out` (mode 0600), refusing to replace a file unless `force`.
pub fn write_new_key(out: &Path, force: bool) -> anyhow::Result<SigningKey> {
    let key = random_key()?;
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).mode(0o600);
    if force {
        opts.create(true).truncate(true);
    } else {
        opts.create_new(true);
    }
    let mut f = opts.open(out).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            anyhow::anyhow!(
                "{}: exists; not replaced (--force replaces it, and every vehicle then needs the new key)",
                out.display()
            )
        } else {
            anyhow::anyhow!("{}: cannot create: {e}", out.display())
        }
    })?;
    // An existing file keeps its mode when truncated: make it 0600 too.
    f.set_permissions(std::fs::Permissions::from_mode(0o600))
        .map_err(|e| anyhow::anyhow!("{}: cannot chmod 600: {e}", out.display()))?;
    f.write_all(key.to_file_text().as_bytes())
        .and_then(|()| f.sync_all())
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", out.display()))?;
    Ok(key)
}

/// Runs `cmufc keygen`.
pub fn run_keygen(a: KeygenArgs) -> anyhow::Result<ExitCode> {
    let key = write_new_key(&a.out, a.force)?;
    println!(
        "wrote {} (mode 0600), key id {}\ncopy it to every vehicle of the formation and set [signing] key_file; `cmufc check` shows the key id",
        a.out.display(),
        key.key_id()
    );
    Ok(ExitCode::SUCCESS)
}

/// Reads a key file; refused when its group or others may read or write it.
pub fn load_key(path: &Path) -> anyhow::Result<SigningKey> {
    let meta = std::fs::metadata(path)
        .map_err(|e| anyhow::anyhow!("signing.key_file {}: {e}", path.display()))?;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        anyhow::bail!(
            "signing.key_file {}: {}",
            path.display(),
            signing::KeyError::Permissions(mode)
        );
    }
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("signing.key_file {}: {e}", path.display()))?;
    SigningKey::parse(&text)
        .map_err(|e| anyhow::anyhow!("signing.key_file {}: {e}", path.display()))
}

/// The signing timestamp file: read at start-up, rewritten every [`PERSIST_EVERY`]
/// while signing and at exit (write to a temporary file, then rename).
#[derive(Debug)]
pub struct TimestampStore {
    path: PathBuf,
    last_write: Option<Instant>,
    warned: bool,
}

impl TimestampStore {
    /// A store at `path`; returns it with what it held (nothing when there is no file or
    /// it is unreadable: then a warning, and the clock alone sets the start).
    pub fn open(path: &Path) -> (Self, Stored) {
        let stored = match std::fs::read_to_string(path) {
            Ok(t) => match signing::parse_timestamp_file(&t) {
                Some((ts, clean)) => Stored { ts, clean },
                None => {
                    tracing::warn!(
                        "signing.timestamp_file {}: not a timestamp; starting from the clock",
                        path.display()
                    );
                    Stored::default()
                }
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Stored::default(),
            Err(e) => {
                tracing::warn!(
                    "signing.timestamp_file {}: {e}; starting from the clock",
                    path.display()
                );
                Stored::default()
            }
        };
        (
            Self {
                path: path.to_path_buf(),
                last_write: None,
                warned: false,
            },
            stored,
        )
    }

    /// Notes the latest timestamp used; writes it (marked running) if the last write is
    /// old enough.
    pub fn note(&mut self, ts: u64) {
        if self.last_write.is_none_or(|t| t.elapsed() >= PERSIST_EVERY) {
            self.write(ts, true);
        }
    }

    /// Writes `ts` as the last timestamp used, at a clean exit.
    pub fn save_now(&mut self, ts: u64) {
        self.write(ts, false);
    }

    fn write(&mut self, ts: u64, running: bool) {
        self.last_write = Some(Instant::now());
        let tmp = self.path.with_extension("tmp");
        let res = std::fs::write(&tmp, signing::timestamp_file_text(ts, running))
            .and_then(|()| std::fs::rename(&tmp, &self.path));
        if let Err(e) = res {
            if !self.warned {
                tracing::warn!(
                    "signing.timestamp_file {}: cannot write: {e} (timestamps may repeat after a restart with a wrong clock)",
                    self.path.display()
                );
            }
            self.warned = true;
        }
    }
}

/// The signer's start-up floor from what was stored: the stored timestamp after a clean
/// exit, above it by [`STARTUP_MARGIN`] otherwise (nothing stored: 0, the clock decides).
pub fn floor_of(stored: Stored) -> u64 {
    if stored.clean || stored.ts == 0 {
        stored.ts
    } else {
        stored.ts.saturating_add(STARTUP_MARGIN)
    }
}

/// MAVLink 2 signing of the peer link (docs/security.md).
pub struct PeerSigning {
    /// The formation key.
    pub key: SigningKey,
    /// Link id in our signatures.
    pub link_id: u8,
    /// Where the latest timestamp is kept; it was read to make `stored` and `floor`.
    pub store: TimestampStore,
    /// The stored timestamp: time known to have passed, for the new-stream rule.
    pub stored: u64,
    /// Our first timestamp is above this (the stored one, plus the start-up margin after
    /// an unclean exit).
    pub floor: u64,
}

/// The peer link's signing from the config: None when `[signing] key_file` is not set.
pub fn peer_signing(cfg: &DaemonConfig) -> anyhow::Result<Option<PeerSigning>> {
    let Some(path) = &cfg.signing.key_file else {
        return Ok(None);
    };
    let key = load_key(path)?;
    let ts_path = cfg.signing_timestamp_file();
    if let Some(dir) = ts_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        let _ = std::fs::create_dir_all(dir);
    }
    let (store, stored) = TimestampStore::open(&ts_path);
    let link_id = cfg.signing_link_id();
    tracing::info!(
        key_id = %key.key_id(),
        link_id,
        timestamp_file = %ts_path.display(),
        "MAVLink 2 signing on the peer link"
    );
    Ok(Some(PeerSigning {
        key,
        link_id,
        store,
        stored: stored.ts,
        floor: floor_of(stored),
    }))
}

/// The FC link's signing from the config (`[signing] fc = true`): the crate's
/// connection-level signing with the same key.
pub fn fc_signing(cfg: &DaemonConfig) -> anyhow::Result<Option<mavlink::SigningConfig>> {
    match (&cfg.signing.key_file, cfg.signing.fc) {
        (Some(path), true) => {
            let key = load_key(path)?;
            Ok(Some(key.crate_config(cfg.signing_link_id(), true, false)))
        }
        _ => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cmufc-keys-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn keygen_writes_0600_and_refuses_to_overwrite() {
        let d = tmp("keygen");
        let p = d.join("formation.key");
        let k = write_new_key(&p, false).unwrap();
        let meta = std::fs::metadata(&p).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().last().unwrap().len(), 64);
        assert_eq!(load_key(&p).unwrap().key_id(), k.key_id());
        // Not replaced without --force; the old key stays.
        let e = write_new_key(&p, false).unwrap_err().to_string();
        assert!(e.contains("exists; not replaced"), "{e}");
        assert_eq!(std::fs::read_to_string(&p).unwrap(), text);
        // --force replaces it, with a different key, and fixes a wide mode.
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let k2 = write_new_key(&p, true).unwrap();
        assert_ne!(k2.key_id(), k.key_id());
        assert_eq!(
            std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
            0o600
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_key_file_others_can_read_is_refused() {
        let d = tmp("perm");
        let p = d.join("k");
        write_new_key(&p, false).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
        let e = load_key(&p).unwrap_err().to_string();
        assert!(e.contains("chmod 600") && e.contains("0o640"), "{e}");
        std::fs::write(d.join("bad"), "hello").unwrap();
        std::fs::set_permissions(d.join("bad"), std::fs::Permissions::from_mode(0o600)).unwrap();
        let e = load_key(&d.join("bad")).unwrap_err().to_string();
        assert!(e.contains("cmufc keygen"), "{e}");
        // The error never carries key material.
        assert!(!e.contains("hello"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    /// Everything `tracing` writes while `f` runs, at every level.
    fn logged(f: impl FnOnce()) -> String {
        use std::sync::{Arc, Mutex};
        #[derive(Clone, Default)]
        struct Buf(Arc<Mutex<Vec<u8>>>);
        impl Write for Buf {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let buf = Buf::default();
        let w = buf.clone();
        let sub = tracing_subscriber::fmt()
            .with_max_level(tracing::Level::TRACE)
            .with_writer(move || w.clone())
            .finish();
        tracing::subscriber::with_default(sub, f);
        String::from_utf8_lossy(&buf.0.lock().unwrap()).into_owned()
    }

    #[test]
    fn keys_never_appear_in_logs_or_errors() {
        // Given a configured formation key.
        let d = tmp("log");
        let key_path = d.join("formation.key");
        let key = write_new_key(&key_path, false).unwrap();
        let hex = std::fs::read_to_string(&key_path).unwrap();
        let hex = hex.lines().last().unwrap().to_string();
        let example = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("config/vehicle.example.toml"),
        )
        .unwrap();
        let line = "key_file = \"/etc/cmufc/formation.key\"";
        assert!(example.contains(line));
        let text = example.replacen(
            line,
            &format!(
                "key_file = {:?}\ntimestamp_file = {:?}",
                key_path,
                d.join("ts")
            ),
            1,
        );
        let cfg = DaemonConfig::parse(&text, Path::new("v.toml")).unwrap();
        // When the daemon loads it (and logs that signing is on), and prints the config
        // and the link state as Debug.
        let mut out = logged(|| {
            let ps = peer_signing(&cfg).unwrap().unwrap();
            tracing::info!(?ps.key, "loaded");
        });
        out += &format!("{cfg:?} {key:?}");
        // Then the key id shows, the key never does (hex, or as decimal bytes).
        assert!(out.contains(&key.key_id()), "{out}");
        assert!(!out.to_lowercase().contains(&hex[..16]), "{out}");
        // A broken file's error does not quote it.
        std::fs::write(&key_path, format!("{hex}zz\n")).unwrap();
        let e = format!("{:#}", load_key(&key_path).unwrap_err());
        assert!(!e.contains(&hex[..16]), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn timestamps_persist_and_the_next_run_starts_above_them() {
        let d = tmp("ts");
        let p = d.join("ts");
        let (mut s, stored) = TimestampStore::open(&p);
        assert_eq!(stored, Stored::default());
        assert_eq!(floor_of(stored), 0);
        s.note(1_000); // the first note writes at once, marked running
        s.note(2_000); // within PERSIST_EVERY: not written
        // As after a crash: the margin covers what was used after the write.
        let (_, stored) = TimestampStore::open(&p);
        assert_eq!(
            stored,
            Stored {
                ts: 1_000,
                clean: false
            }
        );
        assert_eq!(floor_of(stored), 1_000 + STARTUP_MARGIN);
        // As after a clean exit: the last timestamp used, no margin.
        s.save_now(2_000);
        let (_, stored) = TimestampStore::open(&p);
        assert_eq!(
            stored,
            Stored {
                ts: 2_000,
                clean: true
            }
        );
        assert_eq!(floor_of(stored), 2_000);
        // A corrupt file is a warning and the clock decides.
        std::fs::write(&p, "garbage").unwrap();
        assert_eq!(TimestampStore::open(&p).1, Stored::default());
        let _ = std::fs::remove_dir_all(&d);
    }
}
