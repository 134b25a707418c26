"""A ground station's pause of the work cycle's line phases: when it began, who asked, and how
long it has held the current phase (pure: every time is an argument, vehicle time).

A line phase's deadline (``service.cycle_runner``) is measured without the time it was paused:
a walk held for ten minutes by an operator has not run out of its own time. The paused time is
counted per phase: a pause that goes on into the next phase (a landing paused after its
touchdown goes on to ON_LINE, where it holds the cycle) counts there from the phase's start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class LinePause:
    """The pause of the current line phase.

    Attributes
    ----------
    since_s:
        Vehicle time the pause began, or when the phase it holds began (NaN: not paused).
    held_s:
        Paused time of the current phase before ``since_s`` (s).
    operator:
        Who paused it ("" when not paused).
    """

    since_s: float = math.nan
    held_s: float = 0.0
    operator: str = ""

    @property
    def paused(self) -> bool:
        """Whether a pause holds the phase."""
        return not math.isnan(self.since_s)

    def start(self, now_s: float, operator: str) -> None:
        """Paused at vehicle time ``now_s`` by ``operator`` (no change when already paused)."""
        if not self.paused:
            self.since_s, self.operator = now_s, operator

    def end(self, now_s: float) -> float:
        """Resumed at ``now_s``: the length of this pause in the current phase (s; 0 when not
        paused)."""
        if not self.paused:
            return 0.0
        length_s = max(now_s - self.since_s, 0.0)
        self.held_s += length_s
        self.since_s, self.operator = math.nan, ""
        return length_s

    def paused_s(self, now_s: float) -> float:
        """The current phase's paused time up to ``now_s`` (s)."""
        if not self.paused:
            return self.held_s
        return self.held_s + max(now_s - self.since_s, 0.0)

    def new_phase(self, now_s: float) -> None:
        """A phase began at ``now_s``: its paused time starts at zero (a pause in effect holds
        it from now)."""
        self.held_s = 0.0
        if self.paused:
            self.since_s = now_s
