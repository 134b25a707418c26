"""The four methods on the kinematic model: the claims the README makes, asserted."""

from __future__ import annotations

import glob

import pytest

from fplir_companion.files.pathfile import config_dir, default_path_file, load_path
from fplir_companion.guidance.params import METHODS, method_params
from fplir_companion.sim.experiments import simulate_kinematic


def _worst_corner(run) -> float:  # type: ignore[no-untyped-def]
    return max(c.max_error_m for c in run.metrics.corners)


@pytest.mark.parametrize("speed", [0.2, 0.5])
def test_improved_beats_traditional_and_paper_on_paper_abc(speed: float) -> None:
    path = load_path(default_path_file())
    runs = {m: simulate_kinematic(path, method_params(m, speed)) for m in METHODS}
    assert all(r.metrics.completed for r in runs.values())
    imp = runs["improved"]
    for other in ("traditional", "paper"):
        assert imp.metrics.rms_error_m < runs[other].metrics.rms_error_m
        assert _worst_corner(imp) < _worst_corner(runs[other])
    # Tighter than ArduCopter AUTO's corner errors on a path like this one (kinematic model).
    assert _worst_corner(imp) < (0.041 if speed == 0.2 else 0.062)


def test_paper_abc_corners_come_when_the_paper_says() -> None:
    path = load_path(default_path_file())
    # The improved method switches at the arc entry, a few cm before each corner.
    run = simulate_kinematic(path, method_params("improved", 0.2))
    times = [run.switch_times_s[k] for k in (1, 2, 3)]
    for got, paper in zip(times, (33.7, 67.0, 100.0), strict=True):
        assert got == pytest.approx(paper, abs=3.0)
    angles = [c.angle_deg for c in run.metrics.corners]
    assert angles[0] < 90 and angles[1] < 90 and angles[2] > 90


@pytest.mark.slow
def test_improved_wins_on_most_of_our_paths() -> None:
    files = sorted(glob.glob(str(config_dir() / "paths" / "*.toml")))
    assert len(files) >= 5
    wins = 0
    total = 0
    for f in files:
        path = load_path(f)
        for speed in (0.2, 0.5):
            r = {
                m: simulate_kinematic(path, method_params(m, speed))
                for m in ("traditional", "paper", "improved")
            }
            total += 1
            best_other = min(r["traditional"].metrics.rms_error_m, r["paper"].metrics.rms_error_m)
            worst_other = min(_worst_corner(r["traditional"]), _worst_corner(r["paper"]))
            if (
                r["improved"].metrics.rms_error_m < best_other
                and _worst_corner(r["improved"]) < worst_other
            ):
                wins += 1
    assert wins >= 0.75 * total


@pytest.mark.slow
@pytest.mark.parametrize("speed", [0.2, 0.5])
@pytest.mark.parametrize("method", METHODS)
def test_converges_and_completes_from_20_m_off(method: str, speed: float) -> None:
    path = load_path(default_path_file())
    for start in ((0.0, 25.0, 0.0), (0.0, 5.0, -20.0), (20.0, 5.0, 0.0), (-14.0, 5.0, 14.0)):
        run = simulate_kinematic(path, method_params(method, speed), start_ned_m=start)
        assert run.metrics.completed, (method, speed, start)
        assert sorted(run.switch_times_s) == [1, 2, 3, 4]
        # Converged: on the last segment it stays within 0.3 m of the path.
        t3 = run.switch_times_s[3]
        later = [e for t, e in zip(run.times_s, run.errors_m, strict=True) if t > t3]
        assert max(later) < 0.3
