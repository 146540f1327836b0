//! Probes of the machine: the log folder, free space, the kernel clock, the peer route.

use super::*;

/// Creates the folder if missing, then writes, syncs and removes a small file in it.
pub fn probe_writable(dir: &Path) -> Result<(), String> {
    use std::io::Write;
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create it: {e}"))?;
    let f = dir.join(format!(".cmufc-check-{}", std::process::id()));
    let res = (|| -> std::io::Result<()> {
        let mut h = std::fs::File::create(&f)?;
        h.write_all(&[0u8; 4096])?;
        h.sync_all()
    })();
    let _ = std::fs::remove_file(&f);
    res.map_err(|e| format!("cannot write a file in it: {e}"))
}

/// Free space for an unprivileged user (statvfs f_bavail * f_frsize), bytes.
pub fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::zeroed();
    // SAFETY: `c` is a valid NUL-terminated path and `st` points to writable memory of
    // the right type; statvfs only writes into it.
    let rc = unsafe { libc::statvfs(c.as_ptr(), st.as_mut_ptr()) };
    if rc != 0 {
        return None;
    }
    // SAFETY: statvfs returned 0, so it filled the struct.
    let st = unsafe { st.assume_init() };
    // The field types differ between targets (u32 on 32-bit ARM): widen them all.
    #[allow(clippy::useless_conversion)]
    let (avail, frsize) = (u64::from(st.f_bavail), u64::from(st.f_frsize));
    Some(avail.saturating_mul(frsize))
}

/// Whether the kernel considers the clock synchronised (adjtimex without changes).
pub fn kernel_clock_synced() -> Option<bool> {
    let mut tx = std::mem::MaybeUninit::<libc::timex>::zeroed();
    // SAFETY: a zeroed timex has modes = 0: adjtimex only reads the clock state into it.
    let state = unsafe { libc::adjtimex(tx.as_mut_ptr()) };
    if state < 0 {
        return None;
    }
    Some(state != libc::TIME_ERROR)
}

/// Whether the kernel would let us send to `to` (a route exists; broadcast needs
/// SO_BROADCAST), and from which local address. A UDP `connect` checks both and sends
/// nothing. A default route satisfies it: the source address shows which interface.
pub fn probe_route(
    bind: SocketAddr,
    to: SocketAddr,
    broadcast: bool,
) -> Result<std::net::IpAddr, String> {
    let local: SocketAddr = match (bind, to) {
        (SocketAddr::V4(_), SocketAddr::V4(_)) => (std::net::Ipv4Addr::UNSPECIFIED, 0).into(),
        _ => (std::net::Ipv6Addr::UNSPECIFIED, 0).into(),
    };
    let s = UdpSocket::bind(local).map_err(|e| e.to_string())?;
    s.set_broadcast(broadcast).map_err(|e| e.to_string())?;
    s.connect(to).map_err(|e| {
        if e.kind() == std::io::ErrorKind::PermissionDenied && !broadcast {
            format!("{e}: a broadcast address needs peers.broadcast = true")
        } else if e.raw_os_error() == Some(libc::ENETUNREACH) {
            format!(
                "{e}: no route; is the mesh radio's interface up with an address on that subnet?"
            )
        } else {
            e.to_string()
        }
    })?;
    s.local_addr().map(|a| a.ip()).map_err(|e| e.to_string())
}

pub(super) fn unix_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}
