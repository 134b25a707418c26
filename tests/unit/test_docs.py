"""The documentation: the README a short quick start, every relative link of the README and
docs/ pointing at a file and heading that exist, and the user guide's synopsis naming every
option the commands accept."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from fplir_companion.cli.main import build_parser
from sitl.cli import parse_args as sitl_parse_args

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
USER_GUIDE = ROOT / "docs" / "user-guide.md"
DOCS = [README, *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 250


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]


def _sitl_help(capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        sitl_parse_args(["--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_the_readme_is_a_short_quick_start_with_the_two_commands() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= README_MAX_LINES
    assert "\nmake demo " in text
    assert "\nmake test " in text


def _without_code(text: str) -> str:
    return re.sub(r"^```.*?^```", "", text, flags=re.MULTILINE | re.DOTALL)


def _anchors(md: Path) -> set[str]:
    """The heading anchors GitHub gives a Markdown file: lower case, punctuation dropped,
    spaces as hyphens, a repeated heading numbered from 1."""
    out: set[str] = set()
    seen: dict[str, int] = {}
    for heading in re.findall(r"^#{1,6} +(.+?) *$", _without_code(md.read_text("utf-8")), re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_the_anchor_rule_is_githubs() -> None:
    md = ROOT / "docs" / "benchmarks.md"
    assert "arducopter-sitl-improved-against-arducopters-own-auto-compare---model-ardupilot" in (
        _anchors(md)
    )


@pytest.mark.parametrize("md", DOCS, ids=[str(p.relative_to(ROOT)) for p in DOCS])
def test_every_relative_link_points_at_a_file_and_heading_that_exist(md: Path) -> None:
    for target in re.findall(r"\]\(([^)\s]+)\)", _without_code(md.read_text("utf-8"))):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (md.parent / path).resolve() if path else md
        assert dest.exists(), (md.name, target)
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), (md.name, target)


def _synopsis(program: str, command: str | None) -> str:
    """The user guide's synopsis lines of ``program command``, continuation lines included."""
    text = USER_GUIDE.read_text(encoding="utf-8")
    block = text.split("## Command line", 1)[1].split("```", 2)[1]
    head = f"{program} {command} " if command else f"{program} "
    out: list[str] = []
    taking = False
    for line in block.splitlines():
        if line.startswith(("fplir-companion", "fplir-sitl")):
            taking = line.startswith(head)
        if taking:
            out.append(line)
    assert out, (program, command)
    return "\n".join(out)


@pytest.mark.parametrize("command", sorted(_subcommands()))
def test_the_user_guide_synopsis_lists_every_option(command: str) -> None:
    synopsis = _synopsis("fplir-companion", command)
    for action in _options(_subcommands()[command]):
        if action.option_strings:
            long = max(action.option_strings, key=len)
            assert re.search(rf"{re.escape(long)}\b(?!-)", synopsis), (command, long)
        else:
            assert str(action.metavar or action.dest) in synopsis, (command, action.dest)


def test_the_user_guide_synopsis_lists_every_fplir_sitl_option(
    capsys: pytest.CaptureFixture[str],
) -> None:
    usage = _sitl_help(capsys).split("\n\n", 1)[0]
    options = set(re.findall(r"--[a-z][a-z-]*", usage))
    assert "--ardupilot-defaults" in options
    synopsis = _synopsis("fplir-sitl", None)
    for option in sorted(options):
        assert re.search(rf"{re.escape(option)}\b(?!-)", synopsis), option
