#!/usr/bin/env python3
"""A radio adapter written with pymavlink: sends link reports to a cmufc daemon.

Each report is one DATA96 frame (type 0xC1) from the vehicle's own system id and
component 68 (MAV_COMP_ID_TELEMETRY_RADIO), with the schema of core/src/linkq.rs
(LinkReport): version 1, the floor as int16 in 0.1 dBm, a peer count, then per peer its
system id and RSSI as int16 in 0.1 dBm, little endian. Sent at 2 Hz until --duration.
"""
import argparse
import struct
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--sysid", type=int, required=True)
    ap.add_argument("--floor-dbm", type=float, required=True)
    ap.add_argument("--peer", type=int, default=2)
    ap.add_argument("--rssi-dbm", type=float, default=-70.0)
    ap.add_argument("--duration", type=float, default=30.0)
    a = ap.parse_args()

    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    class Out:
        def write(self, b):
            sock.sendto(b, ("127.0.0.1", a.port))

    mav = mavlink2.MAVLink(Out(), srcSystem=a.sysid, srcComponent=68)
    payload = struct.pack("<BhB", 1, round(a.floor_dbm * 10), 1)
    payload += struct.pack("<Bh", a.peer, round(a.rssi_dbm * 10))
    data = list(payload) + [0] * (96 - len(payload))
    end = time.time() + a.duration
    sent = 0
    while time.time() < end:
        mav.data96_send(0xC1, len(payload), data)
        sent += 1
        time.sleep(0.5)
    print(f"sent {sent} link reports")


if __name__ == "__main__":
    main()
