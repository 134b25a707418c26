"""The help texts: every command and option explained, in plain text, and ``--help`` of the
figure script doing nothing else."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fplir_companion.cli.main import build_parser, main
from sitl.cli import parse_args as sitl_parse_args

ROOT = Path(__file__).resolve().parents[2]


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]


def _help_of(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr()
    assert out.err == ""
    return out.out


def _sitl_help(capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        sitl_parse_args(["--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_there_are_subcommands_to_check() -> None:
    assert {"run", "demo", "compare", "check", "watch", "plot", "plan", "bench"} <= set(
        _subcommands()
    )


def test_top_level_help_names_and_explains_every_subcommand(
    capsys: pytest.CaptureFixture[str],
) -> None:
    text = _help_of(["--help"], capsys)
    assert "``" not in text
    description = build_parser().description or ""
    for name in _subcommands():
        # Named in the description, and listed with a line saying what it does.
        assert re.search(rf"\b{name}\b", description), name
        assert re.search(rf"^    {name} +\S", text, re.MULTILINE), name


@pytest.mark.parametrize("command", sorted(_subcommands()))
def test_subcommand_help_explains_every_option_in_plain_text(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _help_of([command, "--help"], capsys)
    assert "``" not in text
    actions = _options(_subcommands()[command])
    assert actions
    for action in actions:
        names = action.option_strings or [str(action.metavar or action.dest)]
        for name in names:
            assert name in text, (command, name)
        assert action.help and action.help != argparse.SUPPRESS, (command, names)
        assert action.help.strip() in " ".join(text.split()), (command, names)


def test_fplir_sitl_help_is_plain_text(capsys: pytest.CaptureFixture[str]) -> None:
    text = _sitl_help(capsys)
    assert text.startswith("usage: fplir-sitl")
    assert "``" not in text


def _tree(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")}


def test_figure_work_cycle_help_prints_usage_and_writes_nothing(tmp_path: Path) -> None:
    """``--help`` used to fly the 40 s work cycle and write ``--help.png`` where it was run."""
    docs_before = _tree(ROOT / "docs")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "figure_work_cycle.py"), "--help"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: figure_work_cycle.py")
    assert "OUT.png" in done.stdout
    assert "``" not in done.stdout
    assert list(tmp_path.iterdir()) == []
    assert _tree(ROOT / "docs") == docs_before
