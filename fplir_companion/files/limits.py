"""The pre-flight refusal of what the vehicle may not fly: heights, speeds and corner
accelerations.

The service clips every setpoint to ``safety.max_speed_m_s`` and ``safety.max_accel_m_s2``
(``mission.logic``). A flight that needs more would not be flown as planned: its corner
fillets are sized for a speed it never reaches, or its arcs are cut short of the centripetal
acceleration they need. So ``check``, ``compare``, ``demo`` and ``run`` refuse such a flight
before anything is started or sent, with one ``ConfigError`` line naming the value, the limit
and where each came from (exit code 2 in the command line):

- the cruise speed, from ``--speed``, the path file's ``speed_m_s`` or the config's
  ``guidance.speed_m_s``, above ``safety.max_speed_m_s``;
- a corner arc whose v²/R (``guidance.limits.corner_demands``) is above
  ``safety.max_accel_m_s2``; the worst corner is named by its waypoint;
- the join's 45° merge onto the path (``guidance.limits.join_demand``) likewise;
- a waypoint below the ground, or one flown through below ``safety.min_height_m``
  (``check_heights``: the rule is there).

A demand equal to the limit is accepted (within rounding): ``improved``'s ``ardupilot`` profile
sizes its arcs for exactly 1 m/s², the shipped limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import SafetyConfig
from fplir_companion.guidance.limits import CornerDemand, corner_demands, join_demand
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath

#: Relative margin within which a demand counts as equal to its limit (float rounding of v²/R).
_ROUNDING = 1e-9

#: Height (m) within which a waypoint counts as at ``safety.min_height_m`` (float rounding
#: of an imported altitude).
_HEIGHT_ROUNDING_M = 1e-9

#: The ``source`` of a ``CompanionConfig`` built from defaults, and how the messages name it.
_DEFAULTS_SOURCE = "<defaults>"
_DEFAULTS_NAME = "built-in default"


def config_name(config_source: str) -> str:
    """How a message names the config a limit came from: its file, or the built-in default."""
    return _DEFAULTS_NAME if config_source == _DEFAULTS_SOURCE else config_source


@dataclass(frozen=True, slots=True)
class SpeedOrigin:
    """A flight's cruise speed and where it came from.

    Attributes
    ----------
    speed_m_s:
        The cruise speed (m/s).
    source:
        ``"--speed"``, the path file, or the config file (``"<defaults>"`` for the defaults).
    key:
        The key inside ``source``: ``""`` for ``--speed``, ``speed_m_s`` for a path file,
        ``guidance.speed_m_s`` for the config.
    """

    speed_m_s: float
    source: str
    key: str


def flight_speed(
    cli_speed_m_s: float | None,
    path: WaypointPath,
    path_file: str,
    config_speed_m_s: float,
    config_source: str,
) -> SpeedOrigin:
    """The speed a flight flies at, with its origin: ``--speed``, else the path's, else the
    config's ``guidance.speed_m_s`` (the order of ``service.planning.service_params``)."""
    if cli_speed_m_s is not None:
        return SpeedOrigin(cli_speed_m_s, "--speed", "")
    if path.speed_m_s is not None:
        return SpeedOrigin(path.speed_m_s, path_file, "speed_m_s")
    return SpeedOrigin(config_speed_m_s, config_source, "guidance.speed_m_s")


def _above(value: float, limit: float) -> bool:
    return not value <= limit * (1.0 + _ROUNDING)


def check_speed(origin: SpeedOrigin, safety: SafetyConfig, config_source: str) -> None:
    """Refuse a cruise speed above ``safety.max_speed_m_s``.

    Raises
    ------
    ConfigError
        ``SOURCE: KEY: V m/s exceeds safety.max_speed_m_s = L m/s (CONFIG)``.
    """
    limit = safety.max_speed_m_s
    if not math.isfinite(origin.speed_m_s) or _above(origin.speed_m_s, limit):
        raise ConfigError(
            origin.source,
            origin.key,
            f"{origin.speed_m_s} m/s exceeds safety.max_speed_m_s = {limit} m/s "
            f"({config_name(config_source)})",
        )


def _needs(d: CornerDemand, method: str) -> str:
    return (
        f"needs {d.accel_m_s2:.2f} m/s² at {d.speed_m_s:.2f} m/s with fillet radius "
        f"R = {d.radius_m:.3f} m ({method})"
    )


def check_accel(
    path: WaypointPath,
    path_file: str,
    params: GuidanceParams,
    origin: SpeedOrigin,
    safety: SafetyConfig,
    config_source: str,
    *,
    join: bool = True,
) -> None:
    """Refuse corner arcs, and (``join``) the join's merge, needing more than
    ``safety.max_accel_m_s2``.

    Parameters
    ----------
    path, path_file:
        The path and the file it came from (named in the message).
    params:
        The guidance parameters that would fly it.
    origin:
        The cruise speed's origin, named when the join is refused.
    safety, config_source:
        The limits and the config they came from.
    join:
        Check the join too: flights through the service, which joins the path from wherever
        it is handed over (the kinematic model starts on the path).

    Raises
    ------
    ConfigError
        ``FILE: waypoint[N]: corner K (θ°) needs A m/s² at V m/s with fillet radius R = r m
        (METHOD), above safety.max_accel_m_s2 = L m/s² (CONFIG)`` for the worst corner above
        the limit, or ``SOURCE: KEY: the join's 45° merge onto the path at V m/s needs ...``.
    """
    limit = safety.max_accel_m_s2
    where = f"above safety.max_accel_m_s2 = {limit} m/s² ({config_name(config_source)})"
    over = [d for d in corner_demands(path, params) if _above(d.accel_m_s2, limit)]
    if over:
        worst = max(over, key=lambda d: d.accel_m_s2)
        more = len(over) - 1
        also = f"; {more} more corner{'s' if more > 1 else ''} above it" if more else ""
        raise ConfigError(
            path_file,
            f"waypoint[{worst.waypoint + 1}]",
            f"corner {worst.waypoint} ({math.degrees(worst.angle_rad):.1f}°) "
            f"{_needs(worst, params.method)}, {where}{also}",
        )
    merge = join_demand(params) if join else None
    if merge is not None and _above(merge.accel_m_s2, limit):
        raise ConfigError(
            origin.source,
            origin.key,
            f"the join's 45° merge onto the path at {params.speed_m_s} m/s "
            f"{_needs(merge, params.method)}, {where}",
        )


def check_heights(
    path: WaypointPath, path_file: str, safety: SafetyConfig, config_source: str
) -> None:
    """Refuse a path that would fly the robot into, or too near, the ground.

    The ground is the local origin's height, down = 0: the origin is the autopilot's home (its
    EKF origin), set where the robot stands on the ground before it takes off, and the
    service has no terrain model. Heights are -down. The rule:

    - no waypoint is below the ground (down > 0), the first included (path files refuse it
      at load already, naming the key; this holds for any path);
    - every waypoint after the first is at least ``safety.min_height_m`` above the ground:
      the robot flies through each of them, holds at them, or ends at the last one (a path
      that ends with ``on_done = "land"`` is landed from its last waypoint by the autopilot's
      LAND, so that one is flown at height too);
    - the first waypoint may be lower, down to the ground: it is where a path starts from the
      take-off point (``paper-abc``, ``climb-then-level``, ``line-approach`` and the
      approaches ``plan`` writes start at down 0). The robot takes off first (to the take-off
      height) and joins the path ahead of where it stands; the segments after the second
      waypoint are straight lines between waypoints at height, so they are at height too.

    Raises
    ------
    ConfigError
        ``FILE: waypoint[N]: H m above the ground (down_m = D), below safety.min_height_m =
        M m (CONFIG); ...`` for the first waypoint too low (N from 1), or
        ``FILE: waypoint[N]: D m below the ground ...``.
    """
    limit = safety.min_height_m
    for k, (_, _, down_m) in enumerate(path.waypoints_ned_m):
        key = f"waypoint[{k + 1}]"
        if down_m > 0.0:
            raise ConfigError(
                path_file,
                key,
                f"{down_m:g} m below the ground (down_m = {down_m:g}; down > 0 is below the "
                "local origin, the take-off point on the ground)",
            )
        height_m = -down_m + 0.0
        if k > 0 and height_m < limit - _HEIGHT_ROUNDING_M:
            raise ConfigError(
                path_file,
                key,
                f"{height_m:g} m above the ground (down_m = {down_m + 0.0:g}), below "
                f"safety.min_height_m = {limit:g} m ({config_name(config_source)}): every "
                "waypoint after the first is flown through at height",
            )


def check_wind(
    wind_ned_m_s: tuple[float, float, float],
    gust_m_s: float,
    safety: SafetyConfig,
    config_source: str,
) -> None:
    """Refuse air stronger than ``safety.max_wind_m_s``: the steady wind's speed plus three
    times the gust intensity (the gust stays below that 99.7 % of the time).

    Raises
    ------
    ConfigError
        ``--wind: N,E,D is S m/s (+ 3 × G m/s gust = T m/s), above safety.max_wind_m_s = L m/s
        (CONFIG)``.
    """
    limit = safety.max_wind_m_s
    speed = math.sqrt(sum(x * x for x in wind_ned_m_s))
    total = speed + 3.0 * gust_m_s
    if _above(total, limit):
        wind = ",".join(f"{x:g}" for x in wind_ned_m_s)
        gust = f" + 3 × {gust_m_s:g} m/s gust = {total:.3g} m/s" if gust_m_s > 0.0 else ""
        raise ConfigError(
            "--wind",
            "",
            f"{wind} is {speed:.3g} m/s{gust}, above safety.max_wind_m_s = {limit:g} m/s "
            f"({config_name(config_source)})",
        )
