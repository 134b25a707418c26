"""``command``'s user mistakes: one line naming the file and key, exit 2, nothing sent (the
checks come before any zenoh session is opened, so no socket is)."""

from __future__ import annotations

from pathlib import Path

import pytest

from fplir_companion.cli.main import main


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(["command", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_a_bad_path_file_is_one_line_naming_the_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[[waypoint]]\nnorth_m = 0.0\neast_m = 0.0\ndown_m = -2.0\n")
    rc, out, err = run(["path", str(bad), "--vehicle", "fplir1"], capsys)
    assert (rc, out) == (2, "")
    assert err == f"fplir-companion: {bad}: waypoint: needs at least 2 waypoints, got 1\n"


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["path", "--vehicle", "fplir1"],
            "FILE: path needs the path file to fly: command path FILE",
        ),
        (
            ["abort", "x.toml", "--vehicle", "fplir1"],
            "x.toml: only the path command takes a file, not abort",
        ),
        (["abort", "--vehicle", "a/b"], "--vehicle: 'a/b': use 1-64 letters, digits, '_' or '-'"),
        (
            ["abort", "--vehicle", "fplir1", "--operator", "*"],
            "--operator: '*': use 1-64 letters, digits, '_', '.', '@' or '-'",
        ),
        (
            ["path", "/nonexistent.toml", "--vehicle", "fplir1"],
            "/nonexistent.toml: cannot read: No such file or directory",
        ),
    ],
)
def test_a_mistake_is_one_line_and_exit_2(
    argv: list[str], line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, err = run(argv, capsys)
    assert (rc, out, err) == (2, "", f"fplir-companion: {line}\n")
