"""A ground station made of pymavlink, listening to `cmufc sitl --gcs 127.0.0.1:PORT`.

Every frame must decode with pymavlink's parser (robust_parsing=False: a bad CRC, an
unknown message id or a short frame raises), be MAVLink 2, re-encode byte for byte, and
carry plausible values: system ids from --sysids, component 1, positions near the
scenario origin, PX4 or ArduPilot heartbeats whose custom_mode pymavlink itself names.

Like QGroundControl it answers the vehicles at the address they stream from: a GCS
HEARTBEAT at 1 Hz, optionally REQUEST_DATA_STREAM (what MAVProxy sends ArduPilot), and
one COMPONENT_ARM_DISARM probe per vehicle, whose COMMAND_ACK (and STATUSTEXT) must come
back decodable.

With --role peer it listens passively to the daemons' peer link instead (what `cmufc run`
sends the radio hub: HEARTBEAT, GLOBAL_POSITION_INT, DEBUG_VECT "SLOT", STATUSTEXT from
component 191), with the same decoding checks.

Protocol with the Rust test: "listening" on stdout once the socket is bound, then one JSON
summary line at the end. Progress goes to stderr. Exit 0 whenever a summary was printed.
"""

import argparse
import math
import select
import signal
import socket
import struct
import sys
import time

sys.dont_write_bytecode = True  # no __pycache__ in the source tree
import mavcheck  # noqa: E402
from mavcheck import Problems, log, mavlink2, mavutil  # noqa: E402

EXPECTED_AUTOPILOT = {
    "px4": mavlink2.MAV_AUTOPILOT_PX4,
    "ardupilot": mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--port", type=int, required=True, help="UDP port to listen on (127.0.0.1)")
    ap.add_argument("--seconds", type=float, default=6.0, help="listen this long after the first frame (wall)")
    ap.add_argument("--timeout", type=float, default=30.0, help="give up if no frame arrives within this (wall)")
    ap.add_argument("--sysids", default="1,2,3,4,5", help="system ids that must all be heard")
    ap.add_argument("--autopilot", choices=sorted(EXPECTED_AUTOPILOT), default="px4")
    ap.add_argument("--origin", default="47.397742,8.545594,488", help="lat,lon,alt_m of the scenario origin")
    ap.add_argument("--max-offset-m", type=float, default=5000.0, help="positions farther from the origin are implausible")
    ap.add_argument("--probe-arm", action="store_true", help="send each vehicle one COMPONENT_ARM_DISARM(arm)")
    ap.add_argument("--request-streams", type=int, default=0, metavar="HZ", help="send REQUEST_DATA_STREAM(ALL, HZ) to each vehicle")
    ap.add_argument(
        "--role",
        choices=["gcs", "peer"],
        default="gcs",
        help="gcs: vehicles' FC streams (component 1); peer: daemons' peer-link frames (component 191), received passively",
    )
    ap.add_argument("--until-signal", action="store_true", help="listen until SIGTERM or SIGINT instead of --seconds")
    a = ap.parse_args()

    want_sysids = sorted(int(s) for s in a.sysids.split(","))
    olat, olon, oalt = (float(x) for x in a.origin.split(","))
    want_ap = EXPECTED_AUTOPILOT[a.autopilot]
    peer = a.role == "peer"
    want_comp = 191 if peer else 1
    stop = [False]
    if a.until_signal:

        def on_signal(signum, frame):
            stop[0] = True

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)

    conn = mavcheck.connect("udpin:127.0.0.1:%d" % a.port, source_system=255, source_component=190)
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    # Remember who sent each datagram: vehicles are answered at the address they stream from.
    # A datagram carries several frames of one vehicle (as PX4 and ArduPilot send on UDP):
    # the next one is read only once the parser has taken every frame of the last, so
    # last_from stays the address of the frame being parsed.
    last_from = [None]
    declined_at = [None]

    def recv(n=None):
        held = conn.mav.buf_len()
        if held > 0 and declined_at[0] != held:
            declined_at[0] = held
            return b""
        declined_at[0] = None
        try:
            data, addr = conn.port.recvfrom(65535)
        except BlockingIOError:
            return b""
        last_from[0] = addr
        return data

    conn.recv = recv
    print("listening", flush=True)

    counts = {}
    per_sys = {}
    addr_of = {}
    sim_ms = {}  # sysid -> latest time_boot_ms
    first_last = {}  # (sysid, type) -> [first sim ms, last sim ms, n]
    last_tboot = {}  # (sysid, type) -> time_boot_ms, must not go backwards
    modes = {}
    armed_seen = {}
    acks = []
    texts = []
    plans = {}  # sysid -> (action, home known, [loss_s, delay_s, speed, north, east])
    errors = Problems()
    implausible = Problems()
    repack = Problems()
    framing = Problems()
    last_seq = {}
    probed = set()
    requested = set()
    gcs_seq = [0]

    def send(msg, addr):
        buf = msg.pack(conn.mav)
        conn.mav.seq = (conn.mav.seq + 1) % 256
        conn.port.sendto(buf, addr)
        gcs_seq[0] += 1

    def bad(text):
        implausible.add(text)

    def check(m, sysid):
        t = m.get_type()
        if t == "HEARTBEAT" and peer:
            # The companion's heartbeat: custom_mode carries the readiness bitmask.
            if m.type != mavlink2.MAV_TYPE_ONBOARD_CONTROLLER or m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                bad("HEARTBEAT %d: type %d autopilot %d, expected ONBOARD_CONTROLLER/INVALID" % (sysid, m.type, m.autopilot))
            if m.mavlink_version != 3:
                bad("HEARTBEAT %d: mavlink_version %d" % (sysid, m.mavlink_version))
        elif t == "HEARTBEAT":
            if m.autopilot != want_ap:
                bad("HEARTBEAT %d: autopilot %d, expected %d" % (sysid, m.autopilot, want_ap))
            if m.type != mavlink2.MAV_TYPE_QUADROTOR:
                bad("HEARTBEAT %d: type %d, expected QUADROTOR" % (sysid, m.type))
            if m.mavlink_version != 3:
                bad("HEARTBEAT %d: mavlink_version %d" % (sysid, m.mavlink_version))
            if not m.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                bad("HEARTBEAT %d: custom mode flag not set (base_mode %#x)" % (sysid, m.base_mode))
            if m.system_status > mavlink2.MAV_STATE_FLIGHT_TERMINATION:
                bad("HEARTBEAT %d: system_status %d" % (sysid, m.system_status))
            name = mavutil.mode_string_v10(m)
            if name == "UNKNOWN" or name.startswith("Mode("):
                bad("HEARTBEAT %d: pymavlink cannot name custom_mode %#x" % (sysid, m.custom_mode))
            ms = modes.setdefault(sysid, [])
            if not ms or ms[-1] != name:
                ms.append(name)
            armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            armed_seen.setdefault(sysid, [])
            if not armed_seen[sysid] or armed_seen[sysid][-1] != armed:
                armed_seen[sysid].append(armed)
        elif t == "GLOBAL_POSITION_INT":
            n, e = mavcheck.ne_of(m.lat * 1e-7, m.lon * 1e-7, olat, olon)
            if m.lat == 0 and m.lon == 0 or math.hypot(n, e) > a.max_offset_m:
                bad("GLOBAL_POSITION_INT %d: %d, %d is %.0f m from the origin" % (sysid, m.lat, m.lon, math.hypot(n, e)))
            if abs(m.alt * 1e-3 - oalt) > 1000:
                bad("GLOBAL_POSITION_INT %d: alt %d mm AMSL" % (sysid, m.alt))
            if not -10_000 <= m.relative_alt <= 1_000_000:
                bad("GLOBAL_POSITION_INT %d: relative_alt %d mm" % (sysid, m.relative_alt))
            if not (m.hdg == 65535 or m.hdg < 36000):
                bad("GLOBAL_POSITION_INT %d: hdg %d" % (sysid, m.hdg))
            if max(abs(m.vx), abs(m.vy), abs(m.vz)) > 5000:
                bad("GLOBAL_POSITION_INT %d: speed %d %d %d cm/s" % (sysid, m.vx, m.vy, m.vz))
        elif t == "LOCAL_POSITION_NED":
            if not mavcheck.finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
                bad("LOCAL_POSITION_NED %d: non-finite" % sysid)
            elif max(abs(m.x), abs(m.y)) > a.max_offset_m or abs(m.z) > 1000:
                bad("LOCAL_POSITION_NED %d: %.1f %.1f %.1f" % (sysid, m.x, m.y, m.z))
        elif t == "SYS_STATUS":
            if not -1 <= m.battery_remaining <= 100:
                bad("SYS_STATUS %d: battery_remaining %d" % (sysid, m.battery_remaining))
            if m.load > 1000 or m.drop_rate_comm > 10000:
                bad("SYS_STATUS %d: load %d drop_rate_comm %d" % (sysid, m.load, m.drop_rate_comm))
            if m.onboard_control_sensors_enabled & ~m.onboard_control_sensors_present:
                bad("SYS_STATUS %d: sensors enabled but not present" % sysid)
        elif t == "EXTENDED_SYS_STATE":
            if m.landed_state > mavlink2.MAV_LANDED_STATE_LANDING or m.vtol_state > mavlink2.MAV_VTOL_STATE_FW:
                bad("EXTENDED_SYS_STATE %d: landed %d vtol %d" % (sysid, m.landed_state, m.vtol_state))
        elif t == "HOME_POSITION":
            n, e = mavcheck.ne_of(m.latitude * 1e-7, m.longitude * 1e-7, olat, olon)
            if math.hypot(n, e) > a.max_offset_m or abs(m.altitude * 1e-3 - oalt) > 1000:
                bad("HOME_POSITION %d: %d %d %d" % (sysid, m.latitude, m.longitude, m.altitude))
            if not mavcheck.finite(m.x, m.y, m.z):
                bad("HOME_POSITION %d: non-finite local position" % sysid)
        elif t == "COMMAND_ACK":
            acks.append({"sysid": sysid, "command": m.command, "result": m.result})
            if m.result not in mavlink2.enums["MAV_RESULT"]:
                bad("COMMAND_ACK %d: result %d is not a MAV_RESULT" % (sysid, m.result))
        elif t == "DEBUG_VECT":
            # The daemon's slot (x north, y east, metres) and formation scale (z).
            if m.name != "SLOT" or not mavcheck.finite(m.x, m.y, m.z):
                bad("DEBUG_VECT %d: name %r, %r %r %r" % (sysid, m.name, m.x, m.y, m.z))
            elif math.hypot(m.x, m.y) > a.max_offset_m or not 0.0 < m.z <= 2.0:
                bad("DEBUG_VECT %d: slot %.1f %.1f scale %.3f" % (sysid, m.x, m.y, m.z))
        elif t == "POSITION_TARGET_LOCAL_NED":
            # The companion's last velocity setpoint to its FC (docs/algorithm.md 3.22):
            # velocity only, local NED, a multicopter's speed.
            if m.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED or m.type_mask != 0x0DC7:
                bad("POSITION_TARGET_LOCAL_NED %d: frame %d mask %#x" % (sysid, m.coordinate_frame, m.type_mask))
            elif not mavcheck.finite(m.vx, m.vy, m.vz) or math.hypot(m.vx, m.vy) > 100.0:
                bad("POSITION_TARGET_LOCAL_NED %d: velocity %r %r %r" % (sysid, m.vx, m.vy, m.vz))
        elif t == "V2_EXTENSION" and m.message_type == 0x8C40:
            # The companion's silent plan (core/src/gossip.rs SilentPlan): version 1, an
            # action 0-2, times and a speed (< 0: unknown), a home within 100 km.
            p = bytes(m.payload)
            f = [struct.unpack_from("<f", p, i)[0] for i in (4, 8, 12, 16, 20)]
            if p[0] != 1 or p[1] > 2 or not mavcheck.finite(*f):
                bad("V2_EXTENSION %d: silent plan version %d action %d %r" % (sysid, p[0], p[1], f))
            elif f[0] > 60.0 or f[1] > 25.0 or f[2] > 50.0 or max(abs(f[3]), abs(f[4])) > 1e5:
                bad("V2_EXTENSION %d: silent plan values %r" % (sysid, f))
            plans[sysid] = (p[1], p[2] & 1, f)
        elif t == "V2_EXTENSION":
            # The companion's swarm status (core/src/gossip.rs): local-use type 0x8C3F,
            # version 1, n vehicles, ages and an occupant list of n bytes each.
            p = bytes(m.payload)
            n = p[16] if len(p) > 16 else 0
            if m.message_type != 0x8C3F or p[0] != 1 or not 0 < n <= 116:
                bad("V2_EXTENSION %d: type %#x version %d n %d" % (sysid, m.message_type, p[0], n))
            elif any(v != 255 and v >= n for v in p[17 + n:17 + 2 * n]):
                bad("V2_EXTENSION %d: occupant list %r" % (sysid, list(p[17 + n:17 + 2 * n])))
        elif t == "STATUSTEXT":
            texts.append({"sysid": sysid, "severity": m.severity, "text": m.text})
            if m.severity > mavlink2.MAV_SEVERITY_DEBUG or not m.text or not m.text.isprintable():
                bad("STATUSTEXT %d: severity %d text %r" % (sysid, m.severity, m.text))
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            key = (sysid, t)
            if key in last_tboot and tb < last_tboot[key]:
                bad("%s %d: time_boot_ms went back %d -> %d" % (t, sysid, last_tboot[key], tb))
            last_tboot[key] = tb
            sim_ms[sysid] = max(sim_ms.get(sysid, 0), tb)

    st = {"t_first": None, "seq_gaps": 0}
    wall_first = {}

    def on_msg(m):
        if st["t_first"] is None:
            st["t_first"] = time.time()
        t = m.get_type()
        sysid, comp = m.get_srcSystem(), m.get_srcComponent()
        counts[t] = counts.get(t, 0) + 1
        per_sys.setdefault(str(sysid), {}).setdefault(t, 0)
        per_sys[str(sysid)][t] += 1
        for p in mavcheck.frame_problems(m):
            framing.add(p)
        d = mavcheck.repack_mismatch(m)
        if d:
            repack.add(d)
        if sysid not in want_sysids:
            bad("%s from unexpected system %d" % (t, sysid))
            return
        if comp != want_comp:
            bad("%s from system %d component %d (expected %d)" % (t, sysid, comp, want_comp))
        src = (sysid, comp)
        if src in last_seq and m.get_seq() != (last_seq[src] + 1) % 256:
            st["seq_gaps"] += 1
        last_seq[src] = m.get_seq()
        addr_of.setdefault(sysid, last_from[0])
        wall_first.setdefault(sysid, time.time())
        check(m, sysid)
        # Rates in the vehicle's clock: counted once its time_boot_ms is known.
        if sysid in sim_ms:
            fl = first_last.setdefault((sysid, t), [sim_ms[sysid], None, 0])
            fl[1] = sim_ms[sysid]
            fl[2] += 1
        if t == "HEARTBEAT" and not peer:
            addr = addr_of[sysid]
            if a.request_streams and sysid not in requested:
                requested.add(sysid)
                send(conn.mav.request_data_stream_encode(sysid, 1, mavlink2.MAV_DATA_STREAM_ALL, a.request_streams, 1), addr)
            if a.probe_arm and sysid not in probed:
                probed.add(sysid)
                send(conn.mav.command_long_encode(sysid, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), addr)

    def probe_pending():
        return a.probe_arm and any(armed_seen.get(s, [False])[-1] is True for s in probed)

    t_start = time.time()
    log("gcs_decode: listening on 127.0.0.1:%d" % a.port)
    next_hb = 0.0
    while True:
        now = time.time()
        if a.until_signal:
            if stop[0] or now - t_start > a.timeout:
                break
        elif st["t_first"] is None and now - t_start > a.timeout:
            break
        elif st["t_first"] is not None and now - st["t_first"] > a.seconds and not (
            probe_pending() and now - st["t_first"] <= a.timeout
        ):
            # With --probe-arm, on while a probed vehicle is still seen armed (until PX4's
            # preflight disarm), within --timeout: on a loaded machine the SITL runs slower
            # than its speedup, and the window alone once ended just before the disarm.
            break
        if now >= next_hb and not peer:
            next_hb = now + 1.0
            for sysid, addr in addr_of.items():
                send(conn.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE), addr)
        r, _, _ = select.select([conn.port], [], [], 0.05)
        if r:
            mavcheck.drain(conn, on_msg, errors.add)

    t_first = st["t_first"]
    wall = time.time() - (t_first or t_start)
    rates = {}
    for (sysid, t), (f, l, n) in first_last.items():
        if f is not None and l is not None and l > f and n > 1:
            rates.setdefault(t, []).append((n - 1) / ((l - f) / 1000.0))
    speed = []
    for sysid, ms in sim_ms.items():
        key = (sysid, "GLOBAL_POSITION_INT")
        if key in first_last and first_last[key][0] is not None and wall > 0:
            speed.append((ms - first_last[key][0]) / 1000.0 / max(1e-3, time.time() - wall_first[sysid]))
    heard = sorted(int(s) for s in per_sys)
    summary = {
        "counts": counts,
        "per_sysid": per_sys,
        "sysids": heard,
        "missing_sysids": [s for s in want_sysids if s not in heard],
        "errors": errors.json(),
        "total_receive_errors": conn.mav.total_receive_errors,
        "implausible": implausible.json(),
        "repack_mismatches": repack.json(),
        "framing": framing.json(),
        "seq_gaps": st["seq_gaps"],
        "modes": {str(k): v for k, v in modes.items()},
        "armed_transitions": {str(k): v for k, v in armed_seen.items()},
        "acks": acks,
        "statustexts": texts,
        "silent_plans": {str(k): v for k, v in plans.items()},
        "rates_sim_hz": {t: round(sum(v) / len(v), 2) for t, v in rates.items()},
        "sim_speed": round(sum(speed) / len(speed), 2) if speed else None,
        "wall_s": round(wall, 2),
        "frames_sent": gcs_seq[0],
        "pymavlink": getattr(mavutil, "__version__", None) or pymavlink_version(),
    }
    log("gcs_decode: %d frames of %d types from %s" % (sum(counts.values()), len(counts), heard))
    mavcheck.emit(summary)


def pymavlink_version():
    try:
        from importlib.metadata import version

        return version("pymavlink")
    except Exception:
        return None


if __name__ == "__main__":
    main()
