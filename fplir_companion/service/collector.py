"""The garbage collector while flying: short pauses only.

CPython's cyclic collector walks every tracked object of the process in a full (generation 2)
collection. The service itself allocates little per step, but everything imported before the
flight (pymavlink's message classes, numpy, the configuration, and in a test or a simulated
flight the whole test process) is walked each time: 47-77 ms measured in one in-process flight
here. At 20 Hz that is one to two setpoints missed; against a simulator running 10x faster than
wall time it is 0.5-0.8 s of vehicle time without a setpoint, several centimetres at a corner.

``steady_collector`` collects once before the flight and then freezes (``gc.freeze``) every
object alive at that moment: later collections walk only what the flight itself allocated (its
samples and events), a pause of a millisecond or so, while garbage is still collected as usual.
Leaving it unfreezes them again, so a process that flies many times (the tests, a fleet) does
not keep its start-up objects frozen for ever. Nested and concurrent uses (several vehicles in
one process) share one freeze: the last to leave unfreezes.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator

_depth = 0


@contextlib.contextmanager
def steady_collector() -> Iterator[None]:
    """Collect, freeze what is alive, and unfreeze on leaving (module doc)."""
    global _depth
    if _depth == 0:
        gc.collect()
    # Freeze again on every entry: a vehicle starting beside one already flying freezes its own
    # start-up objects too.
    gc.freeze()
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0:
            gc.unfreeze()
