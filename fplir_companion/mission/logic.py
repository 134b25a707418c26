"""The mission state machine of the service: who flies, when, and what goes out (pure).

::

    WAIT_LINK ──heartbeat──▶ WAIT_HANDOVER ──armed, airborne, GUIDED/OFFBOARD──▶ JOIN ──on the path──▶ FOLLOW
                                 ▲   ▲                                            │  │                    │  │  │
                                 │   └──────── mode taken away (no setpoint) ◀────┴──┼────────────────────┘  │  │
                                 │                                                   │                       │  │
                                 └── mode taken away ◀── HOLD ◀── too far, through a conductor, diverging ◀──┘  │
                                                           ▲                                                     │
                                                           └──────────── following error, clearance ◀────────────┤
                                                                                                                 ▼
                                                                                            DONE ◀── last waypoint

``MissionLogic`` is fed decoded autopilot messages and the current time, and answers with the
setpoint to send (or none) and the events to publish. It opens no socket and reads no clock,
so every safety rule is a unit test:

- **Hand-over**: it flies only while the vehicle is armed, airborne (landed_state IN_AIR, or,
  where EXTENDED_SYS_STATE is not sent, within 10 % of the take-off height with a steady climb
  rate) and in the control mode (GUIDED, or OFFBOARD on PX4). It never sends a setpoint during
  a take-off or a landing.
- **Join**: a pilot never hands over exactly on the path. At hand-over the service flies a
  straight join leg from where the vehicle is onto the path (``_join_point``; the path speed,
  the same guidance and corner rules as the path itself: the leg and the path's next segment are
  one small path), then follows the path from that segment on. It refuses (event, brake, hold)
  a hand-over farther than ``max_join_distance_m`` from the path or a join leg passing closer
  than ``min_clearance_m`` to a conductor. While joining, the following-error failsafe is
  "the error grew more than ``join_divergence_m`` above its minimum since the hand-over"
  (diverging); once joined, the ``max_following_error_m`` check is armed as soon as the error is
  below it, and stays armed. (Arming it during the join would make a hand-over just inside the
  limit a hold on the first overshoot of the take-off.) A hand-over within ``JOIN_TOLERANCE_M``
  of the path follows at once, the check armed. After a restart (``resume_segment``, from the
  saved progress: ``mission.resume``) the first hand-over joins the saved segment's nearest
  point instead of the nearest segment's: on a path passing near itself they differ.
- **Mode taken away** (pilot, ground station): no further setpoint from that message on, an
  event, and back to WAIT_HANDOVER; it never switches the mode back itself.
- **Stale telemetry** (``mission.stale``, the rule of every phase): no LOCAL_POSITION_NED for
  ``telemetry_timeout_s`` (the service's clock): zero-velocity setpoints (brake) at the setpoint
  rate and an event; guidance resumes with the next fresh position.
- **Heading before guidance**: brakes and holds before the hand-over keep ATTITUDE's yaw
  (``on_attitude``), not north.
- **Following error** above ``max_following_error_m``, or clearance to a conductor below
  ``min_clearance_m``: brake and hold (zero-velocity setpoints) until the pilot takes over.
- **Limits**: every setpoint is finite, its speed at most ``max_speed_m_s`` and its
  acceleration at most ``max_accel_m_s2``; a non-finite guidance output brakes instead.
- **Trajectory setpoints** (``setpoints = "trajectory"``, ``mission.trajectory``): each step's
  setpoint is the planned reference (``guidance.reference``) as position, velocity and
  acceleration, restarted from the vehicle whenever the steps restart (a hand-over, stale
  telemetry, a reboot, a pause); a hold or a pause sends the point held, at rest. The law's next
  step turns from its own velocity, not the one sent. Brakes are velocity setpoints.
- **Timed holds** (``WaypointPath.hold_s``, a mission's NAV_LOITER_TIME): the path is flown as
  consecutive pieces cut at its hold waypoints (``guidance.path.split_at_holds``), so guidance
  reaches each hold waypoint as a path end (its end radius, slowing to a crawl, no corner arc)
  instead of rounding it. There the logic holds position (a velocity setpoint pulling the
  vehicle onto the waypoint, ``HOLD_GAIN_1_S``), starts the hold's clock once the vehicle is
  within ``HOLD_ARRIVAL_M`` of it, holds ``hold_s`` of vehicle time, then flies the next piece
  from rest; the phase stays FOLLOW and the failsafes keep watching. Events ``hold_started``
  (the clock) and ``hold_done`` name the waypoint (from 1) and the vehicle times; the
  samples of a hold are marked (``Sample.holding``) and ``holds`` keeps the intervals, so the
  metrics leave the wait out. A hold at the last waypoint comes before DONE; holds behind a
  hand-over point are not flown (nor are the waypoints there).

- **Ground-station commands** (``mission.commands``; the service applies them on its loop):
  ``abort`` brakes (phase HOLD) and asks for the hold mode; ``pause`` holds position where the
  vehicle is, still streaming, until ``resume``; ``new_path`` flies a checked path, joined from
  where the vehicle is by the hand-over's rules, or refuses it and flies on. A command never
  asks for the control mode: a pilot's mode change wins over any of them.

Time: guidance steps once per fresh LOCAL_POSITION_NED with dt from the autopilot's
``time_boot_ms``, so a run against the SITL at ``--speedup 10`` behaves like one at 1×;
staleness is judged on the service's own clock (``now_s``), as a real link loss is.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

from fplir_companion.files.config import SafetyConfig
from fplir_companion.guidance.conductors import Obstacle, clearance_m, path_clearance
from fplir_companion.guidance.law import (
    Guidance,
    GuidanceOutput,
    GuidanceState,
    held_output,
    initial_state,
    make_guidance,
    step,
)
from fplir_companion.guidance.metrics import following_error
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import (
    PathPiece,
    PathPoint,
    WaypointPath,
    closest_point,
    project,
    split_at_holds,
)
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.messages import ExtendedSysState, Heartbeat, LocalPosition
from fplir_companion.mission.stale import StaleWatch
from fplir_companion.mission.trajectory import TrajectorySetpoints, held_at

#: dt below which a position is a duplicate, above which guidance restarts its turn (s).
_MIN_DT_S = 1e-3
_MAX_DT_S = 0.5
#: Airborne without EXTENDED_SYS_STATE: this fraction of the take-off height, and this climb rate.
_AIRBORNE_HEIGHT_FRACTION = 0.9
_STEADY_CLIMB_M_S = 0.15
#: A hand-over this close to the path (m) follows it at once, without a join leg.
JOIN_TOLERANCE_M = 0.05
#: The clock of a hold starts once the vehicle is this close to its waypoint (m): the end
#: radius of ``improved``, so that a method whose switcher stops 0.5 m short (an acceptance
#: circle) holds its time at the waypoint too, not on the way there. If the position hold
#: cannot bring it that close within ``HOLD_APPROACH_MAX_S`` (wind, a biased position), the
#: clock starts anyway: a hold must end.
HOLD_ARRIVAL_M = 0.05
HOLD_APPROACH_MAX_S = 10.0
#: Position hold at a hold waypoint: velocity setpoint = gain × (waypoint - position), at most
#: the path speed (1/s). A time constant of 1 s: about five times slower than a multicopter's
#: velocity response with the lead time's 0.1-0.2 s of latency, so the pull is well damped, and
#: a few centimetres of overshoot at the arrival are taken back within the first seconds.
HOLD_GAIN_1_S = 1.0


class Phase(StrEnum):
    """Mission phases: WAIT_LINK → WAIT_HANDOVER → JOIN → FOLLOW → DONE, and HOLD."""

    WAIT_LINK = "WAIT_LINK"
    WAIT_HANDOVER = "WAIT_HANDOVER"
    JOIN = "JOIN"
    FOLLOW = "FOLLOW"
    HOLD = "HOLD"
    DONE = "DONE"


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth telling a ground station: a phase change, a failsafe, a waypoint."""

    t_s: float
    event: str
    detail: str


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A setpoint to send (NED, SI): a velocity with the acceleration feed-forward and yaw,
    and with ``trajectory`` setpoints the position target they go with (None: velocity
    only; every brake is a velocity setpoint), or an attitude with a climb rate
    (``lean_rp_rad``: the work cycle's lift-off on ArduPilot)."""

    vel_ned_m_s: Vec3
    accel_ned_m_s2: Vec3 | None
    yaw_rad: float
    brake: bool = False
    pos_ned_m: Vec3 | None = None
    #: An attitude setpoint instead (ArduCopter GUIDED's angle control): roll and pitch (rad)
    #: with ``yaw_rad``, climbing at -``vel_ned_m_s``[2]; the rest of the velocity unused.
    lean_rp_rad: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """What a ground-station command did (``MissionLogic.abort``, ``pause``, ``resume``,
    ``new_path``): accepted (``ok``) or refused, why in one line, the setpoint to send at once
    (None: nothing new), and whether the service must hand the vehicle over to the hold mode
    (LOITER; PX4 AUTO_LOITER) now."""

    ok: bool
    detail: str
    setpoint: Setpoint | None = None
    hold_mode: bool = False


@dataclass(frozen=True, slots=True)
class Sample:
    """One guidance step, kept for the run summary (vehicle time)."""

    t_s: float
    pos_ned_m: Vec3
    error_m: float
    output: GuidanceOutput
    holding: bool = False
    """A timed hold's position: after the one that reached the waypoint, before the one that
    ended the hold (which, unless the hold was at the last waypoint, steps the next piece)."""


@dataclass(frozen=True, slots=True)
class HoldRecord:
    """A timed hold as flown: its waypoint (0-based) and vehicle times (s).

    ``reached_s`` is the position at which guidance reached the waypoint (the flight stops
    there), ``start_s`` the one at which the hold's clock started (the vehicle within
    ``HOLD_ARRIVAL_M`` of the waypoint), ``end_s`` the first one ``hold_s`` after that, which
    ended the hold; None until they come. The samples strictly between ``reached_s`` and
    ``end_s`` are the hold's (``Sample.holding``).
    """

    waypoint: int
    reached_s: float
    start_s: float | None = None
    end_s: float | None = None


@dataclass(slots=True)
class _Holding:
    """The hold being flown: which, how long, and when it was reached and its clock started."""

    waypoint: int
    hold_s: float
    reached_ms: int
    clock_ms: int | None = None


@dataclass
class MissionLogic:
    """The service's decisions, given messages and the time (see module doc).

    Parameters
    ----------
    path:
        The path to fly.
    params:
        Guidance parameters.
    safety:
        Failsafe thresholds and limits.
    in_control:
        Whether a HEARTBEAT's custom_mode is the control mode (GUIDED / OFFBOARD).
    takeoff_altitude_m:
        Take-off height (m, up) for the airborne test without EXTENDED_SYS_STATE.
    conductors:
        Conductors to keep ``safety.min_clearance_m`` from: the join leg is checked against
        them at hand-over, and every position in flight.
    record:
        Keep every guidance step in ``samples`` (for a run summary); off in a service that
        runs for days, whose memory must not grow with time.
    resume_segment:
        A restart's saved segment (``mission.resume``): the next hand-over joins the nearest
        point of *this* segment (event ``resumed``), not of the nearest segment; used once.
        Farther than ``max_join_distance_m`` from it, the hand-over is today's (event
        ``resume_skipped``).
    """

    path: WaypointPath
    params: GuidanceParams
    safety: SafetyConfig
    in_control: Callable[[int], bool]
    takeoff_altitude_m: float = 2.0
    conductors: tuple[Obstacle, ...] = ()
    record: bool = True
    phase: Phase = Phase.WAIT_LINK
    events: list[Event] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    failsafes: list[str] = field(default_factory=list)
    switch_times_s: dict[int, float] = field(default_factory=dict)
    radii_m: dict[int, float] = field(default_factory=dict)
    holds: list[HoldRecord] = field(default_factory=list)
    completed: bool = False
    resume_segment: int | None = None

    def __post_init__(self) -> None:
        # The path in pieces ending at its hold waypoints (one piece without holds), each with
        # its own guidance; ``_gstate`` is the state within the current piece (or the join).
        self._pieces: tuple[PathPiece, ...] = split_at_holds(self.path)
        self._piece_guidance = tuple(make_guidance(pc.path, self.params) for pc in self._pieces)
        self._piece = 0
        self._gstate: GuidanceState = initial_state(self._piece_guidance[0])
        self._holding: _Holding | None = None
        self._join_hold: int | None = None
        self._armed = False
        self._mode_ok = False
        self._mode = ""
        self._landed_state: int | None = None
        self._last_pos: LocalPosition | None = None
        self._watch = StaleWatch(self.safety.telemetry_timeout_s)
        self._last_step_ms: int | None = None
        self._vel_ref: Vec3 = (0.0, 0.0, 0.0)
        self._hold_yaw_rad = 0.0
        self._last_out: GuidanceOutput | None = None
        # Join: the leg's own guidance, the path segment it joins, the error's minimum since
        # the hand-over, and whether the max_following_error_m check is armed.
        self._join: Guidance | None = None
        self._join_segment = 0
        self._join_t0_s = 0.0
        self._join_dist_m = 0.0
        self._min_error_m = math.inf
        self._error_check_armed = False
        # A ground station's pause: where the vehicle holds (None when not paused).
        self._paused_at: Vec3 | None = None
        # ``trajectory`` setpoints: the reference of the guidance being flown.
        self._trajectory = TrajectorySetpoints()

    # --- inputs --------------------------------------------------------------------------------

    def on_heartbeat(self, now_s: float, hb: Heartbeat) -> None:
        """Track armed and mode; a mode taken away stops the stream at once."""
        was_ok = self._mode_ok and self._armed
        self._armed = hb.armed
        self._mode_ok = self.in_control(hb.custom_mode)
        if hb.mode != self._mode:
            self._event(now_s, "mode", f"{self._mode or '-'} -> {hb.mode}")
            self._mode = hb.mode
        if self.phase == Phase.WAIT_LINK:
            self._set_phase(now_s, Phase.WAIT_HANDOVER, "autopilot heartbeat")
        elif self.phase in _FLYING and was_ok and not (self._mode_ok and self._armed):
            why = "disarmed" if not hb.armed else f"mode {hb.mode}"
            self._event(now_s, "handover_lost", f"{why}: streaming stopped, not switching back")
            self._set_phase(now_s, Phase.WAIT_HANDOVER, why)

    def on_extended_sys_state(self, ess: ExtendedSysState) -> None:
        """Track landed_state (ON_GROUND, TAKEOFF, IN_AIR, LANDING)."""
        self._landed_state = ess.landed_state

    def on_attitude(self, yaw_rad: float) -> None:
        """ATTITUDE's yaw: the heading of every brake and hold setpoint until guidance has
        one (before the hand-over, or after it was lost), so that a PX4 pre-stream or a brake
        during a take-off keeps the vehicle's own heading instead of turning it north."""
        if self.phase in (Phase.WAIT_LINK, Phase.WAIT_HANDOVER) and math.isfinite(yaw_rad):
            self._hold_yaw_rad = yaw_rad

    def on_reboot(self, now_s: float, reason: str) -> None:
        """The autopilot rebooted (its ``time_boot_ms`` went back, or its heartbeat came back
        after a gap): guidance's dt starts again from the next position instead of being read
        across the reboot (a negative step, wrapped, was a 0.5 s step: up to 1 rad of turn);
        the hand-over test forgets the positions before it. An event says so."""
        self._last_step_ms = None
        self._last_pos = None
        self._event(now_s, "autopilot_reboot", f"autopilot rebooted ({reason}): dt restarts")

    def on_position(self, now_s: float, lp: LocalPosition) -> Setpoint | None:
        """A fresh LOCAL_POSITION_NED: maybe take over, step guidance, answer a setpoint."""
        if not all(math.isfinite(x) for x in (*lp.pos_ned_m, *lp.vel_ned_m_s)):
            # The codec drops these already; here too a NaN must neither reach guidance (it
            # raises, ending the service) nor count as fresh: a stream of them goes stale.
            return None
        prev = self._last_pos
        self._last_pos = lp
        if self._watch.fresh(now_s):
            self._event(now_s, "telemetry_fresh", "position stream back: resuming")
        if self.phase == Phase.WAIT_HANDOVER and self._can_fly(lp, prev):
            self._take_over(now_s, lp)
        if self.phase == Phase.HOLD:
            return self._brake() if self._flying_allowed() else None
        if self.phase not in (Phase.JOIN, Phase.FOLLOW):
            return None
        if not self._flying_allowed():
            return None
        if self._paused_at is not None:
            return self._pause_step(now_s, lp)
        return self._follow(now_s, lp)

    def on_tick(self, now_s: float) -> Setpoint | None:
        """Called when no position arrived for a setpoint period: repeats, staleness, holds."""
        if self.phase not in _FLYING or not self._flying_allowed():
            return None
        was_stale = self._watch.stale
        if self._watch.check(now_s):
            if not was_stale:
                age = self._watch.age_s(now_s)
                self.failsafes.append("stale_telemetry")
                self._event(now_s, "telemetry_stale", f"no position for {age:.2f} s: braking")
            # Guidance must restart its turn from the new position when data comes back.
            self._last_step_ms = None
            return self._brake()
        if self.phase == Phase.HOLD:
            return self._brake()
        # Positions are late but not stale yet: repeat the last setpoint, so the stream keeps
        # its rate (ArduPilot's GUIDED and PX4's offboard both watch it).
        return self._repeat()

    def take_events(self) -> list[Event]:
        """The events since the last call (the caller publishes them; none are kept here)."""
        out, self.events = self.events, []
        return out

    def hold_setpoint(self) -> Setpoint:
        """A brake setpoint (zero velocity, current yaw), e.g. on shutdown."""
        return self._brake()

    # --- ground-station commands (mission.commands: the request; the service applies them) ---

    def abort(self, now_s: float) -> CommandOutcome:
        """Brake and hand over to the hold mode.

        Flying (JOIN, FOLLOW, paused or not, or HOLD): a brake setpoint at once, phase HOLD, and
        the hold mode requested (``hold_mode``); the brake goes on until the autopilot's mode
        changes, and then the stream stops as at any mode change. In the control mode without
        flying (a take-off, the end of the path): the hold mode only, no setpoint (none is sent
        during a take-off). Outside the control mode the pilot has the vehicle: refused.
        """
        if not self._flying_allowed():
            return self._refused(now_s, "abort", self._not_ours())
        if not self.streaming:
            self._event(now_s, "aborted", f"in {self.phase}: the hold mode requested")
            return CommandOutcome(
                True, f"not flying the path ({self.phase}): the hold mode requested", None, True
            )
        self._paused_at = None
        self._join = None
        self._event(now_s, "aborted", "braking, then the hold mode")
        self._set_phase(now_s, Phase.HOLD, "abort command")
        return CommandOutcome(True, "braking, then the hold mode", self._brake(), True)

    def pause(self, now_s: float) -> CommandOutcome:
        """Hold position where the vehicle is (JOIN or FOLLOW), still in the control mode and
        streaming: a setpoint pulling it onto the point of the last position
        (``HOLD_GAIN_1_S``, as at a hold waypoint), the failsafes still watching. The phase is
        unchanged; ``resume`` goes on from there. A pause is dropped at a hand-over (a pilot's
        mode change, then GUIDED again, joins the path as usual). A timed hold's clock is not
        stopped by a pause."""
        lp = self._last_pos
        if self.phase not in (Phase.JOIN, Phase.FOLLOW) or not self._flying_allowed():
            return self._refused(now_s, "pause", self._not_following())
        assert lp is not None  # JOIN and FOLLOW begin at a position
        if self._paused_at is not None:
            return CommandOutcome(True, f"already paused at NED ({_ned(self._paused_at)})")
        self._paused_at = lp.pos_ned_m
        self._event(
            now_s,
            "paused",
            f"holding at NED ({_ned(lp.pos_ned_m)}) at t = {lp.time_boot_ms / 1000.0:.3f} s "
            "(vehicle time)",
        )
        sp = self._pause_step(now_s, lp)
        return CommandOutcome(True, f"holding at NED ({_ned(lp.pos_ned_m)})", sp)

    def resume(self, now_s: float) -> CommandOutcome:
        """Go on along the path (or the join leg) from where ``pause`` held, from rest."""
        if self._paused_at is None:
            return self._refused(now_s, "resume", "not paused")
        self._paused_at = None
        self._vel_ref = (0.0, 0.0, 0.0)
        self._last_step_ms = None
        seg = self.current_segment
        where = "" if seg is None else f" on segment {seg + 1}"
        self._event(now_s, "unpaused", f"going on{where}")
        return CommandOutcome(True, f"going on{where}")

    def new_path(self, now_s: float, path: WaypointPath, params: GuidanceParams) -> CommandOutcome:
        """Fly ``path`` (checked already: ``mission.commands.checked_path``) with ``params``.

        Flying the path (JOIN or FOLLOW, paused or not): joined from where the vehicle is, by
        the hand-over's rules (the 45° merge onto the nearest segment, ``max_join_distance_m``,
        the join leg's clearance, divergence); a join those rules refuse refuses the path, and
        the flight goes on along the old one. Waiting for a hand-over: the path replaces the
        old one and is joined at the hand-over. Holding after a failsafe, done, or not yet
        linked: refused. The per-waypoint records (``switch_times_s``, ``radii_m``, ``holds``)
        start again with the new path.
        """
        name = f"path {path.name}"
        if self.phase == Phase.WAIT_HANDOVER:
            self._load_path(path, params)
            self._event(now_s, "path_replaced", f"{name}: joined at the next hand-over")
            return CommandOutcome(True, f"{name}: joined at the next hand-over")
        if self.phase not in (Phase.JOIN, Phase.FOLLOW) or not self._flying_allowed():
            return self._refused(now_s, "path", self._not_following())
        lp = self._last_pos
        assert lp is not None  # JOIN and FOLLOW begin at a position
        # The join is tried on a copy first: a refused one must leave this flight untouched.
        trial = MissionLogic(
            path,
            params,
            self.safety,
            self.in_control,
            self.takeoff_altitude_m,
            self.conductors,
            record=False,
            phase=Phase.WAIT_HANDOVER,
        )
        trial._armed, trial._mode_ok = True, True
        trial._take_over(now_s, lp)
        if trial.phase == Phase.HOLD:
            why = next((e.detail for e in trial.events if e.event == "join_refused"), "")
            return self._refused(
                now_s, "path", f"{name}: {why.removesuffix(': braking and holding')}"
            )
        self._load_path(path, params)
        self._take_over(now_s, lp)
        joining = next((e.detail for e in reversed(self.events) if e.event == "join_started"), "")
        how = joining if self.phase == Phase.JOIN else "on the path: following it"
        self._event(now_s, "path_replaced", f"{name}: {how}")
        return CommandOutcome(True, f"{name}: {how}")

    @property
    def paused(self) -> bool:
        """Whether a ground station's pause holds the vehicle."""
        return self._paused_at is not None

    @property
    def streaming(self) -> bool:
        """Whether the service is the one flying (setpoints are expected from it)."""
        return self.phase in _FLYING and self._flying_allowed()

    @property
    def in_control_mode(self) -> bool:
        """Whether the vehicle is armed and in the service's control mode, as last seen."""
        return self._flying_allowed()

    @property
    def last_output(self) -> GuidanceOutput | None:
        """The latest guidance output (diagnostics)."""
        return self._last_out

    @property
    def hold_intervals_s(self) -> list[tuple[float, float]]:
        """(reached, end) of every recorded hold in vehicle time, for ``run_metrics``'s
        ``holds_s``; a hold still running ends at infinity."""
        return [(h.reached_s, math.inf if h.end_s is None else h.end_s) for h in self.holds]

    @property
    def current_segment(self) -> int | None:
        """The segment being flown (from 0): the one joined during JOIN, the latest guidance
        output's in FOLLOW (a hold's: the segment arriving at its waypoint); None otherwise."""
        if self.phase == Phase.JOIN:
            return self._join_segment
        if self.phase == Phase.FOLLOW and self._last_out is not None:
            return self._last_out.segment
        return None

    @property
    def mode(self) -> str:
        """The autopilot's mode name, as last seen."""
        return self._mode

    @property
    def armed(self) -> bool:
        """Whether the vehicle is armed, as last seen."""
        return self._armed

    # --- internals -----------------------------------------------------------------------------

    def _refused(self, now_s: float, command: str, why: str) -> CommandOutcome:
        # No event: the service's event of the command (who asked, and the answer) says it.
        return CommandOutcome(False, why)

    def _not_ours(self) -> str:
        how = "armed" if self._armed else "disarmed"
        return f"mode {self._mode or '-'}, {how}: not in the control mode, the pilot has it"

    def _not_following(self) -> str:
        if not self._flying_allowed():
            return self._not_ours()
        if self.phase == Phase.HOLD:
            held = self.failsafes[-1] if self.failsafes else "an abort"
            return f"holding after {held}: the pilot takes over"
        return f"not flying the path ({self.phase})"

    def _load_path(self, path: WaypointPath, params: GuidanceParams) -> None:
        """Make ``path`` the one flown, from its start, with its own pieces and guidance."""
        self.path = path
        self.params = params
        self._pieces = split_at_holds(path)
        self._piece_guidance = tuple(make_guidance(pc.path, params) for pc in self._pieces)
        self._piece = 0
        self._gstate = initial_state(self._piece_guidance[0])
        self._holding = None
        self._join = None
        self._join_hold = None
        self._paused_at = None
        self.resume_segment = None
        self.completed = False
        self.switch_times_s.clear()
        self.radii_m.clear()
        self.holds.clear()

    def _pause_step(self, now_s: float, lp: LocalPosition) -> Setpoint:
        """A position while paused: pull onto the pause point, failsafes checked."""
        q = self._paused_at
        assert q is not None
        p, v = lp.pos_ned_m, lp.vel_ned_m_s
        lead = self.params.lead_time_s
        p_lead = (p[0] + lead * v[0], p[1] + lead * v[1], p[2] + lead * v[2]) if lead else p
        k = HOLD_GAIN_1_S
        vel = _clip_norm(
            (k * (q[0] - p_lead[0]), k * (q[1] - p_lead[1]), k * (q[2] - p_lead[2])),
            self.params.speed_m_s,
        )
        seg = self.current_segment
        out = held_output(p, q, vel, self._hold_yaw_rad, 0 if seg is None else seg)
        if self._trajectory_mode:
            out = held_at(out, q)
        self._last_out = out
        # Guidance starts its next step afresh at ``resume``; positions here are no steps.
        self._last_step_ms = None
        err = following_error(self.path, p).error_m
        return self._checked(now_s, lp, err, out)

    def _flying_allowed(self) -> bool:
        return self._armed and self._mode_ok

    @property
    def _trajectory_mode(self) -> bool:
        return self.params.setpoints == "trajectory"

    def _can_fly(self, lp: LocalPosition, prev: LocalPosition | None) -> bool:
        if not self._flying_allowed():
            return False
        if self._landed_state is not None:
            return self._landed_state == c.MAV_LANDED_STATE_IN_AIR
        # No EXTENDED_SYS_STATE: the take-off height reached and a steady climb rate.
        height_m = -lp.pos_ned_m[2]
        steady = prev is not None and abs(lp.vel_ned_m_s[2]) < _STEADY_CLIMB_M_S
        return steady and height_m >= _AIRBORNE_HEIGHT_FRACTION * self.takeoff_altitude_m

    def _take_over(self, now_s: float, lp: LocalPosition) -> None:
        """Handed over: refuse, join the path, or follow it at once (see module doc)."""
        pos = lp.pos_ned_m
        target = self._resume_target(now_s, lp) or closest_point(self.path, pos)
        # No reference direction: the first setpoint points where guidance wants to go. A
        # multicopter has no heading of motion to turn; starting from its measured velocity
        # (the end of a take-off climb, say) would keep it moving away from the path while the
        # law turns that direction round at its turn-rate limit.
        self._vel_ref = (0.0, 0.0, 0.0)
        self._last_step_ms = None
        self._last_out = None
        self._min_error_m = target.distance_m
        self._error_check_armed = False
        self._holding = None
        self._join_hold = None
        self._paused_at = None
        seg = target.segment
        self._hold_yaw_rad = self.path.segments[seg].yaw_rad
        d_m = target.distance_m
        limit_m = self.safety.max_join_distance_m
        if d_m > limit_m:
            self._refuse(
                now_s,
                f"{d_m:.2f} m from the path, beyond safety.max_join_distance_m = {limit_m:g} m",
            )
            return
        if d_m <= JOIN_TOLERANCE_M:
            self._join = None
            self._error_check_armed = True
            self._set_phase(now_s, Phase.FOLLOW, f"handed over on the path, segment {seg + 1}")
            at_wp = self._hold_waypoint_at(target.point_ned_m, seg)
            if at_wp is not None:
                self._begin_hold(now_s, lp, at_wp)
            else:
                self._follow_segment(seg)
            return
        # The join leg, then the path's own segment from the join point on: one small path,
        # so the corner at the join point gets the same switcher, fillet and speed profile.
        q, seg = self._join_point(target.segment, target.along_m, d_m)
        path_wps = self.path.waypoints_ned_m
        wps: tuple[Vec3, ...]
        hold_wp = self._hold_waypoint_at(q, seg)
        if hold_wp is not None:
            # A hold waypoint is reached exactly: the leg ends there, no corner arc.
            wps = (pos, q)
            self._join_hold = hold_wp
        elif not _same(q, path_wps[seg + 1]):
            wps = (pos, q, path_wps[seg + 1])
        elif seg + 2 < len(path_wps):
            wps, seg = (pos, q, path_wps[seg + 2]), seg + 1
        else:  # the join point is the path's end: flying the leg completes the path
            wps = (pos, q)
        leg = WaypointPath(f"{self.path.name} join", wps[:2])
        if self.conductors:
            clr, name, where = path_clearance(leg, self.conductors)
            if clr < self.safety.min_clearance_m:
                at = ", ".join(f"{x:.2f}" for x in where)
                self._refuse(
                    now_s,
                    f"the join leg passes {clr:.2f} m from conductor {name} at NED ({at}); "
                    f"safety.min_clearance_m is {self.safety.min_clearance_m:g} m",
                )
                return
        self._join = make_guidance(WaypointPath(f"{self.path.name} join", wps), self.params)
        self._join_segment = seg
        self._join_t0_s = lp.time_boot_ms / 1000.0
        self._join_dist_m = d_m
        self._gstate = GuidanceState(0)
        at = ", ".join(f"{x:.2f}" for x in q)
        self._event(
            now_s,
            "join_started",
            f"{d_m:.2f} m from the path: joining segment {seg + 1} at NED ({at}) "
            f"at {self.params.speed_m_s:g} m/s",
        )
        self._set_phase(now_s, Phase.JOIN, f"handed over {d_m:.2f} m from the path")

    def _resume_target(self, now_s: float, lp: LocalPosition) -> PathPoint | None:
        """The nearest point of the saved segment, for the first hand-over after a restart,
        when within ``max_join_distance_m`` (see ``resume_segment``); else None."""
        seg, self.resume_segment = self.resume_segment, None
        if seg is None or seg >= len(self.path.segments):
            return None
        s = self.path.segments[seg]
        pos = lp.pos_ned_m
        t = min(max(project(s, pos), 0.0), s.length_m)
        p, u = s.start_ned_m, s.u
        q = (p[0] + t * u[0], p[1] + t * u[1], p[2] + t * u[2])
        d_m = math.dist(pos, q)
        t_s = lp.time_boot_ms / 1000.0
        if d_m > self.safety.max_join_distance_m:
            self._event(
                now_s,
                "resume_skipped",
                f"{d_m:.2f} m from segment {seg + 1} of the saved progress, beyond "
                f"safety.max_join_distance_m = {self.safety.max_join_distance_m:g} m: "
                "joining the nearest segment",
            )
            return None
        self._event(
            now_s,
            "resumed",
            f"at segment {seg + 1} of the saved progress, {d_m:.2f} m from it, "
            f"{t:.2f} m along it, at t = {t_s:.3f} s (vehicle time)",
        )
        return PathPoint(seg, t, q, d_m)

    def _hold_waypoint_at(self, q: Vec3, seg: int) -> int | None:
        """The waypoint with a hold that ``q`` (a point of segment ``seg``) is on, or None."""
        wps = self.path.waypoints_ned_m
        for k in (seg, seg + 1):
            if self.path.hold_s[k] > 0.0 and _same(q, wps[k]):
                return k
        return None

    def _follow_segment(self, seg: int) -> None:
        """Follow the path from its segment ``seg`` on: the piece holding it, from there."""
        for k, pc in enumerate(self._pieces):
            if pc.first_waypoint <= seg < pc.last_waypoint:
                self._piece = k
                self._gstate = GuidanceState(seg - pc.first_waypoint)
                return
        raise AssertionError(f"segment {seg} is in no piece")  # pragma: no cover

    def _begin_hold(self, now_s: float, lp: LocalPosition, waypoint: int) -> None:
        """Stop at ``waypoint`` (0-based), reached at this position, and hold there."""
        self._holding = _Holding(waypoint, self.path.hold_s[waypoint], lp.time_boot_ms)
        if self.record:
            self.holds.append(HoldRecord(waypoint, lp.time_boot_ms / 1000.0))
        self._hold_clock(now_s, lp)

    def _hold_clock(self, now_s: float, lp: LocalPosition) -> float | None:
        """The hold's time so far (s of vehicle time), or None while it approaches its
        waypoint; starts the clock (event ``hold_started``) on arrival."""
        h = self._holding
        assert h is not None
        if h.clock_ms is None:
            waited_s = ((lp.time_boot_ms - h.reached_ms) & 0xFFFFFFFF) / 1000.0
            dist_m = math.dist(lp.pos_ned_m, self.path.waypoints_ned_m[h.waypoint])
            if dist_m > HOLD_ARRIVAL_M and waited_s < HOLD_APPROACH_MAX_S:
                return None
            h.clock_ms = lp.time_boot_ms
            t_s = lp.time_boot_ms / 1000.0
            if self.record and self.holds and self.holds[-1].start_s is None:
                r = self.holds[-1]
                self.holds[-1] = HoldRecord(r.waypoint, r.reached_s, t_s)
            self._event(
                now_s,
                "hold_started",
                f"waypoint {h.waypoint + 1} at t = {t_s:.3f} s (vehicle time), {dist_m:.3f} m "
                f"from it: holding {h.hold_s:g} s",
            )
        return ((lp.time_boot_ms - h.clock_ms) & 0xFFFFFFFF) / 1000.0

    def _hold_output(self, waypoint: int, p_lead: Vec3, pos: Vec3) -> GuidanceOutput:
        """The position hold's setpoint on a hold waypoint, as a guidance output.

        The yaw and segment are those of the segment arriving there (the first segment at the
        path's start): the heading is kept while holding, turned when the next piece starts.
        """
        q = self.path.waypoints_ned_m[waypoint]
        seg = max(waypoint - 1, 0)
        k = HOLD_GAIN_1_S
        vel = _clip_norm(
            (k * (q[0] - p_lead[0]), k * (q[1] - p_lead[1]), k * (q[2] - p_lead[2])),
            self.params.speed_m_s,
        )
        out = held_output(pos, q, vel, self.path.segments[seg].yaw_rad, seg)
        return held_at(out, q) if self._trajectory_mode else out

    def _hold_step(
        self, now_s: float, lp: LocalPosition, t_s: float, p_lead: Vec3
    ) -> Setpoint | None:
        """A position during a hold: the hold's setpoint, or None once it is over (the same
        position then steps the next piece)."""
        h = self._holding
        assert h is not None
        elapsed_s = self._hold_clock(now_s, lp)
        if elapsed_s is None or elapsed_s < h.hold_s:
            err = following_error(self.path, lp.pos_ned_m).error_m
            out = self._hold_output(h.waypoint, p_lead, lp.pos_ned_m)
            self._last_out = out
            if self.record:
                self.samples.append(Sample(t_s, lp.pos_ned_m, err, out, holding=True))
            self._hold_yaw_rad = out.yaw_rad
            return self._checked(now_s, lp, err, out)
        self._holding = None
        if self.record and self.holds and self.holds[-1].end_s is None:
            r = self.holds[-1]
            self.holds[-1] = HoldRecord(r.waypoint, r.reached_s, r.start_s, t_s)
        self._event(
            now_s,
            "hold_done",
            f"waypoint {h.waypoint + 1} at t = {t_s:.3f} s (vehicle time): held {elapsed_s:.3f} s",
        )
        if h.waypoint == len(self.path.waypoints_ned_m) - 1:
            self.completed = True
            self._set_phase(now_s, Phase.DONE, "last waypoint reached and held")
            return self._brake()
        self._follow_segment(h.waypoint)
        # From rest: the first setpoint points where guidance wants to go (as at a hand-over).
        self._vel_ref = (0.0, 0.0, 0.0)
        return None

    def _path_output(self, out: GuidanceOutput) -> tuple[GuidanceOutput, int | None]:
        """A piece's output in the whole path's indices, and the hold waypoint it reached."""
        pc = self._pieces[self._piece]
        first = pc.first_waypoint
        if first:
            switched = out.switched_at + first if out.switched_at >= 0 else -1
            out = out._replace(segment=out.segment + first, switched_at=switched)
        if not out.done:
            return out, None
        last = len(self.path.waypoints_ned_m) - 1
        if pc.last_waypoint < last or self.path.hold_s[last] > 0.0:
            return out._replace(done=False), pc.last_waypoint
        return out, None

    def _join_point(self, seg: int, along_m: float, d_m: float) -> tuple[Vec3, int]:
        """Where the join leg meets the path, and on which segment.

        ``d_m`` ahead of the nearest point on its segment (a 45° merge, not a right-angle
        corner), at most to the segment's end, so no waypoint is skipped. On the first segment
        the merge is no longer than the distance already gone along it: before the path's
        start the join goes to the start itself, and just past it the join point moves away
        from the start continuously (a hand-over a few millimetres either side of the start
        must not decide whether the first metres of the path are flown).
        """
        s = self.path.segments[seg]
        ahead_m = min(d_m, along_m) if seg == 0 else d_m
        t = min(along_m + ahead_m, s.length_m)
        p, u = s.start_ned_m, s.u
        return (p[0] + t * u[0], p[1] + t * u[1], p[2] + t * u[2]), seg

    def _refuse(self, now_s: float, why: str) -> None:
        self.failsafes.append("join_refused")
        self._event(now_s, "join_refused", f"{why}: braking and holding")
        self._set_phase(now_s, Phase.HOLD, "join refused")

    def _joined(self, now_s: float, t_s: float, err_m: float) -> None:
        """The join leg is flown: follow the path from the joined segment on (or hold first)."""
        self._join = None
        if self._join_hold is None:
            self._follow_segment(self._join_segment)
        self._event(
            now_s,
            "joined",
            f"on segment {self._join_segment + 1} after {t_s - self._join_t0_s:.1f} s "
            f"(hand-over {self._join_dist_m:.2f} m from the path, now {err_m:.2f} m)",
        )
        self._set_phase(now_s, Phase.FOLLOW, "joined the path")

    def _follow(self, now_s: float, lp: LocalPosition) -> Setpoint:
        if self._last_step_ms is None:
            dt_s = 1.0 / 20.0
            self._trajectory.restart()
        else:
            dt_s = ((lp.time_boot_ms - self._last_step_ms) & 0xFFFFFFFF) / 1000.0
            if dt_s < _MIN_DT_S:
                return self._repeat()
            dt_s = min(dt_s, _MAX_DT_S)
        self._last_step_ms = lp.time_boot_ms
        t_s = lp.time_boot_ms / 1000.0
        lead = self.params.lead_time_s
        v = lp.vel_ned_m_s
        p = lp.pos_ned_m
        # Latency compensation: guidance acts on where the vehicle will be when it answers.
        p_lead = (p[0] + lead * v[0], p[1] + lead * v[1], p[2] + lead * v[2]) if lead else p
        if self._holding is not None:
            held = self._hold_step(now_s, lp, t_s, p_lead)
            if held is not None:
                return held
        prev_out = self._last_out
        joining = self._join is not None
        g = self._join if self._join is not None else self._piece_guidance[self._piece]
        self._gstate, out = step(g, self._gstate, p_lead, self._vel_ref, dt_s)
        law_vel: Vec3 | None = None
        if self._trajectory_mode and not out.done:
            law_vel = out.vel_ned_m_s
            out = self._trajectory.output(g, self._gstate.segment, out, p, v, dt_s)
        err = following_error(self.path, lp.pos_ned_m).error_m
        hold_at: int | None = None
        if joining:
            # The join leg's own indices mean nothing to a ground station: report the segment
            # being joined, and no waypoint of the path reached.
            # Yaw already that of the path: the robot arrives aligned, with one turn at most.
            joined = out.switched_at == 1 or out.done
            yaw = self.path.segments[self._join_segment].yaw_rad
            out = out._replace(segment=self._join_segment, switched_at=-1, done=False, yaw_rad=yaw)
            if joined:
                hold_at = self._join_hold
                self._joined(now_s, t_s, err)
        else:
            out, hold_at = self._path_output(out)
        if hold_at is not None:
            out = self._hold_output(hold_at, p_lead, p)._replace(switched_at=out.switched_at)
            law_vel = None
        self._last_out = out
        if self.record:
            self.samples.append(Sample(t_s, lp.pos_ned_m, err, out))
        if out.switched_at >= 0:
            self.switch_times_s[out.switched_at] = t_s
            if prev_out is not None:
                self.radii_m[out.switched_at] = prev_out.acceptance_radius_m
            self._event(now_s, "waypoint", f"reached waypoint {out.switched_at + 1}")
        if hold_at is not None:
            self._begin_hold(now_s, lp, hold_at)
        self._hold_yaw_rad = out.yaw_rad
        if out.done:
            self.completed = True
            self._set_phase(now_s, Phase.DONE, "last waypoint reached")
            return self._brake()
        return self._checked(now_s, lp, err, out, law_vel)

    def _checked(
        self,
        now_s: float,
        lp: LocalPosition,
        err: float,
        out: GuidanceOutput,
        law_vel: Vec3 | None = None,
    ) -> Setpoint:
        """The failsafe checks on this position, then ``out`` as a limited setpoint.

        ``law_vel``: the law's own velocity where ``out`` sends another (a trajectory
        setpoint's); the law's next step turns from it, as it turns from its own setpoint in
        velocity mode."""
        self._min_error_m = min(self._min_error_m, err)
        if err <= self.safety.max_following_error_m and self._join is None:
            self._error_check_armed = True
        if self._error_check_armed and err > self.safety.max_following_error_m:
            return self._fault(now_s, "following_error", f"{err:.2f} m from the path")
        if not self._error_check_armed and err > self._min_error_m + self.safety.join_divergence_m:
            return self._fault(
                now_s,
                "join_diverging",
                f"{err:.2f} m from the path, {err - self._min_error_m:.2f} m above the "
                f"{self._min_error_m:.2f} m reached since the hand-over",
            )
        if self.conductors:
            clr, name = clearance_m(self.conductors, lp.pos_ned_m)
            if clr < self.safety.min_clearance_m:
                return self._fault(now_s, "clearance", f"{clr:.2f} m from conductor {name}")
        sp = self._limited(out)
        if sp is None:
            return self._fault(now_s, "non_finite", "guidance output not finite")
        self._vel_ref = (
            sp.vel_ned_m_s if law_vel is None else _clip_norm(law_vel, self.safety.max_speed_m_s)
        )
        return sp

    def _repeat(self) -> Setpoint:
        out = self._last_out
        if out is None:
            return self._brake()
        sp = self._limited(out)
        return sp if sp is not None else self._brake()

    def _limited(self, out: GuidanceOutput) -> Setpoint | None:
        vals = (*out.vel_ned_m_s, *out.accel_ned_m_s2, out.yaw_rad)
        if not all(math.isfinite(x) for x in vals):
            return None
        target = out.target_ned_m
        if target is not None and not all(math.isfinite(x) for x in target):
            return None
        return Setpoint(
            _clip_norm(out.vel_ned_m_s, self.safety.max_speed_m_s),
            _clip_norm(out.accel_ned_m_s2, self.safety.max_accel_m_s2),
            out.yaw_rad,
            pos_ned_m=target,
        )

    def _fault(self, now_s: float, name: str, detail: str) -> Setpoint:
        self.failsafes.append(name)
        self._event(now_s, name, f"{detail}: braking and holding")
        self._set_phase(now_s, Phase.HOLD, name)
        return self._brake()

    def _brake(self) -> Setpoint:
        return Setpoint((0.0, 0.0, 0.0), None, self._hold_yaw_rad, brake=True)

    def _set_phase(self, now_s: float, phase: Phase, why: str) -> None:
        if phase != self.phase:
            self._event(now_s, "phase", f"{self.phase} -> {phase}: {why}")
            self.phase = phase

    def _event(self, now_s: float, name: str, detail: str) -> None:
        self.events.append(Event(now_s, name, detail))


_FLYING = (Phase.JOIN, Phase.FOLLOW, Phase.HOLD)


def _ned(p: Vec3) -> str:
    return ", ".join(f"{x:.2f}" for x in p)


def _same(a: Vec3, b: Vec3) -> bool:
    return abs(a[0] - b[0]) + abs(a[1] - b[1]) + abs(a[2] - b[2]) <= 1e-9


def _clip_norm(v: Vec3, limit: float) -> Vec3:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n <= limit:
        return v
    s = limit / n
    return (v[0] * s, v[1] * s, v[2] * s)
