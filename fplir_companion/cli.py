"""Command line: ``fplir-companion run|demo|compare|check|watch|plot|bench``."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    del argv
    print("fplir-companion: not yet built", file=sys.stderr)
    return 2
