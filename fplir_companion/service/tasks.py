"""How the service's task groups end: the failure of one task, not the group that carries it."""

from __future__ import annotations

import asyncio


def first_failure(eg: BaseExceptionGroup[BaseException]) -> BaseException:
    """The exception that ended a ``TaskGroup``: the first that is not the cancellation of a
    sibling (the group cancels the others when one task fails), else the first of all."""
    return next(
        (e for e in eg.exceptions if not isinstance(e, asyncio.CancelledError)),
        eg.exceptions[0],
    )
