"""``check`` tells the operator what they will fly: length, time, tightest corner, clearance,
warnings, after the verdict line (whose format tests/unit/test_cli.py and test_conductors.py fix).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.files.checks import HAIRPIN_ANGLE_RAD, check_report
from fplir_companion.files.pathfile import config_dir
from fplir_companion.guidance.params import method_params
from fplir_companion.guidance.switching import sig

#: A 150 m leg north, then back at 10° to it for 10 m: 160 m at 0.1 m/s (over 26 min).
HAIRPIN_DEG = 10.0
LONG_HAIRPIN = f"""name = "long-hairpin"
frame = "local_ned"
speed_m_s = 0.1
[[waypoint]]
north_m = 0.0
east_m = 0.0
down_m = -2.0
[[waypoint]]
north_m = 150.0
east_m = 0.0
down_m = -2.0
[[waypoint]]
north_m = {150.0 - 10.0 * math.cos(math.radians(HAIRPIN_DEG))!r}
east_m = {10.0 * math.sin(math.radians(HAIRPIN_DEG))!r}
down_m = -2.0
"""


def _report(tmp_path: Path, capsys: pytest.CaptureFixture[str], *argv: str) -> list[str]:
    f = tmp_path / "long-hairpin.toml"
    f.write_text(LONG_HAIRPIN, encoding="utf-8")
    assert main(["check", "--path", str(f), *argv]) == 0
    return capsys.readouterr().out.splitlines()


def test_the_verdict_line_comes_first_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = _report(tmp_path, capsys)
    assert lines[0] == (
        f"{tmp_path / 'long-hairpin.toml'}: ok: long-hairpin, 3 waypoints, 160.00 m, "
        "corner angles [10.0] deg"
    )


def test_length_time_and_tightest_corner(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = _report(tmp_path, capsys)
    assert lines[1] == "length: 160.00 m in 2 legs, longest 150.00 m (leg 1, waypoints 1 to 2)"

    # The built-in config: improved with the builtin profile (k = 0.3, a = 0.25 m/s², arcs of
    # at least 1 s, r >= 0.02 m, a_lat 2 m/s²) at 0.1 m/s. The hairpin: β = 170°,
    # V_c = 0.1·(0.3 + 0.7·10/180) = 0.033889 m/s; r = max(V_c²/2, 0.02, V_c/β) = 0.02 m;
    # T = r / tan(5°) = 0.22860 m. Track: 160 - 2T + rβ - 0.05 (end radius) = 159.55214 m,
    # 1595.52 s at cruise; the arc at V_c instead: + rβ (1/V_c - 1/0.1) = + 1.158 s; slowing
    # to V_c and back at 0.25 m/s²: 2·((0.1 - V_c)/0.25 - d/0.1), d = (0.1² - V_c²)/0.5,
    # = + 0.175 s; the final slow-down starts 0.0199 m from the end, inside the end radius.
    v_c = 0.1 * (0.3 + 0.7 * HAIRPIN_DEG / 180.0)
    beta = math.radians(180.0 - HAIRPIN_DEG)
    r = 0.02
    tangent = r / math.tan(math.radians(HAIRPIN_DEG / 2.0))
    track = 160.0 - 2.0 * tangent + r * beta - 0.05
    ramp_m = (0.1**2 - v_c**2) / (2.0 * 0.25)
    hand_s = (
        track / 0.1 + r * beta * (1.0 / v_c - 1.0 / 0.1) + 2.0 * ((0.1 - v_c) / 0.25 - ramp_m / 0.1)
    )
    assert hand_s == pytest.approx(1596.85, abs=0.01)
    m = re.fullmatch(
        r"expected flight time: ([\d.]+) s \(([\d.]+) min\) at 0\.10 m/s with improved, "
        r"first waypoint to last",
        lines[2],
    )
    assert m is not None, lines[2]
    assert float(m[1]) == pytest.approx(hand_s, abs=0.06)  # the walk's 0.01 s steps, rounding
    assert float(m[2]) == pytest.approx(hand_s / 60.0, abs=0.05)

    # Eq. 5 at 0.1 m/s: R = 0.5 + 0.2·sig(2·0.1 + 1·(π - 2θ)), θ = 10°: 0.681 m.
    eq5 = 0.5 + 0.2 * sig(2.0 * 0.1 + (math.pi - 2.0 * math.radians(HAIRPIN_DEG)))
    assert eq5 == pytest.approx(0.681, abs=5e-4)
    assert lines[3] == (
        "tightest corner: corner 1 (waypoint 2), 10.0°: acceptance radius 0.68 m "
        "(Eq. 5 at 0.10 m/s), fillet radius 0.020 m (switch 0.229 m before the waypoint) "
        f"flown at 0.03 m/s: {v_c**2 / r:.2f} m/s² on the arc"
    )


def test_warnings_for_a_long_leg_a_long_flight_and_a_hairpin(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = _report(tmp_path, capsys)
    warnings = [ln for ln in lines if ln.startswith("warning: ")]
    assert warnings == [
        "warning: leg 1 (waypoints 1 to 2) is 150.0 m long, over 100 m",
        "warning: the flight takes 26.6 min, over 20 min",
        "warning: corner 1 (waypoint 2) is a near hairpin: 10.0° between its legs, below 20°",
    ]


def test_the_hairpin_threshold_is_the_corner_angle_between_the_legs() -> None:
    # corner_angles_rad: π straight through, 0 a full reversal; the warning is θ < 20°.
    assert math.degrees(HAIRPIN_ANGLE_RAD) == pytest.approx(20.0)


def test_a_configured_method_without_fillets(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "companion.toml"
    cfg.write_text('[guidance]\nmethod = "traditional"\n', encoding="utf-8")
    lines = _report(tmp_path, capsys, "--config", str(cfg))
    assert lines[3] == (
        "tightest corner: corner 1 (waypoint 2), 10.0°: acceptance radius 0.50 m "
        "(Eq. 3 at 0.10 m/s), no fillet (traditional)"
    )
    # No profile, no fillet: the polyline to within R0 = 0.5 m of the end at cruise.
    assert lines[2].startswith("expected flight time: 1595.0 s (26.6 min) at 0.10 m/s")


def test_holds_are_in_the_time_and_the_corner(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "held.toml"
    f.write_text(
        LONG_HAIRPIN.replace(
            "north_m = 150.0\neast_m = 0.0\ndown_m = -2.0\n",
            "north_m = 150.0\neast_m = 0.0\ndown_m = -2.0\nhold_s = 30.0\n",
        ),
        encoding="utf-8",
    )
    assert main(["check", "--path", str(f)]) == 0
    lines = capsys.readouterr().out.splitlines()
    # Two pieces at cruise (no arc at the held hairpin): 149.95 + 9.95 m at 0.1 m/s, + 30 s.
    m = re.fullmatch(
        r"expected flight time: ([\d.]+) s \(([\d.]+) min\) at 0\.10 m/s with improved, "
        r"first waypoint to last, 30\.0 s of holds included",
        lines[2],
    )
    assert m is not None, lines[2]
    assert float(m[1]) == pytest.approx(1629.0, abs=0.06)
    assert float(m[2]) == pytest.approx(1629.0 / 60.0, abs=0.051)
    assert lines[3].endswith("no fillet: reached and held 30 s")


def test_a_benign_path_has_no_warnings(capsys: pytest.CaptureFixture[str]) -> None:
    f = config_dir() / "paths" / "paper-abc.toml"
    assert main(["check", "--path", str(f)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{f}: ok: paper-abc, 5 waypoints, 26.80 m")
    assert [ln.split(":")[0] for ln in lines[1:]] == [
        "length",
        "expected flight time",
        "tightest corner",
    ]


def test_the_clearance_is_reported(capsys: pytest.CaptureFixture[str]) -> None:
    path = config_dir() / "paths" / "line-approach.toml"
    wires = config_dir() / "conductors" / "line-approach.toml"
    argv = ["check", "--path", str(path), "--conductors", str(wires)]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith(
        "clearance 1.60 m to 'phase-B' at (1.00, 0.00, -4.50) NED m (minimum 1.50 m)"
    )
    assert "clearance: 1.60 m to 'phase-B' at (1.00, 0.00, -4.50) NED m, minimum 1.50 m" in lines


def test_too_close_still_reports_and_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    path = config_dir() / "paths" / "line-approach.toml"
    wires = config_dir() / "conductors" / "line-approach.toml"
    argv = ["check", "--path", str(path), "--conductors", str(wires), "--min-clearance", "1.75"]
    assert main(argv) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (
        f"{path}: too close: 1.60 m to 'phase-B' at (1.00, 0.00, -4.50) NED m, "
        "below the minimum clearance 1.75 m"
    )
    assert lines[1].startswith("length: 16.92 m in 6 legs")


def test_check_report_without_params_is_the_verdict_alone() -> None:
    path = config_dir() / "paths" / "paper-abc.toml"
    ok, text = check_report(str(path), None, 1.5)
    assert ok and "\n" not in text
    ok, text = check_report(str(path), None, 1.5, method_params("improved", 0.2))
    assert ok and text.count("\n") == 3
