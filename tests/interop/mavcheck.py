"""Shared helpers of the pymavlink interoperability scripts (tests/interop.rs runs them).

pymavlink is an implementation that is not ours: everything here decodes and re-encodes
with its generated ardupilotmega dialect, never with anything from the Rust side.
"""

import json
import math
import os
import sys

# pymavlink picks MAVLink 1 or 2 from this variable when the dialect module is loaded, so it
# must be set before the first pymavlink import. cmufc speaks MAVLink 2 only (it drops
# MAVLink 1 frames), as PX4 and ArduPilot do on their companion links.
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

STX_V2 = 0xFD
EARTH_RADIUS_M = 6378137.0


def log(*args):
    """Progress to stderr (stdout carries the protocol with the Rust test)."""
    print(*args, file=sys.stderr, flush=True)


def emit(obj):
    """One JSON line on stdout: the result the Rust test asserts on."""
    sys.stdout.write(json.dumps(obj, sort_keys=True) + "\n")
    sys.stdout.flush()


def connect(device, source_system, source_component):
    """A pymavlink connection that raises on bad frames (robust_parsing=False)."""
    conn = mavutil.mavlink_connection(
        device,
        dialect="ardupilotmega",
        source_system=source_system,
        source_component=source_component,
        robust_parsing=False,
    )
    # mavlink_connection applies robust_parsing to log files only; sockets start robust
    # (bad frames become BAD_DATA messages). Strict: a bad frame raises MAVError.
    conn.robust_parsing = False
    conn.mav.robust_parsing = False
    return conn


def drain(conn, on_msg, on_error, limit=5000):
    """Decodes everything that has arrived: calls on_msg(msg) per message and
    on_error(text) per frame pymavlink refused (an exception, or BAD_DATA). Stops when
    the socket is empty and the parser makes no progress (or after `limit` calls)."""
    for _ in range(limit):
        mav = conn.mav
        before = (mav.total_bytes_received, mav.buf_len())
        try:
            m = conn.recv_msg()
        except Exception as e:  # MAVError: bad CRC, unknown id, bad prefix or flags
            on_error("%s: %s" % (type(e).__name__, e))
            continue
        if m is not None:
            if m.get_type() == "BAD_DATA":
                on_error("BAD_DATA: %s" % getattr(m, "reason", ""))
            else:
                on_msg(m)
            continue
        # None: no new datagram and no complete frame, or a byte skipped after a bad
        # prefix (the strict parser reports it once and then skips silently).
        if (conn.mav.total_bytes_received, conn.mav.buf_len()) == before or conn.mav.buf_len() == 0:
            return


def repack_mismatch(msg):
    """Re-encodes a received message with pymavlink, with the received header (system,
    component, sequence), and compares the bytes. Both sides truncate trailing zero bytes
    of MAVLink 2 payloads and zero extension fields are truncated away, so the frames must
    be identical. Returns None, or a description of the difference."""
    orig = bytes(msg.get_msgbuf())
    mav = mavlink2.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent())
    mav.seq = msg.get_seq()
    # pack() overwrites the message's buffer; orig was copied first.
    again = bytes(msg.pack(mav))
    if again == orig:
        return None
    return "%s: received %s, pymavlink re-encodes %s" % (msg.get_type(), orig.hex(), again.hex())


def frame_problems(msg):
    """Framing checks every received frame must pass: MAVLink 2, no unknown flags."""
    buf = msg.get_msgbuf()
    out = []
    if not buf or buf[0] != STX_V2:
        out.append("%s: not a MAVLink 2 frame (STX %#x)" % (msg.get_type(), buf[0] if buf else -1))
    h = msg.get_header()
    if getattr(h, "incompat_flags", 0) & ~mavlink2.MAVLINK_IFLAG_SIGNED:
        out.append("%s: unknown incompat_flags %#x" % (msg.get_type(), h.incompat_flags))
    return out


def ne_of(lat_deg, lon_deg, origin_lat, origin_lon):
    """North, east in metres of a point from the origin (equirectangular: fine for km)."""
    n = math.radians(lat_deg - origin_lat) * EARTH_RADIUS_M
    e = math.radians(lon_deg - origin_lon) * EARTH_RADIUS_M * math.cos(math.radians(origin_lat))
    return n, e


def latlon_of(north, east, origin_lat, origin_lon):
    """Inverse of ne_of, degrees."""
    lat = origin_lat + math.degrees(north / EARTH_RADIUS_M)
    lon = origin_lon + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(origin_lat))))
    return lat, lon


def finite(*xs):
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


class Problems:
    """A bounded list of problem descriptions with a total count."""

    def __init__(self, keep=25):
        self.keep = keep
        self.count = 0
        self.items = []

    def add(self, text):
        self.count += 1
        if len(self.items) < self.keep:
            self.items.append(text)

    def json(self):
        return {"count": self.count, "first": self.items}
