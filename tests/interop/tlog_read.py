"""Reads a cmufc .tlog with pymavlink's own log reader and prints what it found.

Usage: tlog_read.py FILE. Prints one JSON object: message counts by type, the number of
records, the first and last timestamps (s), and for GLOBAL_POSITION_INT from each
(sysid, compid) the count and the sums of lat, lon and relative_alt, so the Rust side can
compare field values, not only counts.
"""

import sys

from mavcheck import emit, mavutil  # sets MAVLINK20 before pymavlink loads


def main():
    path = sys.argv[1]
    m = mavutil.mavlink_connection(path, dialect="ardupilotmega", robust_parsing=False)
    counts = {}
    gpi = {}
    first = last = None
    bad = 0
    while True:
        msg = m.recv_match(blocking=False)
        if msg is None:
            break
        t = msg.get_type()
        if t == "BAD_DATA":
            bad += 1
            continue
        counts[t] = counts.get(t, 0) + 1
        ts = getattr(msg, "_timestamp", None)
        if ts is not None:
            first = ts if first is None else first
            last = ts
        if t == "GLOBAL_POSITION_INT":
            key = "%d/%d" % (msg.get_srcSystem(), msg.get_srcComponent())
            g = gpi.setdefault(key, [0, 0, 0, 0])
            g[0] += 1
            g[1] += msg.lat
            g[2] += msg.lon
            g[3] += msg.relative_alt
    emit({"counts": counts, "records": sum(counts.values()), "bad": bad,
          "first_s": first, "last_s": last, "gpi": gpi})


if __name__ == "__main__":
    main()
