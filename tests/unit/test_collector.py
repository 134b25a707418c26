"""The service's garbage-collector policy while flying (``service.collector``)."""

from __future__ import annotations

import gc
import weakref

from fplir_companion.service.collector import steady_collector


class _Node:
    def __init__(self) -> None:
        self.other: _Node | None = None


def test_objects_alive_at_entry_are_frozen_and_unfrozen_on_leaving() -> None:
    before = gc.get_freeze_count()
    alive = [_Node() for _ in range(100)]
    with steady_collector():
        frozen = gc.get_freeze_count()
        assert frozen >= before + len(alive)
        made_inside = [_Node() for _ in range(50)]
        # What the flight allocates stays with the collector.
        assert gc.get_freeze_count() == frozen
        assert all(gc.is_tracked(n) for n in made_inside)
    assert gc.get_freeze_count() == before
    del alive


def test_cycles_made_while_flying_are_still_collected() -> None:
    with steady_collector():
        a, b = _Node(), _Node()
        a.other, b.other = b, a
        ref = weakref.ref(a)
        del a, b
        gc.collect()
        assert ref() is None


def test_nested_uses_share_one_freeze_and_the_last_to_leave_unfreezes() -> None:
    before = gc.get_freeze_count()
    alive = [_Node() for _ in range(1000)]
    with steady_collector():
        with steady_collector():
            assert gc.get_freeze_count() >= before + len(alive)
        # One vehicle ended, another still flies: its objects stay frozen (frozen objects freed
        # by reference counting leave the count, so it is a lower bound).
        assert gc.get_freeze_count() >= before + len(alive)
    assert gc.get_freeze_count() == before
    del alive


def test_leaving_by_an_exception_unfreezes() -> None:
    before = gc.get_freeze_count()
    try:
        with steady_collector():
            raise RuntimeError("link lost")
    except RuntimeError:
        pass
    assert gc.get_freeze_count() == before
