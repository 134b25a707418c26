"""The entry point of ``fplir-sitl``: the built-in autopilot or the real ArduCopter.

Both share the command line (:func:`sitl.cli.parse_args`); ``--autopilot builtin`` runs
:func:`sitl.server.run_builtin`, ``--autopilot ardupilot``
:func:`fplir_companion.sim.ardupilot_sitl.run_ardupilot`. It lives here, above both, so that the
arrow between the packages points one way: this package imports ``sitl``, never the reverse.
"""

from __future__ import annotations

import sys

from sitl.cli import UsageError, parse_args
from sitl.server import run_builtin


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``fplir-sitl``; returns the exit code (2, one line, for a bad argument)."""
    try:
        config = parse_args(argv)
    except UsageError as exc:
        print(f"fplir-sitl: error: {exc}", file=sys.stderr)
        return 2
    if config.autopilot == "ardupilot":
        # Imported only for this mode: the built-in autopilot starts as fast as before.
        from fplir_companion.sim.ardupilot_sitl import run_ardupilot

        return run_ardupilot(config)
    return run_builtin(config)


if __name__ == "__main__":
    sys.exit(main())
