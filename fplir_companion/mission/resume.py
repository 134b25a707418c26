"""What a restarted service may take over from the progress a killed one saved (pure).

The service saves its progress (``Progress``) in its state directory (``service.progress``)
whenever the segment flown or the step of a work cycle changes. A service started again after a
crash reads it back and decides here, from the saved progress and what the autopilot says now,
where to pick up:

- **Is it ours?** The progress names what was flown (``kind``, ``name``) and a digest of the
  file(s) it came from: another path or mission, or the same name with another content, is not
  resumed (``mismatch``). A ``schema`` newer than this code's is not read (``parse_progress``).
- **Same autopilot boot?** The progress carries the autopilot's ``time_boot_ms`` and the wall
  time at the save. The autopilot's clock restarts at its boot, so a ``time_boot_ms`` now
  below the saved one is certain proof of a reboot since. A reboot long enough ago to have
  counted past the saved value shows in the two clocks: without a reboot the autopilot's clock
  has advanced at least as far as the wall clock since the save (less ``BOOT_SLACK_S``: the
  SITL runs faster than real time, never slower), so an autopilot clock that advanced less
  than that restarted in between (``older_than_boot``). A wall clock that jumped back (an
  onboard computer without a real-time clock) only weakens the second test; the first holds.
- **Path**: a saved segment is flown again from the point of *that* segment nearest the vehicle
  (``MissionLogic.resume_segment``), not from the nearest segment of the whole path, which on
  a path passing near itself is another one. Only if the vehicle is armed in the control mode
  at the start (the service was flying it; ``path_segment``).
- **Work cycle** (``cycle_point``): the steps before the saved one are done (their results
  are kept with the progress) and are never flown again; the saved step is resumed:

  - a flight: from the saved segment when the vehicle is armed in the control mode, else from
    the flight's start (the path service's own hand-over rules);
  - a landing not yet on the line (phase LAND): the landing again from where the vehicle is
    (it descends onto the same landing point; the touchdown is measured once, when it comes);
  - a landing whose robot was disarmed on the line (phase ON_LINE): ON_LINE, waiting for the
    disarm and landed state as before the walk or lift-off;
  - a walk: the rest of it, from the robot's measured position along the conductor (the
    wheels may have carried it past the saved point, or past ``to_m``: then it brakes at
    once). Only with the robot disarmed on the line (landed_state ON_GROUND): anywhere else a
    wheel command is no walk, and the progress is not resumed;
  - a lift-off: again from its start if the robot is still disarmed on the line; armed on the
    line it sends only the take-off; climbing, it steers the climb to the hover height.

Nothing here reads a clock or a file: the times and the vehicle's state are arguments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from fplir_companion.mavlink.constants import MAV_LANDED_STATE_ON_GROUND
from fplir_companion.mission.cycle import CyclePhase, LegResult
from fplir_companion.mission.plan import (
    PlannedFlight,
    PlannedLanding,
    PlannedLiftOff,
    PlannedStep,
    PlannedWalk,
)

#: The progress file's schema; a file with a higher one is from a newer service and not read.
SCHEMA_VERSION = 1
#: How far the autopilot's clock may fall behind the wall clock between a save and a restart
#: before the autopilot counts as rebooted (s): the two clocks' jitter, and a save written a
#: little after its time_boot_ms was read.
BOOT_SLACK_S = 5.0

ProgressKind = Literal["path", "mission"]


@dataclass(frozen=True, slots=True)
class Progress:
    """What a service was flying, as saved (see module doc).

    Attributes
    ----------
    kind, name, digest:
        ``path`` or ``mission``, its name, and the digest of its file(s) (``service.progress``).
    segment:
        The segment being flown (from 0), or None outside a flight.
    step, step_key, phase:
        Work cycle: the index and plan key of the step in progress, and the cycle's phase
        (``FLY``, ``LAND``, ``ON_LINE``, ``WALK``, ``LIFT_OFF``); a path: 0, "", ``FLY``.
    done:
        Work cycle: the keys of the steps complete (those before ``step``).
    results:
        Work cycle: the measurements of the landings, walks and lift-offs complete so far.
    hover_accel_ne_m_s2:
        Work cycle: the last landing's measure of the wind's push (the lift-off needs it).
    boot_ms, wall_s:
        The autopilot's ``time_boot_ms`` and the wall time (Unix s) at the save.
    """

    kind: ProgressKind
    name: str
    digest: str
    boot_ms: int
    wall_s: float
    segment: int | None = None
    step: int = 0
    step_key: str = ""
    phase: str = "FLY"
    done: tuple[str, ...] = ()
    results: tuple[LegResult, ...] = ()
    hover_accel_ne_m_s2: tuple[float, float] | None = None
    schema: int = SCHEMA_VERSION

    def to_json(self) -> dict[str, Any]:
        """The progress as a JSON object (the file's content)."""
        return {
            "schema": self.schema,
            "kind": self.kind,
            "name": self.name,
            "digest": self.digest,
            "segment": self.segment,
            "step": self.step,
            "step_key": self.step_key,
            "phase": self.phase,
            "done": list(self.done),
            "results": [
                {"key": r.key, "label": r.label, "name": r.name, "value": r.value, "goal": r.goal}
                for r in self.results
            ],
            "hover_accel_ne_m_s2": (
                None if self.hover_accel_ne_m_s2 is None else list(self.hover_accel_ne_m_s2)
            ),
            "autopilot_time_boot_ms": self.boot_ms,
            "saved_unix_s": self.wall_s,
        }


class ProgressError(ValueError):
    """A progress file that cannot be used: the reason, for the one log line."""


def parse_progress(doc: object) -> Progress:
    """A progress from its JSON object (``Progress.to_json``).

    Raises
    ------
    ProgressError
        Not an object, a schema newer than ``SCHEMA_VERSION``, or a missing or mistyped field.
    """
    if not isinstance(doc, dict):
        raise ProgressError("not a JSON object")
    schema = doc.get("schema")
    if not isinstance(schema, int) or isinstance(schema, bool) or schema < 1:
        raise ProgressError(f"schema {schema!r} is not a version number")
    if schema > SCHEMA_VERSION:
        raise ProgressError(
            f"schema {schema} is newer than this service's {SCHEMA_VERSION} (written by a newer "
            "fplir-companion)"
        )
    try:
        kind = _get(doc, "kind", str)
        if kind not in ("path", "mission"):
            raise ProgressError(f"kind {kind!r} is neither path nor mission")
        seg = doc.get("segment")
        if seg is not None and (not isinstance(seg, int) or isinstance(seg, bool) or seg < 0):
            raise ProgressError(f"segment {seg!r} is not a segment index")
        results = tuple(
            LegResult(
                _get(r, "key", str),
                _get(r, "label", str),
                _get(r, "name", str),
                float(_get(r, "value", (int, float))),
                float(_get(r, "goal", (int, float))),
            )
            for r in _get(doc, "results", list)
        )
        hover = doc.get("hover_accel_ne_m_s2")
        hover_ne: tuple[float, float] | None = None
        if hover is not None:
            if not (
                isinstance(hover, list)
                and len(hover) == 2
                and all(isinstance(x, (int, float)) and math.isfinite(x) for x in hover)
            ):
                raise ProgressError(f"hover_accel_ne_m_s2 {hover!r} is not two numbers")
            hover_ne = (float(hover[0]), float(hover[1]))
        done = _get(doc, "done", list)
        if not all(isinstance(k, str) for k in done):
            raise ProgressError("done is not a list of step keys")
        step = _get(doc, "step", int)
        if step < 0:
            raise ProgressError(f"step {step} is negative")
        return Progress(
            kind="path" if kind == "path" else "mission",
            name=_get(doc, "name", str),
            digest=_get(doc, "digest", str),
            boot_ms=_get(doc, "autopilot_time_boot_ms", int),
            wall_s=float(_get(doc, "saved_unix_s", (int, float))),
            segment=seg,
            step=step,
            step_key=_get(doc, "step_key", str),
            phase=_get(doc, "phase", str),
            done=tuple(done),
            results=results,
            hover_accel_ne_m_s2=hover_ne,
            schema=schema,
        )
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ProgressError):
            raise
        raise ProgressError(str(exc)) from exc


def _get(doc: object, key: str, kind: type | tuple[type, ...]) -> Any:
    if not isinstance(doc, dict) or key not in doc:
        raise ProgressError(f"no {key!r}")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ProgressError(f"{key!r} is {value!r}, not the expected kind")
    return value


def mismatch(saved: Progress, kind: ProgressKind, name: str, digest: str) -> str | None:
    """Why ``saved`` is not the progress of what is flown now, or None when it is."""
    if saved.kind != kind:
        return f"it is the progress of a {saved.kind}, and a {kind} is flown now"
    if saved.name != name:
        return f"it is the progress of {saved.kind} {saved.name!r}, not of {name!r}"
    if saved.digest != digest:
        return f"{kind} {name!r} has changed since (its file's digest differs)"
    return None


def older_than_boot(saved: Progress, boot_ms_now: int, wall_s_now: float) -> str | None:
    """Why ``saved`` dates from before the autopilot's current boot, or None (module doc)."""
    if boot_ms_now < saved.boot_ms:
        return (
            f"the autopilot rebooted since: its clock is at {boot_ms_now / 1000.0:.1f} s, "
            f"{saved.boot_ms / 1000.0:.1f} s at the save"
        )
    vehicle_s = (boot_ms_now - saved.boot_ms) / 1000.0
    wall_s = wall_s_now - saved.wall_s
    if vehicle_s < wall_s - BOOT_SLACK_S:
        return (
            f"the autopilot rebooted since: its clock advanced {vehicle_s:.1f} s since the save, "
            f"the wall clock {wall_s:.1f} s"
        )
    return None


def path_segment(saved: Progress, armed: bool, in_control: bool) -> tuple[int | None, str]:
    """The segment to resume a flight at (or None), and why, for the log."""
    if saved.segment is None:
        return None, "no segment was being flown"
    if not (armed and in_control):
        return None, "the vehicle is not armed in the control mode: the flight starts as usual"
    return saved.segment, f"segment {saved.segment + 1}"


@dataclass(frozen=True, slots=True)
class CyclePoint:
    """Where a work cycle resumes: its step index and phase, and the flight's segment."""

    step: int
    phase: CyclePhase
    segment: int | None
    detail: str


def cycle_point(
    saved: Progress,
    steps: Sequence[PlannedStep],
    armed: bool,
    in_control: bool,
    landed_state: int,
) -> CyclePoint | str:
    """Where the work cycle of ``steps`` resumes from ``saved`` (module doc), or why it does not.

    The saved step must be the same step of the same plan: its key at its index, and every key
    before it among the steps done.
    """
    i = saved.step
    if i >= len(steps):
        return f"step {i + 1} is beyond the plan's {len(steps)} steps"
    s = steps[i]
    if s.key != saved.step_key:
        return f"step {i + 1} is {s.key}, the progress says {saved.step_key}"
    if tuple(x.key for x in steps[:i]) != saved.done:
        return "the steps done are not the plan's steps before the saved one"
    label = f"{s.key} {s.label}"
    on_line = not armed and landed_state == MAV_LANDED_STATE_ON_GROUND
    if isinstance(s, PlannedFlight):
        seg, why = path_segment(saved, armed, in_control)
        return CyclePoint(i, CyclePhase.FLY, seg, f"{label} ({s.kind}), {why}")
    if isinstance(s, PlannedLanding):
        if saved.phase == CyclePhase.ON_LINE:
            return CyclePoint(i, CyclePhase.ON_LINE, None, f"{label}: on the line")
        return CyclePoint(i, CyclePhase.LAND, None, f"{label}: landing from where the robot is")
    if isinstance(s, PlannedWalk):
        if not on_line:
            return (
                f"the walk {label} needs the robot disarmed on the line, and it is "
                f"{'armed' if armed else 'disarmed'} with landed_state {landed_state}"
            )
        return CyclePoint(
            i, CyclePhase.WALK, None, f"{label}: the rest of the walk to {s.to_m:g} m"
        )
    if isinstance(s, PlannedLiftOff):
        return CyclePoint(i, CyclePhase.LIFT_OFF, None, f"{label}: lift-off")
    return f"step {i + 1} is of an unknown kind"  # pragma: no cover
