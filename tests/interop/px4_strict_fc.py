"""A small, strict PX4-like flight controller made of pymavlink, for a real `cmufc run`.

It is the FC side of the daemon's `fc.connection = "udpin:127.0.0.1:PORT"`: it sends to
that address (udpout) from system --sysid, component 1, and the daemon replies to it.

What it does, like PX4:
- HEARTBEAT at 1 Hz: MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR, custom_mode = main << 16 |
  sub << 24 (px4_custom_mode.h); it boots disarmed in AUTO.LOITER (main 4, sub 3);
- GLOBAL_POSITION_INT at 50 Hz (and LOCAL_POSITION_NED once requested) from a simple
  integrator of the velocity setpoints, while armed in OFFBOARD;
- COMMAND_LONG -> COMMAND_ACK (with PX4's target fields, a MAVLink 2 extension);
  SET_MESSAGE_INTERVAL sets the stream interval of messages 32 and 33;
- DO_SET_MODE to OFFBOARD (main 6) is TEMPORARILY_REJECTED, with a STATUSTEXT, unless
  SET_POSITION_TARGET_LOCAL_NED setpoints arrived for the last >= 1 s at >= 2 Hz (PX4's
  offboard proof of life); --reject-first-offboard also rejects the first request made
  with a good stream, to see the daemon try again;
- COMPONENT_ARM_DISARM(arm) is accepted only in OFFBOARD with a live setpoint stream.

What it checks (a violation ends the run at once, exit 1, with the reason):
- every frame decodes with pymavlink (robust_parsing=False), is MAVLink 2, re-encodes
  byte for byte, and comes from (--sysid, 191);
- the companion HEARTBEAT is MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID;
- commands target (--sysid, 1); arming is never forced and never asked outside OFFBOARD;
- every setpoint is velocity-only (type_mask 0x0DC7), MAV_FRAME_LOCAL_NED, for
  (--sysid, 1), finite and below 35 m/s;
- in OFFBOARD no setpoint gap exceeds 1 s (PX4's COM_OF_LOSS_T failsafe).

It exits 0 with a JSON report on stdout once it has seen SET_MESSAGE_INTERVAL requests,
setpoints before the first OFFBOARD request, OFFBOARD accepted, ARM accepted, climb
setpoints (vz < 0) armed in OFFBOARD and --cruise formation setpoints (horizontal speed
> 0.5 m/s) at altitude; exit 2 with the report after --timeout seconds.
"""

import argparse
import math
import select
import struct
import sys
import time

sys.dont_write_bytecode = True  # no __pycache__ in the source tree
import mavcheck  # noqa: E402
from mavcheck import Problems, log, mavlink2  # noqa: E402

MAIN_AUTO, SUB_LOITER = 4, 3
MAIN_OFFBOARD = 6
COMP_ONBOARD = 191
VELOCITY_ONLY_MASK = 0x0DC7
COM_OF_LOSS_T = 1.0
PROOF_OF_LIFE_S = 1.0
PROOF_OF_LIFE_HZ = 2.0
# The run is measured at this end from arrival times; the daemon measures it at its end
# in its own (FC-paced) clock: allow the two clocks and the loopback this much.
PROOF_TOLERANCE_S = 0.1
MAX_GAP_S = 1.0 / PROOF_OF_LIFE_HZ
MAX_SPEED = 35.0
FORCE_MAGIC = 21196.0


# The parameters it answers PARAM_REQUEST_READ with: PX4 v1.16 stock values, but for the
# offboard-loss action, Return (3) instead of Position (0): an integer PX4 sends byte-wise
# (its bits in the float field), which a cast would read as 4e-45.
PX4_PARAMS = {"MPC_TILTMAX_AIR": 45.0, "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_MAX": 12.0,
              "MPC_XY_VEL_I_ACC": 0.4, "COM_OBL_RC_ACT": 3, "COM_OF_LOSS_T": 1.0,
              "MPC_XY_CRUISE": 5.0}


def mode_name(main, sub):
    names = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
    auto = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
    if main == MAIN_AUTO:
        return "AUTO." + auto.get(sub, str(sub))
    return names.get(main, "MODE%d" % main)


def cmd_name(cmd):
    e = mavlink2.enums["MAV_CMD"].get(cmd)
    return e.name if e else str(cmd)


class Done(Exception):
    def __init__(self, result, reason, code):
        super().__init__(reason)
        self.result, self.reason, self.code = result, reason, code


class Fc:
    def __init__(self, a):
        self.a = a
        self.sysid = a.sysid
        self.olat, self.olon, self.oalt = (float(x) for x in a.origin.split(","))
        self.conn = mavcheck.connect("udpout:127.0.0.1:%d" % a.port, source_system=a.sysid, source_component=1)
        self.boot = time.monotonic()
        self.main, self.sub = MAIN_AUTO, SUB_LOITER
        self.armed = False
        self.pos = [a.start_north, a.start_east, 0.0]  # NED, m
        self.vel = [0.0, 0.0, 0.0]
        self.sp = None  # (v, t)
        self.run_first = None  # first setpoint of the current run (gaps <= MAX_GAP_S)
        self.run_count = 0
        self.run_max_gap = 0.0
        self.last_sp_t = None
        self.intervals = {33: 0.02, 32: None}  # message id -> s (None: off)
        self.next_due = {"hb": 0.0, 33: 0.0, 32: 0.0}
        self.rejected_first = False
        # report
        self.milestones = []
        self.commands = []
        self.offboard_requests = []
        self.interval_requests = []
        self.texts_from_daemon = []
        self.unexpected = {}
        self.param_reads = {}
        self.sp_counts = {"total": 0, "prestream": 0, "climb": 0, "cruise": 0, "in_offboard": 0}
        self.prestream_max_speed = 0.0
        self.max_offboard_gap = 0.0
        self.daemon_heartbeats = 0
        self.errors = Problems()
        self.repack = Problems()
        self.framing = Problems()
        self.offboard_requested = False
        self.max_alt = 0.0

    # ---- helpers ----

    def t(self):
        return time.monotonic() - self.boot

    def milestone(self, name):
        if not any(m["event"] == name for m in self.milestones):
            self.milestones.append({"event": name, "t": round(self.t(), 3)})
            log("px4_strict_fc: %7.3f %s" % (self.t(), name))

    def violation(self, why):
        raise Done("violation", why, 1)

    def custom_mode(self):
        return (self.main << 16) | (self.sub << 24)

    def in_offboard(self):
        return self.main == MAIN_OFFBOARD

    def stream_alive(self, now):
        return self.last_sp_t is not None and now - self.last_sp_t <= MAX_GAP_S

    def mav(self):
        return self.conn.mav

    # ---- outputs ----

    def send_heartbeat(self):
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        self.mav().heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, self.custom_mode(), status)

    def send_position(self, now):
        n, e, d = self.pos
        lat, lon = mavcheck.latlon_of(n, e, self.olat, self.olon)
        vn, ve, vd = self.vel
        hdg = 65535 if math.hypot(vn, ve) < 0.1 else int(math.degrees(math.atan2(ve, vn)) % 360 * 100) % 36000
        self.mav().global_position_int_send(
            int(now * 1000),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round((self.oalt - d) * 1000)),
            int(round(-d * 1000)),
            int(round(vn * 100)),
            int(round(ve * 100)),
            int(round(vd * 100)),
            hdg,
        )

    def send_local(self, now):
        self.mav().local_position_ned_send(int(now * 1000), *self.pos, *self.vel)

    def ack(self, cmd, result):
        # PX4 fills the MAVLink 2 extension fields target_system/component.
        self.mav().command_ack_send(cmd, result, 0, 0, self.sysid, COMP_ONBOARD)

    def text(self, severity, s):
        self.mav().statustext_send(severity, s.encode()[:50])

    # ---- inputs ----

    def on_message(self, m, now):
        t = m.get_type()
        for p in mavcheck.frame_problems(m):
            self.framing.add(p)
        d = mavcheck.repack_mismatch(m)
        if d:
            self.repack.add(d)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src != (self.sysid, COMP_ONBOARD):
            self.violation("%s from system %d component %d, expected (%d, %d)" % ((t,) + src + (self.sysid, COMP_ONBOARD)))
        if t == "HEARTBEAT":
            self.daemon_heartbeats += 1
            if m.type != mavlink2.MAV_TYPE_ONBOARD_CONTROLLER or m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                self.violation("companion HEARTBEAT type %d autopilot %d" % (m.type, m.autopilot))
            if m.mavlink_version != 3:
                self.violation("companion HEARTBEAT mavlink_version %d" % m.mavlink_version)
        elif t == "COMMAND_LONG":
            self.on_command(m, now)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self.on_setpoint(m, now)
        elif t == "PARAM_REQUEST_READ":
            self.on_param_read(m)
        elif t == "STATUSTEXT":
            self.texts_from_daemon.append({"t": round(now, 3), "severity": m.severity, "text": m.text})
        else:
            self.unexpected[t] = self.unexpected.get(t, 0) + 1

    def on_param_read(self, m):
        # PX4's stock horizontal limits; PX4 answers by name with its real index and does
        # not answer an unknown name (src/modules/mavlink/mavlink_parameters.cpp).
        if (m.target_system, m.target_component) != (self.sysid, 1):
            self.violation("PARAM_REQUEST_READ for (%d, %d)" % (m.target_system, m.target_component))
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
        self.param_reads[name] = self.param_reads.get(name, 0) + 1
        if m.param_index != -1:
            self.violation("PARAM_REQUEST_READ by index %d" % m.param_index)
        names = list(PX4_PARAMS)
        if name in PX4_PARAMS:
            v = PX4_PARAMS[name]
            if isinstance(v, int):
                value = struct.unpack("<f", struct.pack("<i", v))[0]
                kind = mavlink2.MAV_PARAM_TYPE_INT32
            else:
                value, kind = v, mavlink2.MAV_PARAM_TYPE_REAL32
            self.mav().param_value_send(name.encode(), value, kind, len(names), names.index(name))

    def on_setpoint(self, m, now):
        if m.type_mask != VELOCITY_ONLY_MASK:
            self.violation("setpoint type_mask %#06x, expected %#06x (velocity only)" % (m.type_mask, VELOCITY_ONLY_MASK))
        if m.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
            self.violation("setpoint coordinate_frame %d, expected MAV_FRAME_LOCAL_NED" % m.coordinate_frame)
        if m.target_system != self.sysid or m.target_component not in (0, 1):
            self.violation("setpoint for (%d, %d), expected (%d, 1)" % (m.target_system, m.target_component, self.sysid))
        v = [m.vx, m.vy, m.vz]
        if not mavcheck.finite(*v) or math.sqrt(sum(x * x for x in v)) > MAX_SPEED:
            self.violation("setpoint velocity %r" % v)
        c = self.sp_counts
        c["total"] += 1
        if self.last_sp_t is not None and now - self.last_sp_t <= MAX_GAP_S:
            self.run_count += 1
            self.run_max_gap = max(self.run_max_gap, now - self.last_sp_t)
        else:
            self.run_first, self.run_count, self.run_max_gap = now, 1, 0.0
        if self.in_offboard() and self.last_sp_t is not None:
            self.max_offboard_gap = max(self.max_offboard_gap, now - self.last_sp_t)
        self.last_sp_t = now
        self.sp = (v, now)
        horiz = math.hypot(m.vx, m.vy)
        if not self.offboard_requested:
            c["prestream"] += 1
            self.prestream_max_speed = max(self.prestream_max_speed, math.sqrt(sum(x * x for x in v)))
            self.milestone("prestream_setpoint")
        if self.in_offboard():
            c["in_offboard"] += 1
            if self.armed and m.vz < -0.1 and horiz < 0.01:
                c["climb"] += 1
                self.milestone("climb_setpoint")
            if self.armed and horiz > 0.5 and -self.pos[2] >= self.a.altitude_m - 1.5:
                c["cruise"] += 1
                self.milestone("cruise_setpoint")

    def on_command(self, m, now):
        cmd = m.command
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        entry = {
            "t": round(now, 3),
            "command": cmd,
            "name": cmd_name(cmd),
            "params": [x if mavcheck.finite(x) else str(x) for x in p],
            "confirmation": m.confirmation,
            "mode_before": mode_name(self.main, self.sub),
        }
        self.commands.append(entry)
        if m.target_system != self.sysid or m.target_component != 1:
            self.violation("%s for (%d, %d), expected (%d, 1)" % (cmd_name(cmd), m.target_system, m.target_component, self.sysid))
        R = mavlink2
        if cmd == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, us = p[0], p[1]
            self.interval_requests.append({"msg_id": msg_id, "interval_us": us})
            if msg_id in (32.0, 33.0) and (us in (-1.0, 0.0) or us > 0):
                self.intervals[int(msg_id)] = None if us == -1.0 else (0.02 if us == 0.0 else us * 1e-6)
                result = R.MAV_RESULT_ACCEPTED
                self.milestone("interval_request")
            else:
                result = R.MAV_RESULT_FAILED
        elif cmd == R.MAV_CMD_DO_SET_MODE:
            result = self.set_mode(p, now)
        elif cmd == R.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self.arm_disarm(p, now)
        else:
            result = R.MAV_RESULT_UNSUPPORTED
        entry["result"] = result
        self.ack(cmd, result)

    def set_mode(self, p, now):
        R = mavlink2
        if not int(p[0]) & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.violation("DO_SET_MODE without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: %r" % p[:3])
        main, sub = int(p[1]), int(p[2])
        if main != MAIN_OFFBOARD:
            if self.main == MAIN_OFFBOARD or self.armed:
                self.milestone("mode_%s" % mode_name(main, sub))
            self.main, self.sub = main, sub
            return R.MAV_RESULT_ACCEPTED
        self.offboard_requested = True
        run_s = now - self.run_first if self.stream_alive(now) else 0.0
        rate = (self.run_count - 1) / run_s if run_s > 0 else 0.0
        req = {"t": round(now, 3), "run_s": round(run_s, 3), "rate_hz": round(rate, 1), "max_gap_s": round(self.run_max_gap, 3)}
        self.offboard_requests.append(req)
        good = run_s >= PROOF_OF_LIFE_S - PROOF_TOLERANCE_S and rate >= PROOF_OF_LIFE_HZ
        if not good:
            req["result"] = R.MAV_RESULT_TEMPORARILY_REJECTED
            self.milestone("offboard_rejected")
            self.text(R.MAV_SEVERITY_CRITICAL, "Offboard not available: no setpoint stream")
            return R.MAV_RESULT_TEMPORARILY_REJECTED
        if self.a.reject_first_offboard and not self.rejected_first:
            self.rejected_first = True
            req["result"] = R.MAV_RESULT_TEMPORARILY_REJECTED
            self.milestone("offboard_rejected")
            self.text(R.MAV_SEVERITY_CRITICAL, "Offboard rejected once (interop test)")
            return R.MAV_RESULT_TEMPORARILY_REJECTED
        req["result"] = R.MAV_RESULT_ACCEPTED
        self.main, self.sub = MAIN_OFFBOARD, 0
        self.milestone("offboard_accepted")
        return R.MAV_RESULT_ACCEPTED

    def arm_disarm(self, p, now):
        R = mavlink2
        if round(p[1]) == FORCE_MAGIC:
            self.violation("forced arming/disarming (param2 21196)")
        action = round(p[0])
        if action == 1:
            if not self.in_offboard():
                self.violation("ARM requested in %s (only after OFFBOARD shows)" % mode_name(self.main, self.sub))
            if not self.stream_alive(now):
                self.text(R.MAV_SEVERITY_CRITICAL, "Arming denied: No offboard signal")
                return R.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed = True
            self.milestone("arm_accepted")
            return R.MAV_RESULT_ACCEPTED
        if action == 0:
            if -self.pos[2] > 0.1:
                return R.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed = False
            return R.MAV_RESULT_ACCEPTED
        return R.MAV_RESULT_UNSUPPORTED

    # ---- the loop ----

    def physics(self, dt, now):
        v = [0.0, 0.0, 0.0]
        if self.armed and self.in_offboard() and self.sp and now - self.sp[1] <= MAX_GAP_S:
            v = list(self.sp[0])
        for i in range(3):
            self.pos[i] += v[i] * dt
        if self.pos[2] > 0.0:
            self.pos[2] = 0.0
            v[2] = min(v[2], 0.0)
        self.vel = v
        self.max_alt = max(self.max_alt, -self.pos[2])

    def check(self, now):
        if self.in_offboard() and self.last_sp_t is not None and now - self.last_sp_t > COM_OF_LOSS_T:
            self.violation("OFFBOARD setpoint stream lost for %.2f s (COM_OF_LOSS_T %.1f s)" % (now - self.last_sp_t, COM_OF_LOSS_T))
        c = self.sp_counts
        names = {m["event"] for m in self.milestones}
        need = {"interval_request", "prestream_setpoint", "offboard_accepted", "arm_accepted", "climb_setpoint"}
        if self.a.cruise > 0:
            need.add("cruise_setpoint")
        if need <= names and c["climb"] >= 5 and c["cruise"] >= self.a.cruise:
            raise Done("ok", "all milestones seen", 0)

    def run(self):
        deadline = self.a.timeout
        last = self.t()
        while True:
            now = self.t()
            if now > deadline:
                names = {m["event"] for m in self.milestones}
                raise Done("timeout", "timeout after %.0f s; milestones %s" % (self.a.timeout, sorted(names)), 2)
            self.physics(now - last, now)
            last = now
            if now >= self.next_due["hb"]:
                self.next_due["hb"] = now + 1.0
                self.send_heartbeat()
            for mid, send in ((33, self.send_position), (32, self.send_local)):
                iv = self.intervals[mid]
                if iv is not None and now >= self.next_due[mid]:
                    self.next_due[mid] = max(self.next_due[mid] + iv, now)
                    send(now)
            due = min([self.next_due["hb"]] + [self.next_due[k] for k in (32, 33) if self.intervals[k]])
            select.select([self.conn.port], [], [], max(0.0, min(0.005, due - self.t())))
            mavcheck.drain(self.conn, lambda m: self.on_message(m, self.t()), self.errors.add)
            self.check(self.t())

    def report(self, d):
        return {
            "result": d.result,
            "reason": d.reason,
            "sysid": self.sysid,
            "reject_first_offboard": self.a.reject_first_offboard,
            "milestones": self.milestones,
            "commands": self.commands,
            "offboard_requests": self.offboard_requests,
            "interval_requests": self.interval_requests,
            "setpoints": self.sp_counts,
            "prestream_max_speed": round(self.prestream_max_speed, 3),
            "max_offboard_gap_s": round(self.max_offboard_gap, 3),
            "daemon_heartbeats": self.daemon_heartbeats,
            "statustexts_from_daemon": self.texts_from_daemon,
            "unexpected_types": self.unexpected,
            "param_reads": self.param_reads,
            "errors": self.errors.json(),
            "total_receive_errors": self.conn.mav.total_receive_errors,
            "repack_mismatches": self.repack.json(),
            "framing": self.framing.json(),
            "final_mode": mode_name(self.main, self.sub),
            "armed": self.armed,
            "final_ned": [round(x, 2) for x in self.pos],
            "max_alt_m": round(self.max_alt, 2),
            "elapsed_s": round(self.t(), 2),
            "frames_sent": self.conn.mav.total_packets_sent,
        }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, required=True, help="the daemon's udpin port on 127.0.0.1")
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--origin", default="47.397742,8.545594,488", help="lat,lon,alt_m of the mission origin")
    ap.add_argument("--start-north", type=float, default=0.0)
    ap.add_argument("--start-east", type=float, default=0.0)
    ap.add_argument("--altitude-m", type=float, required=True, help="the mission's H (cruise setpoints count from H - 1.5 m)")
    ap.add_argument("--cruise", type=int, default=20, help="formation setpoints to see at altitude (0: stop after the climb)")
    ap.add_argument("--reject-first-offboard", action="store_true")
    ap.add_argument("--timeout", type=float, default=60.0, help="wall seconds")
    a = ap.parse_args()
    fc = Fc(a)
    log("px4_strict_fc: system %d -> udp 127.0.0.1:%d" % (a.sysid, a.port))
    try:
        fc.run()
    except Done as d:
        if d.code:
            log("px4_strict_fc: %s: %s" % (d.result, d.reason))
        mavcheck.emit(fc.report(d))
        sys.exit(d.code)
    except KeyboardInterrupt:
        d = Done("interrupted", "interrupted", 3)
        mavcheck.emit(fc.report(d))
        sys.exit(3)


if __name__ == "__main__":
    main()
