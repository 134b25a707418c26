"""Vehicle profile files (``files.profilefile``): the shipped ones hold the built-in values bit
for bit, a config names a profile by name or file, and a bad profile file is one line naming
the file and the key."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import load_config
from fplir_companion.files.profilefile import format_profile, load_profile
from fplir_companion.guidance.params import VEHICLE_PROFILES
from fplir_companion.service.planning import service_params

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", sorted(VEHICLE_PROFILES))
def test_the_shipped_profile_files_hold_the_built_in_values_bit_for_bit(name: str) -> None:
    got = load_profile(ROOT / "config" / "profiles" / f"{name}.toml")
    want = VEHICLE_PROFILES[name]
    assert set(got) == set(want)
    for k, v in want.items():
        assert type(got[k]) is type(v), k
        assert got[k] == v, k  # == on floats: the same double, not a near one


#: The shipped profiles made by ``tune``, with the airframe each was tuned on.
TUNED = {"fplir-ardupilot": "fplir", "hexa": "hexa"}


@pytest.mark.parametrize(("name", "physics"), sorted(TUNED.items()))
def test_the_tuned_profiles_load_and_a_config_flies_them(
    tmp_path: Path, name: str, physics: str
) -> None:
    from fplir_companion.files.tomlfile import read_toml

    file = ROOT / "config" / "profiles" / f"{name}.toml"
    values = load_profile(file)
    record = read_toml(file)["tuned"]
    assert record["model"] == "ardupilot" and record["physics"] == physics
    assert record["objective_tuned"] < record["objective_default"]
    p = service_params(load_config(_config(tmp_path, str(file))), "improved", 0.5)
    for k, v in values.items():
        assert getattr(p, k) == v, k


def test_a_profile_written_reads_back_bit_for_bit(tmp_path: Path) -> None:
    values = {"settling_time_s": 1.0 / 3.0, "corner_speed": True, "lead_time_s": 0.1 + 0.2}
    f = tmp_path / "p.toml"
    f.write_text(format_profile(values, {"model": "kinematic", "speeds_m_s": [0.2, 0.5]}))
    assert load_profile(f) == values


def _config(tmp_path: Path, profile: str) -> Path:
    f = tmp_path / "companion.toml"
    f.write_text(f"[guidance]\nprofile = '{profile}'\n")
    return f


def test_a_config_names_a_profile_by_file_or_by_name(tmp_path: Path) -> None:
    values = {"corner_speed": True, "fillet_min_arc_s": 0.75, "settling_time_s": 2.25}
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "mine.toml").write_text(format_profile(values))
    (tmp_path / "other.toml").write_text(format_profile({**values, "fillet_min_arc_s": 0.6}))
    by_name = service_params(load_config(_config(tmp_path, "mine")), None, None)
    assert (by_name.fillet_min_arc_s, by_name.settling_time_s) == (0.75, 2.25)
    assert by_name.corner_speed is True
    by_file = service_params(load_config(_config(tmp_path, "other.toml")), None, None)
    assert by_file.fillet_min_arc_s == 0.6
    # Other methods fly as they are.
    paper = service_params(load_config(_config(tmp_path, "mine")), "paper", None)
    assert paper.fillet_min_arc_s == 0.5


def test_the_built_in_names_need_no_file(tmp_path: Path) -> None:
    cfg = load_config(_config(tmp_path, "ardupilot"))
    assert dict(cfg.guidance.profile_values) == VEHICLE_PROFILES["ardupilot"]
    assert (
        service_params(cfg, None, None).lead_time_s == VEHICLE_PROFILES["ardupilot"]["lead_time_s"]
    )


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[profile]\nfillet_min_arc = 1.0\n", "profile.fillet_min_arc"),
        ("[profile]\nmethod = 'paper'\n", "profile.method"),
        ("[profile]\nfillet_min_arc_s = 'long'\n", "profile.fillet_min_arc_s"),
        ("[profile]\nfillet_min_arc_s = -1.0\n", "profile.fillet_min_arc_s"),
        ("[profile]\nlead_time_s = nan\n", "profile.lead_time_s"),
        ("[profile]\n[tuned]\ncolour = 'red'\n", "tuned.colour"),
        ("[guidance]\nlead_time_s = 0.1\n", "guidance"),
        ("lead_time_s = 0.1\n", "lead_time_s"),
    ],
)
def test_a_bad_profile_file_names_the_file_and_the_key(tmp_path: Path, text: str, key: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(_config(tmp_path, "bad.toml"))
    assert info.value.source == str(bad)
    assert info.value.key == key
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("profile", "says"),
    [("nothere", "no such profile file"), ("../x y", "use a profile name")],
)
def test_a_missing_or_malformed_profile_name_names_the_config(
    tmp_path: Path, profile: str, says: str
) -> None:
    f = _config(tmp_path, profile)
    with pytest.raises(ConfigError, match=re.escape(says)) as info:
        load_config(f)
    assert info.value.source == str(f)
    assert info.value.key == "guidance.profile"


def test_a_profile_may_choose_trajectory_setpoints_for_improved_only(tmp_path: Path) -> None:
    (tmp_path / "traj.toml").write_text(
        format_profile({"setpoints": "trajectory", "trajectory_lead_max_m": 0.2})
    )
    cfg = load_config(_config(tmp_path, "traj.toml"))
    improved = service_params(cfg, None, None)
    assert (improved.setpoints, improved.trajectory_lead_max_m) == ("trajectory", 0.2)
    # The paper's methods have no corner arcs: they fly velocity setpoints.
    assert service_params(cfg, "paper", None).setpoints == "velocity"


def test_a_bad_setpoint_mode_in_a_profile_names_the_file_and_the_key(tmp_path: Path) -> None:
    (tmp_path / "bad.toml").write_text("[profile]\nsetpoints = 'position'\n")
    with pytest.raises(ConfigError, match="velocity, trajectory") as info:
        load_profile(tmp_path / "bad.toml")
    assert info.value.key == "profile.setpoints"


def test_a_bad_profile_file_is_one_line_and_exit_2(tmp_path: Path) -> None:
    (tmp_path / "bad.toml").write_text("[profile]\nfillet_min_arc = 1.0\n")
    done = subprocess.run(
        [sys.executable, "-m", "fplir_companion", "check", "--path",
         str(ROOT / "config" / "paths" / "paper-abc.toml"), "--config",
         str(_config(tmp_path, "bad.toml"))],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1
    assert "bad.toml: profile.fillet_min_arc: unknown key" in done.stderr
