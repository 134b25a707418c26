"""Vehicle profile files: ``improved``'s vehicle profile as TOML (``config/profiles/NAME.toml``).

A profile is the set of ``GuidanceParams`` values that ``guidance.params.for_vehicle`` puts on
``improved`` when the service flies a vehicle. ``[guidance] profile`` in the config names one:

- ``builtin`` or ``ardupilot``: the built-in profiles (``guidance.params.VEHICLE_PROFILES``),
  or ``profiles/NAME.toml`` beside the config file when that file exists (the two shipped in
  ``config/profiles/`` hold the built-in values, bit for bit);
- another name (letters, digits, ``_``, ``-``): ``profiles/NAME.toml`` beside the config file;
- a value ending in ``.toml``: that file, relative to the config file's folder.

::

    [profile]            # GuidanceParams fields (not method, not speed_m_s)
    setpoints = "trajectory"
    corner_speed = true
    fillet_min_arc_s = 1.4
    ...
    [tuned]              # optional: what ``fplir-companion tune`` made it on (not read back)
    model = "kinematic"
    ...

Every key is checked: an unknown one, a wrong type or a value out of range is one
``ConfigError`` naming the file and the key.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.files.schema import convert
from fplir_companion.files.tomlfile import read_toml
from fplir_companion.guidance.params import (
    VEHICLE_PROFILES,
    GuidanceParams,
    ProfileValue,
    method_params,
)

#: The keys of a profile's ``[profile]`` table: every ``GuidanceParams`` field a profile may
#: set (the method and the cruise speed are the config's and the path's, not a vehicle's).
PROFILE_KEYS: tuple[str, ...] = tuple(
    f.name for f in fields(GuidanceParams) if f.name not in ("method", "speed_m_s")
)
#: The keys of the optional ``[tuned]`` table (``tune``'s record of how the profile was made).
TUNED_KEYS: tuple[str, ...] = (
    "model",
    "physics",
    "paths",
    "speeds_m_s",
    "wind_ned_m_s",
    "gust_m_s",
    "base",
    "knobs",
    "trials",
    "seed",
    "objective",
    "objective_default",
    "objective_tuned",
)
#: Where a profile name is looked for, relative to the config file's folder.
PROFILES_DIR = "profiles"
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def profile_problem(value: str) -> str | None:
    """Why ``value`` cannot name a profile (None when it can): a name or a ``.toml`` file."""
    if value.endswith(".toml") or _NAME_RE.match(value):
        return None
    return f"{value!r}: use a profile name (letters, digits, '_', '-') or a FILE.toml"


def profile_file(value: str, base_dir: Path) -> Path | None:
    """The file ``[guidance] profile = value`` reads, or None for a built-in profile without
    one (see the module doc)."""
    if value.endswith(".toml"):
        return base_dir / value
    file = base_dir / PROFILES_DIR / f"{value}.toml"
    if value in VEHICLE_PROFILES and not file.is_file():
        return None
    return file


def resolve_profile(value: str, base_dir: Path, source: str) -> dict[str, ProfileValue]:
    """The values of the profile ``value`` names (module doc), read and checked.

    Raises
    ------
    ConfigError
        Naming ``source`` and ``guidance.profile`` when no such profile exists, else the
        profile file and its key.
    """
    file = profile_file(value, base_dir)
    if file is None:
        return dict(VEHICLE_PROFILES[value])
    if not file.is_file():
        raise ConfigError(source, "guidance.profile", f"{value!r}: no such profile file: {file}")
    return load_profile(file)


def load_profile(file: str | Path) -> dict[str, ProfileValue]:
    """A profile file's ``[profile]`` values, checked (module doc).

    Raises
    ------
    ConfigError
        Naming the file and the key: unreadable, bad TOML, an unknown table or key, a wrong
        type, a value out of range.
    """
    src = str(file)
    data = read_toml(file)
    for name in data:
        if name not in ("profile", "tuned"):
            raise ConfigError(src, name, "unknown key (use the tables profile and tuned)")
    tuned = data.get("tuned", {})
    if not isinstance(tuned, Mapping):
        raise ConfigError(src, "tuned", "must be a table")
    for k in tuned:
        if k not in TUNED_KEYS:
            raise ConfigError(src, f"tuned.{k}", f"unknown key (use {', '.join(TUNED_KEYS)})")
    table = data.get("profile")
    if not isinstance(table, Mapping):
        raise ConfigError(src, "profile", "missing: the table of the profile's values")
    for k in table:
        if k not in PROFILE_KEYS:
            raise ConfigError(src, f"profile.{k}", "unknown key (a GuidanceParams field)")
    typed = convert(dict(table), GuidanceParams, src, key="profile")
    values: dict[str, ProfileValue] = {k: getattr(typed, k) for k in table}
    for k, v in values.items():
        if not isinstance(v, bool | float | int | str):
            raise ConfigError(src, f"profile.{k}", "must be a number, a boolean or a string")
        try:
            method_params("improved", 0.2, **{k: v})
        except GuidanceError as exc:
            raise ConfigError(src, f"profile.{k}", str(exc)) from exc
    return values


def _toml_value(v: Any) -> str:
    """One TOML value: booleans, numbers (``repr``: a float reads back bit for bit), strings
    and lists of them."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"not a finite number: {v!r}")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML for {v!r}")


def format_profile(
    values: Mapping[str, ProfileValue],
    tuned: Mapping[str, Any] | None = None,
    comment: str = "",
) -> str:
    """A profile file's text: ``values`` as ``[profile]`` (in ``PROFILE_KEYS`` order), then
    ``tuned`` as ``[tuned]``; ``comment`` lines first."""
    lines = [f"# {c}".rstrip() for c in comment.splitlines()]
    lines += ["[profile]"]
    lines += [f"{k} = {_toml_value(values[k])}" for k in PROFILE_KEYS if k in values]
    if tuned:
        lines += ["", "[tuned]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in tuned.items()]
    return "\n".join(lines) + "\n"
