"""How the integration tests share the machine when ``make test`` runs them on parallel
workers (pytest-xdist, ``--dist loadgroup``).

Paced tests measure a rule of the service's own wall clock against the vehicle's: the
stale-telemetry timeout with the link cut, the watchdog's gaps, an abort's braking at 1x, a
fleet's rates, a restart after SIGKILL. They run one at a time, on one worker, in one xdist
group (``paced``). Flights judged by their figures in our SITL fly in lockstep
(``fplir-sitl --lockstep``) and do not mind the load; they share the other workers with the
rest. The longest go first, so that the run does not end with one worker still flying a
two-minute mission while the others are idle.
"""

from __future__ import annotations

import pytest

#: Modules whose tests are paced (module doc), longest first: the line-fault cuts at 1x take
#: about 110 s, the restarts 80 s, the watchdog over a mission 30 s.
PACED = (
    "test_line_faults.py",
    "test_restart_resume.py",
    "test_service_notify.py",
    "test_fleet_zenoh.py",
    "test_service_safety.py",
    "test_commands_sitl.py",
    "test_send_errors.py",
    "test_fleet_verdict.py",
)
#: Single paced tests of other modules, run in the same group after those: ArduCopter's AUTO
#: beside improved on paper-abc, whose path times (within 0.15 s of each other) both move by a
#: second when the host is saturated.
PACED_TESTS = ("test_improved_follows_paper_abc_tighter_than_auto_in_no_more_time",)
#: Then the longest of the others (measured at ``-n 3`` on two cores: the two-spans mission
#: 80 s, the ArduCopter comparison at 0.2 m/s 40 s, zigzag-sharp beside traditional 45 s).
LONGEST_FIRST = (
    *PACED,
    "test_work_cycle.py",
    "test_cycle_ardupilot.py",
    "test_compare_ardupilot.py",
    "test_service_paths.py",
)


def _paced_test(item: pytest.Item) -> bool:
    return getattr(item, "originalname", item.name) in PACED_TESTS


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in PACED or _paced_test(item):
            item.add_marker(pytest.mark.xdist_group("paced"))

    def rank(item: pytest.Item) -> int:
        name = item.path.name
        if _paced_test(item):
            return len(PACED)  # right after the paced modules
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: within a module, and for the rest, the collected order
