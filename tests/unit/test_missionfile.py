"""Mission files: the schema, the rules between legs, distances along conductors, and the
stop before towers, with hand-computed geometry."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fplir_companion.errors import ConfigError, PathFileError
from fplir_companion.files.missionfile import (
    Fly,
    LandOnLine,
    LiftOff,
    Walk,
    load_mission,
)
from fplir_companion.files.pathfile import config_dir

# Two straight spans along north at east 0, 10 m up, over three 2 m x 2 m towers 10 m high
# standing west of the line (east -2..0): each conductor touches its towers' top east edge.
CONDUCTORS = """frame = "local_ned"
[[conductor]]
name = "L1"
points_ned_m = [[0.0, 0.0, -10.0], [40.0, 0.0, -10.0]]
[[conductor]]
name = "L2"
points_ned_m = [[40.0, 0.0, -10.0], [80.0, 0.0, -10.0]]
[[tower]]
name = "T0"
base_ned_m = [0.0, -1.0, 0.0]
size_m = [2.0, 2.0, 10.0]
[[tower]]
name = "T1"
base_ned_m = [40.0, -1.0, 0.0]
size_m = [2.0, 2.0, 10.0]
[[tower]]
name = "T2"
base_ned_m = [80.0, -1.0, 0.0]
size_m = [2.0, 2.0, 10.0]
"""

GOOD = """name = "cycle"
conductors = "../conductors/spans.toml"
speed_m_s = 0.3
[[leg]]
kind = "land_on_line"
conductor = "L1"
at_m = 10.0
[[leg]]
kind = "walk"
to_m = 30.0
speed_m_s = 0.5
[[leg]]
kind = "lift_off"
[[leg]]
kind = "land_on_line"
conductor = "L2"
at_m = 5.0
"""


def write(tmp_path: Path, text: str, name: str = "m.toml") -> Path:
    """The mission ``text`` as missions/``name`` beside conductors/spans.toml."""
    (tmp_path / "conductors").mkdir(exist_ok=True)
    (tmp_path / "conductors" / "spans.toml").write_text(CONDUCTORS)
    (tmp_path / "missions").mkdir(exist_ok=True)
    f = tmp_path / "missions" / name
    f.write_text(text)
    return f


def fails(tmp_path: Path, text: str, match: str, *, stop_m: float = 1.5) -> ConfigError:
    f = write(tmp_path, text)
    with pytest.raises(ConfigError, match=re.escape(f"{f}: {match}")) as info:
        load_mission(f, tower_stop_m=stop_m)
    return info.value


# ---------------------------------------------------------------- a good mission


def test_the_legs_and_where_each_starts(tmp_path: Path) -> None:
    m = load_mission(write(tmp_path, GOOD))
    assert m.name == "cycle"
    assert m.speed_m_s == 0.3
    assert m.start_ned_m == (0.0, 0.0, 0.0)  # the documented default: the local origin
    assert m.conductors_file == "../conductors/spans.toml"
    assert m.obstacles.names() == ("L1", "L2")
    assert [t.name for t in m.obstacles.towers] == ["T0", "T1", "T2"]
    assert m.legs == (
        LandOnLine("leg[1]", "L1", 10.0),
        Walk("leg[2]", "L1", 10.0, 30.0, 0.5),  # from where the landing put the robot
        LiftOff("leg[3]", "L1", 30.0),  # where the walk ended
        LandOnLine("leg[4]", "L2", 5.0),
    )
    assert [leg.label for leg in m.legs] == [
        "land_on_line L1 at 10 m",
        "walk L1 to 30 m",
        "lift_off L1 at 30 m",
        "land_on_line L2 at 5 m",
    ]


def test_name_and_start(tmp_path: Path) -> None:
    text = GOOD.replace('name = "cycle"\n', "start_ned_m = [3.0, 20.0, -0.5]\n")
    m = load_mission(write(tmp_path, text, "from-the-field.toml"))
    assert m.name == "from-the-field"
    assert m.start_ned_m == (3.0, 20.0, -0.5)


def test_a_fly_leg_reads_its_path_relative_to_the_mission(tmp_path: Path) -> None:
    (tmp_path / "paths").mkdir()
    (tmp_path / "paths" / "hop.toml").write_text(
        "speed_m_s = 0.4\n[[waypoint]]\nnorth_m = 30.0\neast_m = 0.0\ndown_m = -12.0\n"
        "[[waypoint]]\nnorth_m = 30.0\neast_m = 5.0\ndown_m = -12.0\n"
    )
    text = GOOD.split('[[leg]]\nkind = "land_on_line"\nconductor = "L2"')[0]
    text += '[[leg]]\nkind = "fly"\npath = "../paths/hop.toml"\n'
    m = load_mission(write(tmp_path, text))
    fly = m.legs[-1]
    assert isinstance(fly, Fly)
    assert fly.file == "../paths/hop.toml"
    assert fly.path.waypoints_ned_m == ((30.0, 0.0, -12.0), (30.0, 5.0, -12.0))
    assert fly.path.speed_m_s == 0.4
    assert fly.speed_m_s is None


def test_the_shipped_mission_loads() -> None:
    m = load_mission(config_dir() / "missions" / "two-spans.toml")
    assert m.name == "two-spans"
    assert [type(leg).__name__ for leg in m.legs] == [
        "LandOnLine",
        "Walk",
        "LiftOff",
        "LandOnLine",
        "Walk",
        "LiftOff",
    ]
    assert {t.name for t in m.obstacles.towers} == {"T0", "T1", "T2"}


# ---------------------------------------------------------------- the schema


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (('kind = "walk"', 'kind = "hop"'), "leg[2].kind: must be one of land_on_line, walk"),
        (('kind = "lift_off"\n', ""), "leg[3].kind: missing: one of land_on_line"),
        (("at_m = 10.0", "at_m = -1.0"), "leg[1].at_m: must be >= 0.0, got -1.0"),
        (("at_m = 10.0", 'at_m = "10"'), "leg[1].at_m: must be a number"),
        (("to_m = 30.0", "to_m = nan"), "leg[2].to_m: must be finite"),
        (
            ("speed_m_s = 0.5", "speed_m_s = 0.0"),
            "leg[2].speed_m_s: 0.0 is out of range (0.0, 10.0]",
        ),
        (('name = "cycle"', 'name = "cycle"\ncolour = 1'), "colour: unknown key (allowed:"),
        (("at_m = 10.0", "at_m = 10.0\nheight_m = 2"), "leg[1].height_m: unknown key"),
        (('name = "cycle"', 'name = "cycle"\nframe = "enu"'), "frame: must be one of local_ned"),
        (('name = "cycle"', 'name = "cycle"\nstart_ned_m = [1, 2]'), "start_ned_m: must be a list"),
        (
            ('conductors = "../conductors/spans.toml"\n', ""),
            "conductors: missing: name the conductor file",
        ),
        (("spans.toml", "none.toml"), "conductors: no such file: "),
        (("to_m = 30.0", "to_m = 30.0\nat_m = 2.0"), "leg[2].at_m: not a key of a walk leg"),
        (("at_m = 10.0\n", ""), "leg[1].at_m: missing: a land_on_line leg needs conductor and"),
        (('kind = "lift_off"', 'kind = "lift_off"\nto_m = 1.0'), "leg[3].to_m: not a key of a"),
    ],
)
def test_schema_mistakes(tmp_path: Path, change: tuple[str, str], match: str) -> None:
    old, new = change
    assert old in GOOD
    fails(tmp_path, GOOD.replace(old, new, 1), match)


def test_no_legs(tmp_path: Path) -> None:
    err = fails(
        tmp_path, 'conductors = "../conductors/spans.toml"\n', "leg: missing: give at least 1"
    )
    assert "\n" not in str(err)  # one line for the user


def test_a_bad_conductor_file_is_named_as_itself(tmp_path: Path) -> None:
    f = write(tmp_path, GOOD)
    (tmp_path / "conductors" / "spans.toml").write_text(CONDUCTORS.replace("L2", "L1"))
    with pytest.raises(ConfigError, match=r"spans\.toml: conductor\[2\]\.name: 'L1' is already"):
        load_mission(f)


def test_a_missing_or_bad_path_file(tmp_path: Path) -> None:
    text = GOOD.split("[[leg]]")[0] + '[[leg]]\nkind = "fly"\npath = "hop.toml"\n'
    fails(tmp_path, text, "leg[1].path: no such file: ")
    (tmp_path / "missions" / "hop.toml").write_text("[[waypoint]]\nnorth_m = 1.0\n")
    with pytest.raises(PathFileError, match=r"hop\.toml: waypoint\[1\]\.east_m: missing"):
        load_mission(tmp_path / "missions" / "m.toml")


# ---------------------------------------------------------------- rules between legs


def test_an_unknown_conductor_is_named_with_those_there_are(tmp_path: Path) -> None:
    err = fails(
        tmp_path,
        GOOD.replace('conductor = "L2"', 'conductor = "A9"'),
        'leg[4].conductor: no conductor "A9" in ../conductors/spans.toml (has L1, L2)',
    )
    assert "\n" not in str(err)  # one line for the user


def test_walk_before_any_landing(tmp_path: Path) -> None:
    text = GOOD.split("[[leg]]")[0] + '[[leg]]\nkind = "walk"\nto_m = 3.0\n'
    err = fails(tmp_path, text, "leg[1]: walk must follow a landing (land_on_line) or a walk")
    assert "on the ground (at the start)" in str(err)


def test_walk_after_lift_off(tmp_path: Path) -> None:
    text = GOOD.replace(
        '[[leg]]\nkind = "land_on_line"\nconductor = "L2"\nat_m = 5.0\n',
        '[[leg]]\nkind = "walk"\nto_m = 3.0\n',
    )
    err = fails(tmp_path, text, "leg[4]: walk must follow a landing")
    assert "in the air (after leg[3])" in str(err)


def test_lift_off_from_the_ground(tmp_path: Path) -> None:
    text = GOOD.split("[[leg]]")[0] + '[[leg]]\nkind = "lift_off"\n'
    err = fails(tmp_path, text, "leg[1]: lift_off must follow a landing")
    assert "\n" not in str(err)  # one line for the user


def test_landing_or_flying_from_a_line(tmp_path: Path) -> None:
    text = GOOD.replace('[[leg]]\nkind = "lift_off"\n', "")
    err = fails(tmp_path, text, "leg[3]: land_on_line must start from the ground or the air")
    assert "on conductor L1 at 30 m (after leg[2]): lift off first" in str(err)
    (tmp_path / "hop.toml").write_text(
        "[[waypoint]]\nnorth_m = 0.0\neast_m = 0.0\ndown_m = -12.0\n"
        "[[waypoint]]\nnorth_m = 1.0\neast_m = 0.0\ndown_m = -12.0\n"
    )
    text = GOOD.split('[[leg]]\nkind = "walk"')[0] + '[[leg]]\nkind = "fly"\npath = "../hop.toml"\n'
    fails(tmp_path, text, "leg[2]: fly must start from the ground or the air")


def test_distances_beyond_the_conductor(tmp_path: Path) -> None:
    err = fails(
        tmp_path,
        GOOD.replace("at_m = 10.0", "at_m = 40.5"),
        "leg[1].at_m: 40.5 is beyond the end of conductor L1 (40.00 m long)",
    )
    assert "\n" not in str(err)  # one line for the user
    err = fails(
        tmp_path,
        GOOD.replace("to_m = 30.0", "to_m = 41.0"),
        "leg[2].to_m: 41 is beyond the end of conductor L1 (40.00 m long)",
    )
    assert "\n" not in str(err)  # one line for the user


def test_a_walk_to_where_the_robot_is(tmp_path: Path) -> None:
    err = fails(
        tmp_path,
        GOOD.replace("to_m = 30.0", "to_m = 10.0"),
        "leg[2].to_m: 10 is where the robot already is",
    )
    assert "\n" not in str(err)  # one line for the user


def test_a_walk_stops_the_stop_distance_before_a_tower(tmp_path: Path) -> None:
    # T1's box spans north 39..41 and touches L1 at its top: the point of L1 at n m is
    # 39 - n m from it, so with a 1.5 m stop a walk ends at 37.5 m at most.
    ok = load_mission(write(tmp_path, GOOD.replace("to_m = 30.0", "to_m = 37.5")))
    assert isinstance(ok.legs[1], Walk)
    assert ok.legs[1].to_m == 37.5
    fails(
        tmp_path,
        GOOD.replace("to_m = 30.0", "to_m = 38.0"),
        "leg[2].to_m: 38 is past the stop before tower T1: a walk stops 1.5 m "
        "(safety.min_clearance_m) from a tower, here at 37.50 m at most",
    )
    # The stop distance is the caller's: 3 m leaves 36 m.
    fails(
        tmp_path,
        GOOD.replace("to_m = 30.0", "to_m = 37.0"),
        "leg[2].to_m: 37 is past the stop before tower T1: a walk stops 3 m "
        "(safety.min_clearance_m) from a tower, here at 36.00 m at most",
        stop_m=3.0,
    )
    # Towards T0 (box north -1..1): the point at n m is n - 1 m from it.
    fails(
        tmp_path,
        GOOD.replace("to_m = 30.0", "to_m = 2.0"),
        "leg[2].to_m: 2 is past the stop before tower T0: a walk stops 1.5 m "
        "(safety.min_clearance_m) from a tower, here at 2.50 m at most",
    )


def test_a_walk_may_leave_a_tower_it_landed_next_to(tmp_path: Path) -> None:
    # Landed 0.5 m from T1 (refused by the planner, not here): walking away is no walk past it.
    text = GOOD.replace("at_m = 10.0", "at_m = 38.5").replace("to_m = 30.0", "to_m = 20.0")
    m = load_mission(write(tmp_path, text))
    assert m.legs[1] == Walk("leg[2]", "L1", 38.5, 20.0, 0.5)
