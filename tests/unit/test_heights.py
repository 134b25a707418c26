"""Paths into or near the ground are refused: below the ground at load, below
``safety.min_height_m`` by ``check``, ``demo``, ``run`` and ``compare`` (``files.limits``).

Each refusal is one line on stderr naming the file and the waypoint (from 1), exit code 2,
nothing started: ``demo`` and ``run`` refuse before a SITL or a link is opened.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError
from fplir_companion.files.config import CompanionConfig, SafetyConfig
from fplir_companion.files.limits import check_heights
from fplir_companion.guidance.path import WaypointPath

#: An L at 2 m written with the sign of the heights flipped: all 3 m below the ground.
UNDERGROUND = """name = "underground"
speed_m_s = 0.2
[[waypoint]]
north_m = 0.0
east_m = 0.0
down_m = 3.0
[[waypoint]]
north_m = 5.0
east_m = 0.0
down_m = 3.0
[[waypoint]]
north_m = 5.0
east_m = 5.0
down_m = 3.0
"""

BELOW_GROUND_LINE = (
    "waypoint[1].down_m: 3 m is below the ground: down_m > 0 is below the local origin (the "
    "take-off point, on the ground); 3 m up is down_m = -3"
)


def _path(down_m: tuple[float, ...], extra: str = "") -> str:
    """A path file's text: waypoints 5 m apart going north at the given downs."""
    wps = "".join(
        f"[[waypoint]]\nnorth_m = {5.0 * k}\neast_m = 0.0\ndown_m = {d}\n"
        for k, d in enumerate(down_m)
    )
    return f'name = "p"\nspeed_m_s = 0.2\n{extra}{wps}'


def _write(tmp_path: Path, name: str, text: str) -> Path:
    f = tmp_path / name
    f.write_text(text, encoding="utf-8")
    return f


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run the command line; assert exit 2, nothing on stdout, one line on stderr: that line."""
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    return lines[0]


def _config(tmp_path: Path, text: str = "") -> Path:
    # auto_start off and no zenoh: `run` would wait for a pilot, but never gets that far.
    return _write(tmp_path, "companion.toml", f"[zenoh]\nenabled = false\n{text}")


# ---------------------------------------------------------------- below the ground


@pytest.mark.parametrize("command", ["check", "demo", "compare"])
def test_a_path_below_the_ground_is_refused(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _write(tmp_path, "underground.toml", UNDERGROUND)
    line = _refused(capsys, [command, "--path", str(f)])
    assert line == f"fplir-companion: {f}: {BELOW_GROUND_LINE}"


def test_run_refuses_a_path_below_the_ground(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _write(tmp_path, "underground.toml", UNDERGROUND)
    cfg = _config(tmp_path)
    line = _refused(capsys, ["run", "--config", str(cfg), "--path", str(f)])
    assert line == f"fplir-companion: {f}: {BELOW_GROUND_LINE}"


def test_one_waypoint_below_the_ground_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _write(tmp_path, "dip.toml", _path((0.0, -2.0, 0.5, -2.0)))
    line = _refused(capsys, ["check", "--path", str(f)])
    assert line == (
        f"fplir-companion: {f}: waypoint[3].down_m: 0.5 m is below the ground: down_m > 0 is "
        "below the local origin (the take-off point, on the ground); 0.5 m up is down_m = -0.5"
    )


def test_a_start_below_the_ground_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _write(tmp_path, "start.toml", _path((-2.0, -2.0), "start_ned_m = [0.0, 0.0, 1.0]\n"))
    line = _refused(capsys, ["check", "--path", str(f)])
    assert line == (
        f"fplir-companion: {f}: start_ned_m: 1 m is below the ground: down_m > 0 is below the "
        "local origin (the take-off point, on the ground); 1 m up is down_m = -1"
    )


# ---------------------------------------------------------------- safety.min_height_m


def test_a_waypoint_flown_below_min_height_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _write(tmp_path, "skim.toml", _path((0.0, -2.0, -0.1, -2.0)))
    expected = (
        f"fplir-companion: {f}: waypoint[3]: 0.1 m above the ground (down_m = -0.1), below "
        "safety.min_height_m = 0.3 m (built-in default): every waypoint after the first is "
        "flown through at height"
    )
    for command in ("check", "demo", "compare"):
        assert _refused(capsys, [command, "--path", str(f)]) == expected, command
    cfg = _config(tmp_path)
    line = _refused(capsys, ["run", "--config", str(cfg), "--path", str(f)])
    assert line == expected.replace("built-in default", str(cfg))


def test_the_limit_comes_from_the_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _write(tmp_path, "low.toml", _path((0.0, -1.5, -1.5)))
    high = _config(tmp_path, "[safety]\nmin_height_m = 2.0\n")
    line = _refused(capsys, ["check", "--path", str(f), "--config", str(high)])
    assert line == (
        f"fplir-companion: {f}: waypoint[2]: 1.5 m above the ground (down_m = -1.5), below "
        f"safety.min_height_m = 2 m ({high}): every waypoint after the first is flown through "
        "at height"
    )
    # At the limit is accepted, and 0 allows the ground itself.
    at = _config(tmp_path, "[safety]\nmin_height_m = 1.5\n")
    assert main(["check", "--path", str(f), "--config", str(at)]) == 0
    ground = _write(tmp_path, "ground.toml", _path((0.0, 0.0, -1.0), "start_ned_m = [-1, 0, 0]\n"))
    zero = _config(tmp_path, "[safety]\nmin_height_m = 0.0\n")
    assert main(["check", "--path", str(ground), "--config", str(zero)]) == 0
    capsys.readouterr()


def test_the_first_waypoint_may_be_on_the_ground(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The take-off point: paper-abc, climb-then-level and line-approach start there.
    f = _write(tmp_path, "climb.toml", _path((0.0, -0.3, -2.0)))
    assert main(["check", "--path", str(f)]) == 0
    assert capsys.readouterr().out.startswith(f"{f}: ok: p, 3 waypoints")


def test_a_landing_waypoint_is_flown_at_height(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # on_done = "land" lands from the last waypoint (the autopilot's LAND): guidance does not
    # fly it down to the ground.
    f = _write(tmp_path, "land.toml", _path((-2.0, -2.0, 0.0), 'on_done = "land"\n'))
    line = _refused(capsys, ["check", "--path", str(f)])
    assert line == (
        f"fplir-companion: {f}: waypoint[3]: 0 m above the ground (down_m = 0), below "
        "safety.min_height_m = 0.3 m (built-in default): every waypoint after the first is "
        "flown through at height"
    )


def test_check_heights_on_any_path() -> None:
    safety = SafetyConfig(min_height_m=0.5)
    ok = WaypointPath("ok", ((0.0, 0.0, 0.0), (5.0, 0.0, -0.5), (5.0, 5.0, -3.0)))
    check_heights(ok, "ok.toml", safety, "c.toml")
    sunk = WaypointPath("sunk", ((0.0, 0.0, 0.25), (5.0, 0.0, -2.0)))
    with pytest.raises(ConfigError) as info:
        check_heights(sunk, "sunk.toml", safety, "c.toml")
    assert str(info.value) == (
        "sunk.toml: waypoint[1]: 0.25 m below the ground (down_m = 0.25; down > 0 is below the "
        "local origin, the take-off point on the ground)"
    )
    low = WaypointPath("low", ((0.0, 0.0, -2.0), (5.0, 0.0, -2.0), (5.0, 5.0, -0.4999)))
    with pytest.raises(ConfigError, match=r"^low\.toml: waypoint\[3\]: 0\.4999 m above"):
        check_heights(low, "low.toml", safety, "c.toml")
    assert CompanionConfig().safety.min_height_m == 0.3


# ---------------------------------------------------------------- imported missions


def _plan(tmp_path: Path, frame: int, alt_m: float, home_alt_m: float) -> Path:
    """A QGroundControl plan: two waypoints at ``alt_m`` in ``frame`` over a home."""

    def wp(lat: float) -> dict[str, object]:
        return {
            "type": "SimpleItem",
            "command": 16,
            "frame": frame,
            "params": [0, 0, 0, None, lat, 8.0, alt_m],
            "autoContinue": True,
        }

    plan = {
        "fileType": "Plan",
        "version": 1,
        "mission": {
            "version": 2,
            "plannedHomePosition": [47.0, 8.0, home_alt_m],
            "items": [wp(47.0), wp(47.00003)],
        },
    }
    f = tmp_path / "mission.plan"
    f.write_text(json.dumps(plan), encoding="utf-8")
    return f


def test_a_plan_in_the_amsl_frame_below_its_home_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _plan(tmp_path, 0, 3.0, 584.0)
    line = _refused(capsys, ["check", "--path", str(f)])
    assert line == (
        f"fplir-companion: {f}: mission.items[0].params[6]: altitude 3 m above mean sea level "
        "(frame 0 GLOBAL) is 581.00 m below the home at 584 m AMSL: below the ground (a height "
        "above the home is frame 3 GLOBAL_RELATIVE_ALT)"
    )
    # The same altitude above the home (frame 3), or 587 m AMSL, is 3 m up.
    for frame, alt in ((3, 3.0), (0, 587.0)):
        ok = _plan(tmp_path, frame, alt, 584.0)
        assert main(["check", "--path", str(ok)]) == 0
        assert capsys.readouterr().out.startswith(f"{ok}: ok: mission, 2 waypoints, 3.34 m")


def test_a_plan_in_a_terrain_frame_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _plan(tmp_path, 10, 3.0, 584.0)
    line = _refused(capsys, ["check", "--path", str(f)])
    assert line == (
        f"fplir-companion: {f}: mission.items[0].frame: frame 10 GLOBAL_TERRAIN_ALT (altitude "
        "above the terrain) is not supported: without a terrain model it has no local down; use "
        "frame 3 GLOBAL_RELATIVE_ALT (above the home) or 0 GLOBAL (above mean sea level)"
    )


def test_a_plan_skimming_the_ground_is_refused_by_min_height(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 0.2 m above the home in frame 3: above the ground, below the 0.3 m default.
    f = _plan(tmp_path, 3, 0.2, 584.0)
    line = _refused(capsys, ["check", "--path", str(f)])
    assert line == (
        f"fplir-companion: {f}: waypoint[2]: 0.2 m above the ground (down_m = -0.2), below "
        "safety.min_height_m = 0.3 m (built-in default): every waypoint after the first is "
        "flown through at height"
    )
