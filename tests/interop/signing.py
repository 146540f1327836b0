"""MAVLink 2 signing with pymavlink's own implementation (tests/interop.rs runs it).

Usage:
  signing.py sign KEY_HEX TIMESTAMP   prints JSON: frames pymavlink signed with KEY (hex), one
                                      signed with another key, one unsigned
  signing.py verify KEY_HEX           reads hex frames (one per line) on stdin, parses them
                                      with pymavlink's signing on and prints JSON: what it
                                      accepted, and its signature counters
"""

import sys

from mavcheck import emit, mavlink2


def mav(key, srcsys=3, link_id=7, ts=0):
    m = mavlink2.MAVLink(None, srcSystem=srcsys, srcComponent=191)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key = key
        m.signing.link_id = link_id
        m.signing.sign_outgoing = True
        m.signing.timestamp = ts
    return m


def gpi(i):
    return mavlink2.MAVLink_global_position_int_message(
        1000 + 100 * i, 473977420 + i, 85455940, 588000, 100000, 100, -20, 0, 9000
    )


def sign(key, ts):
    m = mav(key, ts=ts)
    frames = [bytes(gpi(i).pack(m)).hex() for i in range(5)]
    other = mav(bytes(32 * [0x11]), srcsys=3, ts=ts + 10)
    wrong = bytes(gpi(9).pack(other)).hex()
    plain = bytes(gpi(10).pack(mav(None))).hex()
    emit({"signed": frames, "wrong_key": wrong, "unsigned": plain})


def verify(key):
    m = mav(key)
    m.signing.sign_outgoing = False
    accepted = []
    bad = 0
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        msgs = m.parse_buffer(bytes.fromhex(line)) or []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                bad += 1
            else:
                accepted.append([msg.get_type(), msg.get_srcSystem(), getattr(msg, "time_boot_ms", -1)])
    s = m.signing
    emit(
        {
            "accepted": accepted,
            "bad_data": bad,
            "goodsig": s.goodsig_count,
            "badsig": s.badsig_count,
            "unsigned": s.unsigned_count,
            "reject_timestamp": s.reject_count,
        }
    )


def main():
    mode, key = sys.argv[1], bytes.fromhex(sys.argv[2])
    if mode == "sign":
        sign(key, int(sys.argv[3]))
    else:
        verify(key)


if __name__ == "__main__":
    main()
