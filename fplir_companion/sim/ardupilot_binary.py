"""Where the ArduCopter SITL binary and its default parameter files are: the environment.

``ARDUCOPTER_BIN`` names the binary; ``ARDUPILOT_DEFAULTS`` a comma-separated list of ``.parm``
files, or, when unset, ``params/copter.parm`` and ``params/copter-hexa.parm`` beside the
binary's folder. Every problem is one :class:`~fplir_companion.errors.ConfigError` naming the
variable and the path.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Mapping, Sequence

from fplir_companion.errors import ConfigError

ARDUCOPTER_BIN_ENV = "ARDUCOPTER_BIN"
ARDUPILOT_DEFAULTS_ENV = "ARDUPILOT_DEFAULTS"
#: Defaults looked for in ``<binary>/../../params/`` when ARDUPILOT_DEFAULTS is unset.
DEFAULT_PARM_NAMES = ("copter.parm", "copter-hexa.parm")


def check_binary(binary: pathlib.Path) -> pathlib.Path:
    """``binary`` made absolute, or ConfigError naming ARDUCOPTER_BIN when it cannot run."""
    path = pathlib.Path(binary).expanduser()
    if not path.is_file():
        raise ConfigError(ARDUCOPTER_BIN_ENV, "", f"{path} does not exist or is not a file")
    if not os.access(path, os.X_OK):
        raise ConfigError(ARDUCOPTER_BIN_ENV, "", f"{path} is not executable")
    return path.resolve()


def check_defaults(defaults: Sequence[pathlib.Path], source: str) -> list[pathlib.Path]:
    """Each defaults file made absolute, or ConfigError naming ``source`` and the file."""
    out = []
    for d in defaults:
        path = pathlib.Path(d).expanduser()
        if not path.is_file():
            raise ConfigError(source, "", f"defaults file {path} does not exist")
        out.append(path.resolve())
    return out


def arducopter_from_env(
    env: Mapping[str, str] | None = None,
) -> tuple[pathlib.Path, list[pathlib.Path]] | None:
    """The ArduCopter SITL binary and its ``--defaults`` files named by the environment.

    Parameters
    ----------
    env:
        The environment to read (``os.environ`` when None).

    Returns
    -------
    tuple or None
        ``(binary, defaults)`` with absolute paths, or None when ``ARDUCOPTER_BIN`` is unset or
        empty. ``ARDUPILOT_DEFAULTS`` is a comma-separated list of ``.parm`` files; when it is
        unset, ``params/copter.parm`` and ``params/copter-hexa.parm`` beside the binary's folder
        (``bin/../params/``) are used.

    Raises
    ------
    ConfigError
        One line naming the variable and the path: the binary is missing or not executable, or
        a defaults file is missing.
    """
    env = os.environ if env is None else env
    raw_bin = env.get(ARDUCOPTER_BIN_ENV, "").strip()
    if not raw_bin:
        return None
    binary = check_binary(pathlib.Path(raw_bin))
    raw_defaults = env.get(ARDUPILOT_DEFAULTS_ENV, "").strip()
    if raw_defaults:
        items = [pathlib.Path(s.strip()) for s in raw_defaults.split(",") if s.strip()]
        return binary, check_defaults(items, ARDUPILOT_DEFAULTS_ENV)
    params = binary.parent.parent / "params"
    found = []
    for name in DEFAULT_PARM_NAMES:
        path = params / name
        if not path.is_file():
            raise ConfigError(
                ARDUPILOT_DEFAULTS_ENV,
                "",
                f"unset, and the default {path} (beside {ARDUCOPTER_BIN_ENV}) does not exist",
            )
        found.append(path)
    return binary, found
