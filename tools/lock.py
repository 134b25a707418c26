"""The lock files: what a fresh machine installs, checked against ``pyproject.toml``.

Two locks, both made by ``make lock`` (pip-compile, every version pinned with its hashes):

- ``requirements.lock``: what the service needs on the robot (``[project] dependencies`` and
  the build back-end), installed by docs/deploy.md;
- ``requirements-dev.lock``: that, plus the ``test`` and ``plot`` extras, installed by
  ``make demo``, ``make test`` and ``make check``; constrained by the first, so a package has
  one version in both.

Each lock's first line is ``# inputs-sha256: <digest>`` over what it was made from (the Python
requirement, the dependencies, the extras and the build requirements of ``pyproject.toml``),
so an edit of ``pyproject.toml`` that the locks do not follow is found before anything is
installed::

    python3 tools/lock.py check    # one line and exit 1 when a lock is out of date
    python3 tools/lock.py stamp    # after pip-compile: write the digest into both locks

Only the standard library: it runs before the virtual environment exists.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tomllib
from pathlib import Path

TOP = Path(__file__).resolve().parent.parent
PYPROJECT = TOP / "pyproject.toml"
LOCKS = (TOP / "requirements.lock", TOP / "requirements-dev.lock")
PREFIX = "# inputs-sha256: "


def inputs_digest(pyproject: Path = PYPROJECT) -> str:
    """SHA-256 of the parts of ``pyproject`` that decide what a lock holds."""
    data = tomllib.loads(pyproject.read_text(encoding="utf-8"))
    project = data.get("project", {})
    inputs = {
        "requires-python": project.get("requires-python"),
        "dependencies": sorted(project.get("dependencies", [])),
        "optional-dependencies": {
            k: sorted(v) for k, v in sorted(project.get("optional-dependencies", {}).items())
        },
        "build-system": sorted(data.get("build-system", {}).get("requires", [])),
    }
    text = json.dumps(inputs, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def stamped_digest(lock: Path) -> str | None:
    """The digest a lock was stamped with, or None (missing, or never stamped)."""
    try:
        first = lock.read_text(encoding="utf-8").splitlines()[0]
    except (OSError, IndexError):
        return None
    return first[len(PREFIX) :].strip() if first.startswith(PREFIX) else None


def check(pyproject: Path = PYPROJECT, locks: tuple[Path, ...] = LOCKS) -> int:
    """0 when both locks follow ``pyproject``; else one line on stderr and 1."""
    want = inputs_digest(pyproject)
    for lock in locks:
        got = stamped_digest(lock)
        if got != want:
            why = "missing" if not lock.exists() else "made from another pyproject.toml"
            print(
                f"{lock.name}: {why} (its dependencies disagree with pyproject.toml): "
                "run `make lock` and commit both files",
                file=sys.stderr,
            )
            return 1
    return 0


def stamp(pyproject: Path = PYPROJECT, locks: tuple[Path, ...] = LOCKS) -> int:
    """Write the digest of ``pyproject`` as the first line of both locks (after pip-compile)."""
    line = PREFIX + inputs_digest(pyproject) + "\n"
    for lock in locks:
        lines = lock.read_text(encoding="utf-8").splitlines(keepends=True)
        if lines and lines[0].startswith(PREFIX):
            lines = lines[1:]
        lock.write_text(line + "".join(lines), encoding="utf-8")
    return 0


def main(argv: list[str]) -> int:
    if argv == ["check"]:
        return check()
    if argv == ["stamp"]:
        return stamp()
    print("usage: python3 tools/lock.py check|stamp", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
