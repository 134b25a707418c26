"""Start the real ``fplir-sitl`` process on free loopback ports for the integration tests.

A thin layer over ``fplir_companion.sim.sitl_process`` (the one launcher, shared with ``demo``):
tests always get the TCP server too, so a pilot or ground-station client can connect.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from fplir_companion.sim.sitl_process import (
    SitlProcess,
    free_tcp_port,
    free_udp_port,
    sitl_command,
)
from fplir_companion.sim.sitl_process import start_sitl as _start

SitlHandle = SitlProcess

__all__ = [
    "SHORT_L_TOML",
    "SitlHandle",
    "free_tcp_port",
    "free_udp_port",
    "sitl_command",
    "start_sitl",
    "write_mission_config",
    "write_path",
]


def write_mission_config(folder: Path, connection: str) -> Path:
    """``folder/companion.toml`` for ``run --mission`` against a SITL at ``connection``: the
    cycle may arm and take off by itself (``auto_start``), zenoh off. Its path."""
    cfg = folder / "companion.toml"
    cfg.write_text(
        f'[mavlink]\nconnection = "{connection}"\n'
        "[mission]\nauto_start = true\n"
        "[zenoh]\nenabled = false\n",
        encoding="utf-8",
    )
    return cfg


#: A short path file: two corners (90° level, then a climbing turn), 3 m up, 0.5 m/s, about
#: 20-25 s of flight (``compare`` and ``tune`` on ArduCopter fly it).
SHORT_L_TOML = """name = "short-l"
frame = "local_ned"
speed_m_s = 0.5
[[waypoint]]
north_m = 0.0
east_m = 0.0
down_m = -3.0
[[waypoint]]
north_m = 4.0
east_m = 0.0
down_m = -3.0
[[waypoint]]
north_m = 4.0
east_m = 3.0
down_m = -3.5
[[waypoint]]
north_m = 7.0
east_m = 3.0
down_m = -3.5
"""


def start_sitl(
    tmp_path: Path,
    *,
    speedup: float = 10.0,
    start_ned_m: tuple[float, float, float] | None = None,
    udp_ports: list[int] | None = None,
    extra_args: list[str] | None = None,
    ready_timeout_s: float = 15.0,
) -> SitlProcess:
    """``fplir-sitl`` serving TCP on a free port and sending UDP to ``udp_ports``.

    ``tmp_path`` is the test's folder (kept for the callers' signature; the SITL's stderr is
    held by the handle and quoted in the error when it does not start).
    """
    del tmp_path
    return _start(
        speedup=speedup,
        start_ned_m=start_ned_m,
        udp_ports=udp_ports,
        serve_tcp=True,
        extra_args=extra_args or (),
        ready_timeout_s=ready_timeout_s,
    )


def write_path(
    tmp_path: Path,
    waypoints: Sequence[Sequence[float]],
    speed_m_s: float,
    name: str = "test",
    start_ned_m: Sequence[float] | None = None,
) -> Path:
    """A TOML path file of ``waypoints`` (NED m) at ``speed_m_s`` in ``tmp_path``, the robot
    starting at ``start_ned_m`` when given."""
    lines = [f'name = "{name}"', 'frame = "local_ned"', f"speed_m_s = {speed_m_s}"]
    if start_ned_m is not None:
        lines.append(f"start_ned_m = [{', '.join(str(float(x)) for x in start_ned_m)}]")
    lines.append("")
    for n, e, d in waypoints:
        lines += ["[[waypoint]]", f"north_m = {n}", f"east_m = {e}", f"down_m = {d}", ""]
    file = tmp_path / "path.toml"
    file.write_text("\n".join(lines), encoding="utf-8")
    return file
