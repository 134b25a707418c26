"""The one way integration tests wait: poll a condition against a deadline, fail with what.

A hung test is a failed test, and a wait is on state (a message seen, a phase reached, vehicle
time passed), never a fixed sleep. ``wait_until`` is for tests on the event loop (it yields to
the service between polls and fails early if the service task died); ``wait_until_blocking``
for threads and blocking clients.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import pytest

T = TypeVar("T")


async def wait_until(
    cond: Callable[[], T],
    timeout_s: float,
    what: str,
    task: asyncio.Task[Any] | None = None,
    poll_s: float = 0.02,
) -> T:
    """Poll ``cond`` until it is truthy (returned) or ``timeout_s`` passes (the test fails).

    With ``task``, a task that ends meanwhile raises its own error, or fails the test.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if task is not None and task.done():
            task.result()  # a failed service raises here, with its own error
            pytest.fail(f"the service ended while waiting for {what}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(poll_s)


def wait_until_blocking(
    cond: Callable[[], T], timeout_s: float, what: str, poll_s: float = 0.01
) -> T:
    """``wait_until`` for code off the event loop: blocks this thread between polls."""
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        pause.wait(poll_s)
