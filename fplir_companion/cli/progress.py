"""Progress of the long commands: a bar on a terminal, sparse plain lines otherwise.

A flight (``demo``, ``demo --mission``, ``demo --vehicles``) reports through the service's
progress line (``ServiceOptions.progress``, about every 2 s of vehicle time)::

    t=  40.1 s  FOLLOW        mode=GUIDED   segment=2/4   error=0.008 m
    t= 437.2 s  WALK          leg[5] walk A2 to 50 m  NED (108.48, 1.00, -10.72)
    fplir1  t=  40.1 s  FOLLOW ...                   (a fleet's, prefixed by the vehicle)

``FlightProgress`` reads each line as a ``FlightSample`` (vehicle time, phase, where on the path
or in the cycle). Off a terminal (a pipe, a file, CI, the tests) it prints the line itself, but
only when the phase or the segment (step) changes or ``PLAIN_PERIOD_S`` of vehicle time has
passed since the last one printed (``PlainCadence``): about a quarter of the lines of every
2 s, and every line still one of the service's. On a terminal it draws a rich progress bar per vehicle
with the phase, the vehicle time and an ETA, and prints the phase and segment changes above it.

The ETA is the vehicle time still to fly (``Remaining``: the path's expected flight time from
``guidance.limits.expected_flight_time``, holds included, against the vehicle time flown since
the path was joined; for a work cycle, every step's estimate) over the pace the simulation
keeps (vehicle seconds per wall second, measured over the flight, the speed-up until then).
Not wall time since the start: a SITL's boot and take-off tell nothing about the path.

``CountProgress`` is the bar of ``compare`` and ``bench``: runs (or rounds) done out of all.

Which one: ``is_live(console)``, a terminal that is not ``TERM=dumb``. The console is an
argument everywhere, so tests pass ``Console(force_terminal=True, file=...)``.
"""

from __future__ import annotations

import contextlib
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any, Literal

from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TaskProgressColumn, TextColumn

if TYPE_CHECKING:
    from types import TracebackType

    from fplir_companion.guidance.params import GuidanceParams
    from fplir_companion.guidance.path import WaypointPath
    from fplir_companion.mission.plan import PlannedStep

#: Off a terminal, a flight prints a line when this much vehicle time (s) has passed since its
#: last one, besides one at every phase and segment change.
PLAIN_PERIOD_S = 10.0

_LINE = re.compile(
    r"^(?:(?P<vehicle>\S+)\s+)?t=\s*(?P<t>-?\d+(?:\.\d*)?) s\s+(?P<phase>\S+)\s*(?P<rest>.*)$"
)
_SEGMENT = re.compile(r"segment=(?P<seg>\S+)")
#: The work cycle's own phases (``mission.cycle.CyclePhase``) that are steps of the plan.
_STEP_PHASES = {"LAND": "landing", "WALK": "walk", "LIFT_OFF": "lift_off"}
#: Phases of the path service before and after the path itself.
_FOLLOW = "FOLLOW"
_DONE = "DONE"


@dataclass(frozen=True, slots=True)
class FlightSample:
    """One progress line, read.

    Attributes
    ----------
    vehicle:
        The fleet's vehicle id, or "" for a single vehicle.
    t_s:
        Vehicle time (s since the autopilot's boot).
    phase:
        The path service's phase (``FOLLOW``...) or the work cycle's (``LAND``, ``WALK``...).
    where:
        ``segment 2/4`` on a path, the leg key (``leg[5]``) in a cycle, "" when neither.
    detail:
        What the bar shows of where: ``segment 2/4``, ``leg[5] walk A2 to 50 m``.
    step:
        The plan's kind of step this line belongs to: ``flight``, ``landing``, ``walk``,
        ``lift_off``, or "" (a cycle phase between steps).
    line:
        The line as the service gave it.
    """

    vehicle: str
    t_s: float
    phase: str
    where: str
    detail: str
    step: str
    line: str


def parse_line(line: str) -> FlightSample | None:
    """``line`` as a ``FlightSample``; None if it is not a flight's progress line."""
    m = _LINE.match(line)
    if m is None:
        return None
    rest = m["rest"]
    seg = _SEGMENT.search(rest)
    if seg is not None:
        where = detail = "" if seg["seg"] == "-" else f"segment {seg['seg']}"
        step = "flight"
    else:
        where = rest.split(maxsplit=1)[0] if rest else ""
        detail = rest.split("  NED (", 1)[0].strip()
        step = _STEP_PHASES.get(m["phase"], "")
    return FlightSample(m["vehicle"] or "", float(m["t"]), m["phase"], where, detail, step, line)


@dataclass
class PlainCadence:
    """Which progress lines are worth a line of their own (module doc).

    ``due`` says ``change`` for the first line of a vehicle and at each change of phase or of
    ``where`` (a new segment: a waypoint passed; a new leg), ``period`` when ``period_s`` of
    vehicle time has passed since that vehicle's last line printed, else None.
    """

    period_s: float = PLAIN_PERIOD_S
    _last: dict[str, tuple[str, str, float]] = field(default_factory=dict)

    def due(self, s: FlightSample) -> Literal["change", "period"] | None:
        """Why ``s`` is printed, or None; remembers it when it is."""
        last = self._last.get(s.vehicle)
        reason: Literal["change", "period"] | None = None
        if last is None or (s.phase, s.where) != last[:2]:
            reason = "change"
        elif s.t_s >= last[2] + self.period_s:
            reason = "period"
        if reason is not None:
            self._last[s.vehicle] = (s.phase, s.where, s.t_s)
        return reason


# --- what is left to fly ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StepTime:
    """One step of a flight's plan and its expected vehicle time (s)."""

    kind: str  # flight, landing, walk, lift_off
    key: str  # the mission leg (``leg[4]``); "" for a single path
    expected_s: float


def path_plan(path: WaypointPath, params: GuidanceParams) -> tuple[StepTime, ...]:
    """A single path's plan: one flight, its expected flight time (``check``'s)."""
    from fplir_companion.guidance.limits import expected_flight_time

    return (StepTime("flight", "", expected_flight_time(path, params).total_s),)


def cycle_plan(
    steps: Sequence[PlannedStep], params_for: Callable[[WaypointPath], Any]
) -> tuple[StepTime, ...]:
    """A work cycle's plan: each flight's expected flight time (with the parameters
    ``params_for`` gives it), each walk's length at its speed, each landing's descent at the
    cycle's descent speeds (``mission.cycle.CycleParams``) and each lift-off's rise at its
    speed. Turns, settling and touchdown checks are not counted: the ETA shortens less
    in those than it counts down elsewhere."""
    from fplir_companion.guidance.limits import expected_flight_time
    from fplir_companion.mission.cycle import CycleParams
    from fplir_companion.mission.plan import PlannedFlight, PlannedLanding, PlannedWalk

    cp = CycleParams()
    out: list[StepTime] = []
    for s in steps:
        if isinstance(s, PlannedFlight):
            out.append(
                StepTime("flight", s.key, expected_flight_time(s.path, params_for(s.path)).total_s)
            )
        elif isinstance(s, PlannedLanding):
            drop_m = abs(s.landing_ned_m[2] - s.hover_ned_m[2])
            slow_m = min(drop_m, cp.slow_band_m)
            out.append(
                StepTime(
                    "landing",
                    s.key,
                    (drop_m - slow_m) / cp.descent_m_s + slow_m / cp.slow_descent_m_s,
                )
            )
        elif isinstance(s, PlannedWalk):
            out.append(StepTime("walk", s.key, s.length_m / s.speed_m_s))
        else:
            rise_m = math.dist(s.from_ned_m, s.to_ned_m)
            out.append(StepTime("lift_off", s.key, rise_m / s.speed_m_s))
    return tuple(out)


@dataclass
class Remaining:
    """Vehicle time still to fly (s) through a plan of ``StepTime``, followed line by line.

    A line moves the current step forward to the first step of its kind (and leg, for the
    cycle's own lines) not yet done: a flight line to the next flight, a ``LAND`` line of
    ``leg[4]`` to that leg's landing. A flight's time runs from its first ``FOLLOW`` line (the
    path joined) and it is done at ``DONE``; the other steps' run from their first line. The
    current step counts its expected time less the time it has run (not below 0), the later
    steps their whole expected time.
    """

    plan: tuple[StepTime, ...]
    _index: int = 0
    _started_s: float | None = None
    _done: bool = False
    _finished: bool = False

    @property
    def total_s(self) -> float:
        """The whole plan's expected vehicle time (s)."""
        return sum(s.expected_s for s in self.plan)

    def update(self, s: FlightSample) -> float:
        """Follow ``s``; the vehicle time left (s)."""
        if not s.step or not self.plan:
            return self.left_s(s.t_s)
        key = "" if s.step == "flight" else s.where
        first = self._index + 1 if self._done else self._index
        for j in range(first, len(self.plan)):
            step = self.plan[j]
            if step.kind == s.step and (not key or step.key == key):
                if j != self._index or self._done:
                    self._index, self._started_s, self._done = j, None, False
                break
        current = self.plan[self._index]
        if current.kind == s.step:
            if s.step != "flight" or s.phase == _FOLLOW:
                if self._started_s is None:
                    self._started_s = s.t_s
            elif s.phase == _DONE:
                self._done = True
                self._finished = self._index == len(self.plan) - 1
        return self.left_s(s.t_s)

    def left_s(self, t_s: float) -> float:
        """The vehicle time left at vehicle time ``t_s`` (s)."""
        if self._finished or not self.plan:
            return 0.0
        later = sum(st.expected_s for st in self.plan[self._index + 1 :])
        if self._done:
            return later
        current = self.plan[self._index].expected_s
        if self._started_s is not None:
            current = max(0.0, current - (t_s - self._started_s))
        return current + later


@dataclass
class Pace:
    """Vehicle seconds per wall second, measured from the first sample on (the speed-up given
    until a second of wall time has passed)."""

    nominal: float
    clock: Callable[[], float] = time.monotonic
    _first: tuple[float, float] | None = None
    _rate: float | None = None

    def update(self, t_s: float) -> float:
        """Record vehicle time ``t_s`` now; the pace."""
        now = self.clock()
        if self._first is None or t_s < self._first[1]:
            self._first = (now, t_s)
        wall_s, vehicle_s = now - self._first[0], t_s - self._first[1]
        if wall_s >= 1.0 and vehicle_s > 0.0:
            self._rate = vehicle_s / wall_s
        return self._rate if self._rate is not None else self.nominal


def clock_text(seconds: float) -> str:
    """``m:ss`` (``h:mm:ss`` from an hour) of a non-negative number of seconds."""
    s = max(0, round(seconds))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


# --- output -------------------------------------------------------------------------------------


def is_live(console: Console) -> bool:
    """Draw bars on ``console``: a terminal, not ``TERM=dumb``."""
    return console.is_terminal and not console.is_dumb_terminal


def console_for(json_output: bool) -> Console:
    """Where a command's progress goes: standard output, or standard error with ``--json``
    (whose last standard-output line is the JSON object, nothing after it, no bar in it)."""
    return Console(file=sys.stderr if json_output else sys.stdout, highlight=False)


def _bar(console: Console, refresh_s: float | None = 0.1) -> Progress:
    """A bar redrawn every ``refresh_s`` (None: only when updated)."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TaskProgressColumn(),
        TextColumn("{task.fields[clock]}"),
        console=console,
        auto_refresh=refresh_s is not None,
        refresh_per_second=1.0 / refresh_s if refresh_s else 10.0,
        transient=False,
        redirect_stdout=False,
        redirect_stderr=False,
    )


class FlightProgress:
    """The progress of one flight, a cycle or a fleet (module doc); a context manager whose
    ``line`` is the service's ``ServiceOptions.progress``.

    Parameters
    ----------
    label:
        What is flown (the path's or the mission's name), first on the bar.
    plan:
        Gives its steps and their expected vehicle time (``path_plan``, ``cycle_plan``), called
        once, for the first bar (plain lines need no ETA); every vehicle of a fleet flies the
        same.
    speedup:
        The simulation's nominal speed-up, the pace until one is measured.
    console:
        Where to write; bars when ``is_live``, plain lines otherwise.
    clock:
        Wall time (s) for the pace.
    """

    def __init__(
        self,
        label: str,
        plan: Callable[[], tuple[StepTime, ...]],
        speedup: float,
        console: Console,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.label = label
        self._plan = plan
        self._steps: tuple[StepTime, ...] | None = None
        self.speedup = speedup
        self.console = console
        self.clock = clock
        self.cadence = PlainCadence()
        self.live = is_live(console)
        self._bar = _bar(console) if self.live else None
        self._tasks: dict[str, tuple[TaskID, Remaining, Pace]] = {}

    def __enter__(self) -> FlightProgress:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._bar is not None:
            self._bar.stop()

    def line(self, text: str) -> None:
        """One progress line of the service (or any line to pass on as it is)."""
        s = parse_line(text)
        if s is None:
            self._print(text)
            return
        reason = self.cadence.due(s)
        if self._bar is None:
            if reason is not None:
                self._print(text)
            return
        if reason == "change":
            self._print(text)
        self._draw(s)

    def refresh(self) -> None:
        """Redraw the bars now (they redraw themselves 10 times a second)."""
        if self._bar is not None:
            self._bar.refresh()

    def finish(self, completed: bool) -> None:
        """The flight has ended: when ``completed``, every bar full at ``DONE``, ETA 0:00 (the
        service's last line may be up to 2 s of vehicle time before the end)."""
        if self._bar is None or not completed:
            return
        for vehicle, (task, remaining, _) in self._tasks.items():
            name = f"{vehicle} {self.label}" if vehicle else self.label
            self._bar.update(
                task,
                description=f"{name}  {_DONE:<13}",
                completed=remaining.total_s,
                clock=f"ETA {clock_text(0.0)}",
            )

    def _print(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            self.console.file.write(text + "\n")
            self.console.file.flush()

    def _draw(self, s: FlightSample) -> None:
        assert self._bar is not None
        if s.vehicle not in self._tasks:
            if self._steps is None:
                self._steps = self._plan()
            remaining = Remaining(self._steps)
            task = self._bar.add_task("", total=max(remaining.total_s, 1e-9), clock="")
            self._tasks[s.vehicle] = (task, remaining, Pace(self.speedup, self.clock))
        task, remaining, pace = self._tasks[s.vehicle]
        left_s = remaining.update(s)
        rate = pace.update(s.t_s)
        name = f"{s.vehicle} {self.label}" if s.vehicle else self.label
        self._bar.update(
            task,
            description=f"{name}  {s.phase:<13} {s.detail}",
            completed=max(0.0, remaining.total_s - left_s),
            clock=f"t={s.t_s:.0f} s  ETA {clock_text(left_s / rate)}",
        )


class CountProgress:
    """Things done out of all (``compare``'s runs, ``bench``'s rounds): a bar on a live
    console, ETA from the wall time per thing so far; off a terminal, with ``plain``, a line
    as each starts (``compare x (sitl): improved (2/5)``: a SITL run takes minutes), else
    nothing (the command prints its results when done); with ``plain_eta`` the line ends with
    the ETA (``tune``: a trial of SITL flights takes minutes). ``refresh_s`` None redraws the
    bar only when it changes, from the caller's thread (``bench``: no thread beside the timing).
    """

    def __init__(
        self,
        label: str,
        total: int,
        console: Console,
        *,
        plain: bool = False,
        refresh_s: float | None = 0.1,
        plain_eta: bool = False,
    ) -> None:
        self.label = label
        self.total = total
        self.console = console
        self.plain = plain
        self.plain_eta = plain_eta
        self._manual = refresh_s is None
        self._bar = _bar(console, refresh_s) if is_live(console) else None
        self._task: TaskID | None = None
        self._t0 = time.monotonic()
        self._done = 0

    def __enter__(self) -> CountProgress:
        if self._bar is not None:
            self._bar.start()
            self._task = self._bar.add_task(
                self.label, total=self.total, clock=f"0/{self.total}  ETA -:--"
            )
        self._t0 = time.monotonic()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._bar is not None:
            self._bar.stop()

    def doing(self, what: str) -> None:
        """Say what is being done now (``improved``)."""
        if self._bar is not None and self._task is not None:
            self._bar.update(self._task, description=f"{self.label}  {what}", refresh=self._manual)
        elif self.plain:
            eta = f", ETA {clock_text(self.eta_s())}" if self.plain_eta and self._done else ""
            write_line(self.console, f"{self.label}: {what} ({self._done + 1}/{self.total}{eta})")

    def eta_s(self) -> float:
        """Wall time (s) still to go at the pace so far (0 before anything is done)."""
        if not self._done:
            return 0.0
        per = (time.monotonic() - self._t0) / self._done
        return per * max(0, self.total - self._done)

    def advance(self) -> None:
        """One more done."""
        self._done += 1
        if self._bar is None or self._task is None:
            return
        per = (time.monotonic() - self._t0) / self._done
        left = per * (self.total - self._done)
        self._bar.update(
            self._task,
            completed=self._done,
            clock=f"{self._done}/{self.total}  ETA {clock_text(left)}",
            refresh=self._manual,
        )


def status(console: Console, text: str) -> AbstractContextManager[object]:
    """A spinner with ``text`` while the ``with`` block runs (``plan``'s planning), cleared at
    its end, on a live console; nothing otherwise."""
    return console.status(text) if is_live(console) else contextlib.nullcontext()


def write_line(console: Console, text: str) -> None:
    """A plain line on ``console``'s stream (flushed), as ``print`` would write it."""
    out: IO[str] = console.file
    out.write(text + "\n")
    out.flush()
