"""``fplir-sitl``: the MAVLink endpoint of the simulator."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    del argv
    print("fplir-sitl: not yet built", file=sys.stderr)
    return 2
