"""Ground-station commands in the service: from the command queryable's thread onto the event
loop, applied to the mission logic there, answered, and told as events.

The telemetry's command desk (``telemetry.publisher.CommandDesk``) calls ``handler`` in a zenoh
thread; it only hands the query over to the loop (``call_soon_threadsafe``), never blocks. The
control loop calls ``apply`` once per iteration: each command that arrived since is parsed and
checked (``mission.commands``), given to ``MissionLogic`` (``abort``, ``pause``, ``resume``,
``new_path``), answered (``{"ok", "detail"}``) and told as an event ``command`` naming the
command, the operator and the answer; ``apply`` returns what the loop must do: send a
setpoint at once, hand over to the hold mode, fly another path. In the work cycle's line phases
(landing, on the line, walking, lift-off) ``apply_line`` gives the same commands, with the same
parsing, age check, events and answers, to ``WorkCycle`` (``mission.cycle``) instead.

A command that waited longer than ``COMMAND_MAX_AGE_S`` (a stalled loop) is refused unapplied:
the desk answers one unanswered after ``COMMAND_REPLY_TIMEOUT_S`` (longer) with a refusal, and
an operator told "not applied" must never see it applied later.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TypeVar

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.conductors import Obstacle
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mission.commands import (
    Command,
    CommandName,
    RequestError,
    checked_path,
    key_operator,
    parse_request,
)
from fplir_companion.mission.cycle import LineCommandOutcome, WorkCycle
from fplir_companion.mission.logic import CommandOutcome, Event, MissionLogic, Setpoint
from fplir_companion.service.planning import service_params
from fplir_companion.telemetry.publisher import COMMAND_REPLY_TIMEOUT_S, CommandQuery

#: A command older than this when the loop takes it (s, monotonic) is refused unapplied.
COMMAND_MAX_AGE_S = 0.5 * COMMAND_REPLY_TIMEOUT_S


class _Answer(Protocol):
    """What every command's outcome tells the querier."""

    @property
    def ok(self) -> bool: ...

    @property
    def detail(self) -> str: ...


_A = TypeVar("_A", bound=_Answer)


@dataclass(frozen=True, slots=True)
class Applied:
    """What the loop must do after ``ServiceCommands.apply``.

    Attributes
    ----------
    setpoint:
        Send this at once (an abort's brake, a pause's hold), instead of the iteration's own.
    hold_mode:
        Hand the vehicle over to the flavour's hold mode now (an abort).
    path, params:
        A new path the logic now flies, and its parameters: the service's own record of what
        it flies (status, progress, on_done) must follow.
    """

    setpoint: Setpoint | None = None
    hold_mode: bool = False
    path: WaypointPath | None = None
    params: GuidanceParams | None = None


NOTHING = Applied()


class ServiceCommands:
    """The commands of one flight: the queryable's handler and their application on the loop.

    Parameters
    ----------
    cfg:
        The service's config: the ``[safety]`` limits, the guidance a new path is flown with.
    conductors:
        The conductors a new path keeps ``safety.min_clearance_m`` from.
    loop:
        The service's event loop, where ``apply`` runs.
    clock:
        Monotonic clock (s) of the commands' ages (``CommandQuery.received_s``).
    """

    def __init__(
        self,
        cfg: CompanionConfig,
        conductors: tuple[Obstacle, ...],
        loop: asyncio.AbstractEventLoop,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.conductors = conductors
        self._loop = loop
        self._clock = clock
        self._inbox: deque[CommandQuery] = deque()
        #: The operator of the first abort accepted ("" before one): the work cycle ends a
        #: flight aborted so, and nothing after it flies.
        self.aborted_by = ""
        #: Set when a command arrives, so that a loop waiting for messages may wake for it.
        self.arrived = asyncio.Event()

    def handler(self, query: CommandQuery) -> None:
        """The telemetry's command handler (a zenoh thread): hands ``query`` to the loop.

        Raises ``RuntimeError`` when the loop is closed, which the desk answers as a refusal.
        """
        self._loop.call_soon_threadsafe(self._arrive, query)

    def _arrive(self, query: CommandQuery) -> None:
        self._inbox.append(query)
        self.arrived.set()

    def apply(self, logic: MissionLogic, now_s: float) -> Applied:
        """Apply every command that arrived, in order (on the loop); what the loop must do.

        ``now_s`` is the service's clock, as given to the logic's other inputs. With several
        commands in one call the last setpoint and the last path win, and a hold-mode
        request by any of them stands.
        """
        paths: list[tuple[WaypointPath, GuidanceParams]] = []

        def run(cmd: Command) -> CommandOutcome:
            out, new = self._run(cmd, logic, now_s)
            if new is not None:
                paths.append(new)
            return out

        outs = self._take(logic.events, now_s, run, lambda why: CommandOutcome(False, why))
        if not outs:
            return NOTHING
        setpoint: Setpoint | None = None
        for out in outs:
            setpoint = out.setpoint or setpoint
        hold_mode = any(out.hold_mode for out in outs)
        if not paths:
            return Applied(setpoint, hold_mode)
        return Applied(setpoint, hold_mode, paths[-1][0], paths[-1][1])

    def apply_line(self, cycle: WorkCycle, now_s: float) -> list[LineCommandOutcome]:
        """Apply every command that arrived to the work cycle's line phase (``WorkCycle``'s
        ``on_abort``, ``on_pause``, ``on_resume``, ``on_path``), in order; their outcomes, for
        the runner to act on (a brake, the wheels, the cycle's end). ``now_s`` is vehicle time,
        the cycle's clock. A new path is refused unread: the line takes none."""

        def run(cmd: Command) -> LineCommandOutcome:
            if cmd.name == CommandName.ABORT:
                return cycle.on_abort(now_s, cmd.operator)
            if cmd.name == CommandName.PAUSE:
                return cycle.on_pause(now_s, cmd.operator)
            if cmd.name == CommandName.RESUME:
                return cycle.on_resume(now_s)
            return cycle.on_path(now_s)

        return self._take(cycle.events, now_s, run, lambda why: LineCommandOutcome(False, why))

    def _take(
        self,
        events: list[Event],
        now_s: float,
        run: Callable[[Command], _A],
        refuse: Callable[[str], _A],
    ) -> list[_A]:
        """Every command that arrived, in order: parsed, checked for age, given to ``run``
        (or refused with ``refuse``), told as an event in ``events`` and answered."""
        if not self._inbox:
            return []
        self.arrived.clear()
        outs: list[_A] = []
        while self._inbox:
            outs.append(self._apply_one(self._inbox.popleft(), events, now_s, run, refuse))
        return outs

    def _apply_one(
        self,
        query: CommandQuery,
        events: list[Event],
        now_s: float,
        run: Callable[[Command], _A],
        refuse: Callable[[str], _A],
    ) -> _A:
        age_s = self._clock() - query.received_s
        cmd: Command | None = None
        try:
            cmd = parse_request(query.payload, key_operator(query.key_expr, query.command_key))
        except RequestError as exc:
            out = refuse(f"bad request: {exc}")
        else:
            if age_s > COMMAND_MAX_AGE_S:
                out = refuse(
                    f"taken {age_s:.2f} s after it arrived, above {COMMAND_MAX_AGE_S:g} s"
                    ": not applied"
                )
            else:
                out = run(cmd)
                if cmd.name == CommandName.ABORT and out.ok and not self.aborted_by:
                    self.aborted_by = cmd.operator
        name = "?" if cmd is None else str(cmd.name)
        who = "an unnamed operator" if cmd is None else cmd.operator
        verdict = "accepted" if out.ok else "refused"
        events.append(Event(now_s, "command", f"{name} by {who}: {verdict}: {out.detail}"))
        query.reply({"ok": out.ok, "detail": out.detail})
        return out

    def _run(
        self, cmd: Command, logic: MissionLogic, now_s: float
    ) -> tuple[CommandOutcome, tuple[WaypointPath, GuidanceParams] | None]:
        if cmd.name == CommandName.ABORT:
            return logic.abort(now_s), None
        if cmd.name == CommandName.PAUSE:
            return logic.pause(now_s), None
        if cmd.name == CommandName.RESUME:
            return logic.resume(now_s), None
        assert cmd.path_text is not None  # parse_request: a path command carries its text
        cfg = self.cfg
        try:
            path, params = checked_path(
                cmd.path_text,
                cmd.file,
                cfg.safety,
                cfg.source,
                cfg.guidance.speed_m_s,
                lambda speed_m_s: service_params(cfg, None, speed_m_s),
                self.conductors,
            )
        except ConfigError as exc:
            return CommandOutcome(False, str(exc)), None
        out = logic.new_path(now_s, path, params)
        return out, ((path, params) if out.ok else None)
