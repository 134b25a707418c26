"""Benchmark of MAVLink 2 signing's cost on the service's link (printed, not asserted).

Times, per frame and in this process, what signing adds: signing an outgoing
SET_POSITION_TARGET_LOCAL_NED (pack signed minus pack unsigned) and checking an incoming
LOCAL_POSITION_NED (``Signer.check``: the SHA-256 and the stream's timestamp). The share of a
core is then that cost at the service's rates: 20 Hz setpoints and 1 Hz HEARTBEAT out, 20 Hz
positions, 20 Hz attitudes and about 10 Hz of everything else in (goal: ≤ 0.3 % of a core).

Run: ``.venv/bin/python bench/bench_signing.py``
"""

from __future__ import annotations

import time
from collections.abc import Callable

from fplir_companion.mavlink import codec
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.signing import Signer

KEY = bytes(range(32))
ROUNDS = 20
N = 2000
OUT_HZ = 21.0
IN_HZ = 50.0


def _best_us(fn: Callable[[], object]) -> float:
    """The best of ``ROUNDS`` batches of ``N`` calls, µs per call."""
    best = float("inf")
    for _ in range(ROUNDS):
        t0 = time.perf_counter()
        for _ in range(N):
            fn()
        best = min(best, (time.perf_counter() - t0) / N * 1e6)
    return best


def main() -> float:
    """Measure and print; the share of a core signing takes at those rates (%)."""
    plain = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    signed = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    Signer(KEY).install(signed)
    sp = codec.setpoint_message(codec.setpoint((0.2, 0.1, 0.0), 0.3, (0.0, 0.0, 0.0)), 1, 1)
    pack_plain_us = _best_us(lambda: sp.pack(plain))
    pack_signed_us = _best_us(lambda: sp.pack(signed))

    autopilot = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    Signer(KEY).install(autopilot)
    parser = mavlink2.MAVLink(None)
    frames = []
    for i in range(N):  # each signed, each newer than the one before: all accepted
        pos = mavlink2.MAVLink_local_position_ned_message(i, 1.0, 2.0, -3.0, 0.1, 0.2, 0.0)
        frames.append(parser.parse_buffer(pos.pack(autopilot))[0])
    check_us = float("inf")
    for _ in range(ROUNDS):
        checker = Signer(KEY)
        t0 = time.perf_counter()
        verdicts = [checker.check(m) for m in frames]
        check_us = min(check_us, (time.perf_counter() - t0) / N * 1e6)
        assert verdicts == [None] * N
    added_out_us = pack_signed_us - pack_plain_us
    share = (added_out_us * OUT_HZ + check_us * IN_HZ) / 1e6 * 100.0
    print(
        f"pack SET_POSITION_TARGET_LOCAL_NED: {pack_plain_us:.2f} µs unsigned, "
        f"{pack_signed_us:.2f} µs signed (+{added_out_us:.2f} µs)"
    )
    print(f"check one received frame's signature: {check_us:.2f} µs")
    print(
        f"signing at {OUT_HZ:g} frames/s out and {IN_HZ:g} in: {share:.4f} % of a core "
        "(goal <= 0.3 %)"
    )
    return share


if __name__ == "__main__":
    main()
