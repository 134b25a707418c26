"""Figures of runs like the paper's Figs. 9-14: 3-D view, xoy and xoz projections, error vs time,
and a zoom per corner. Plots show north/east and altitude = -down, labelled."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fplir_companion.errors import ConfigError
from fplir_companion.sim.experiments import Run


def label_overview(
    ax3: Any, axy: Any, axz: Any, axe: Any, error_label: str, error_title: str
) -> None:
    """Axes, titles, grids and legends of the four-panel overview (3-D, xoy, xoz, error)."""
    ax3.set_xlabel("east (m)")
    ax3.set_ylabel("north (m)")
    ax3.set_zlabel("altitude (m)")
    axy.set_xlabel("east (m)")
    axy.set_ylabel("north (m)")
    axy.set_title("xoy projection")
    axy.axis("equal")
    axz.set_xlabel("north (m)")
    axz.set_ylabel("altitude (m)")
    axz.set_title("xoz projection")
    axe.set_xlabel("time (s)")
    axe.set_ylabel(error_label)
    axe.set_title(error_title)
    for a in (axy, axz, axe):
        a.grid(True)
        a.legend(fontsize="small")


def pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend.

    Raises
    ------
    ConfigError
        Naming ``--out`` when matplotlib is not installed: plotting is the optional ``plot``
        extra, which the service on the robot does without.
    """
    try:
        import matplotlib
    except ModuleNotFoundError:
        raise ConfigError(
            "--out", "", "figures need matplotlib: pip install 'fplir-companion[plot]'"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_runs(runs: Sequence[Run], out_dir: Path) -> list[Path]:
    """Write the comparison figures of ``runs`` (same path) as PNG files into ``out_dir``."""
    plt = pyplot()

    out_dir.mkdir(parents=True, exist_ok=True)
    path = runs[0].path
    wn = [w[0] for w in path.waypoints_ned_m]
    we = [w[1] for w in path.waypoints_ned_m]
    wu = [-w[2] for w in path.waypoints_ned_m]
    files: list[Path] = []
    stem = f"{path.name}-{runs[0].params.speed_m_s:g}ms"

    fig = plt.figure(figsize=(12, 9))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    axy = fig.add_subplot(2, 2, 2)
    axz = fig.add_subplot(2, 2, 3)
    axe = fig.add_subplot(2, 2, 4)
    ax3.plot(we, wn, wu, "k--", label="reference")
    axy.plot(we, wn, "k--", label="reference")
    axz.plot(wn, wu, "k--", label="reference")
    for r in runs:
        n = [p[0] for p in r.pos_ned_m]
        e = [p[1] for p in r.pos_ned_m]
        u = [-p[2] for p in r.pos_ned_m]
        ax3.plot(e, n, u, label=r.params.method)
        axy.plot(e, n, label=r.params.method)
        axz.plot(n, u, label=r.params.method)
        axe.plot(r.times_s, r.errors_m, label=r.params.method)
    label_overview(ax3, axy, axz, axe, "following error (m)", "following error")
    fig.suptitle(f"{path.name} at {runs[0].params.speed_m_s:g} m/s")
    fig.tight_layout()
    f = out_dir / f"{stem}-overview.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f)

    for k in range(1, len(path.waypoints_ned_m) - 1):
        cn, ce, cd = path.waypoints_ned_m[k]
        fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(15, 4.5))
        a1.plot(we, wn, "k--")
        a2.plot(wn, wu, "k--")
        for r in runs:
            a1.plot([p[1] for p in r.pos_ned_m], [p[0] for p in r.pos_ned_m], label=r.params.method)
            a2.plot(
                [p[0] for p in r.pos_ned_m], [-p[2] for p in r.pos_ned_m], label=r.params.method
            )
            t0 = r.switch_times_s.get(k)
            if t0 is not None:
                sel = [j for j, t in enumerate(r.times_s) if t0 - 5.0 <= t <= t0 + 15.0]
                a3.plot(
                    [r.times_s[j] for j in sel], [r.errors_m[j] for j in sel], label=r.params.method
                )
        zoom = 1.0
        a1.set_xlim(ce - zoom, ce + zoom)
        a1.set_ylim(cn - zoom, cn + zoom)
        a1.set_aspect("equal")
        a2.set_xlim(cn - zoom, cn + zoom)
        a2.set_ylim(-cd - zoom, -cd + zoom)
        a1.set_xlabel("east (m)")
        a1.set_ylabel("north (m)")
        a2.set_xlabel("north (m)")
        a2.set_ylabel("altitude (m)")
        a3.set_xlabel("time (s)")
        a3.set_ylabel("following error (m)")
        for a in (a1, a2, a3):
            a.grid(True)
        a3.legend(fontsize="small")
        fig.suptitle(f"corner {k} of {path.name}")
        fig.tight_layout()
        f = out_dir / f"{stem}-corner{k}.png"
        fig.savefig(f, dpi=110)
        plt.close(fig)
        files.append(f)
    return files
