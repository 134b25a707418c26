"""schema.convert: msgspec's checks in the words and keys of the files' documentation."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal

import pytest
from msgspec import Meta

from fplir_companion.errors import ConfigError, PathFileError
from fplir_companion.files.config import CompanionConfig, load_config, parse_config
from fplir_companion.files.pathfile import parse_path
from fplir_companion.files.schema import Check, NedPoint, Says, convert, keys


@dataclass(frozen=True, slots=True)
class Leaf:
    x: float
    n: Annotated[int, Meta(ge=0, le=9)] = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class Doc:
    gain: Annotated[float, Meta(gt=0.0, le=2.0)] = 1.0
    free: float = 0.0
    leaves: tuple[Leaf, ...] = ()
    points: tuple[NedPoint, ...] = ()
    kind: Literal["a", "b"] = "a"
    tags: Mapping[str, Annotated[int | str, Says("must be a number or a name")]] = field(
        default_factory=dict
    )
    word: Annotated[str, Check(lambda s: None if s.islower() else "use lower case")] = "w"
    computed: int = field(default=0, metadata=keys())


def assert_fails(data: Any, key: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        convert(data, Doc, "f.toml")
    assert (info.value.key, info.value.reason) == (key, reason)
    assert str(info.value) == f"f.toml: {key}: {reason}"


CASES: list[tuple[dict[str, Any], str, str]] = [
    ({"gain": 0}, "gain", "0 is out of range (0.0, 2.0]"),
    ({"gain": float("nan")}, "gain", "must be finite, got nan"),
    ({"gain": "1"}, "gain", "must be a number, got str '1'"),
    ({"gain": True}, "gain", "must be a number, got bool True"),
    # NaN and inf pass a float without bounds in msgspec: refused all the same
    ({"free": float("nan")}, "free", "must be finite, got nan"),
    ({"free": float("-inf")}, "free", "must be finite, got -inf"),
    ({"points": [[0, 0, float("inf")]]}, "points[0][2]", "must be finite, got inf"),
    ({"points": [[0, 0]]}, "points[0]", "must be a list of 3 numbers [north, east, down]"),
    ({"points": [[0, "n", 0]]}, "points[0][1]", "must be a number, got str 'n'"),
    # tables of an array count from 1, like [[waypoint]]
    ({"leaves": [{"x": 1}, {"x": 1, "y": 2}]}, "leaves[2].y", "unknown key (allowed: x, n)"),
    ({"leaves": [{"x": 1}, {}]}, "leaves[2].x", "missing"),
    ({"leaves": [{"x": 1}, {"x": 1, "n": 10}]}, "leaves[2].n", "10 is out of range [0, 9]"),
    (
        {"leaves": [{"x": 1}, {"x": 1, "n": 1.0}]},
        "leaves[2].n",
        "must be an integer, got float 1.0",
    ),
    ({"leaves": [{"x": 1}, {"x": float("nan")}]}, "leaves[2].x", "must be finite, got nan"),
    ({"leaves": [{"x": 1}, 3]}, "leaves", "Expected `object`, got `int`"),
    ({"kind": "c"}, "kind", "'c' is not one of a, b"),
    ({"kind": 1}, "kind", "must be a string, got int 1"),
    ({"tags": {"a": 1, "b": 1.5}}, "tags.b", "must be a number or a name"),
    ({"tags": 3}, "tags", "must be a table [tags], got int"),
    ({"word": "Up"}, "word", "use lower case"),
    ({"word": 3}, "word", "must be a string, got int 3"),
    (
        {"computed": 1},
        "computed",
        "unknown key (allowed: gain, free, leaves, points, kind, tags, word)",
    ),
]


@pytest.mark.parametrize(("data", "key", "reason"), CASES, ids=[c[1] for c in CASES])
def test_convert_names_key_and_reason(data: dict[str, Any], key: str, reason: str) -> None:
    assert_fails(data, key, reason)


def test_convert_keeps_types_and_defaults() -> None:
    doc = convert({"gain": 2, "leaves": [{"x": 1}], "points": [[1, 2, 3]]}, Doc, "f.toml")
    assert doc == Doc(gain=2.0, leaves=(Leaf(x=1.0),), points=((1.0, 2.0, 3.0),))
    assert isinstance(doc.gain, float)


def test_convert_under_a_key_and_with_another_error_class() -> None:
    with pytest.raises(PathFileError, match=re.escape("f.toml: section.gain: 3 is out of range")):
        convert({"gain": 3}, Doc, "f.toml", key="section", error=PathFileError)


def test_a_dec_hook_reason_is_kept() -> None:
    @dataclass(frozen=True)
    class Files:
        file: Path | None = None

    def hook(tp: type, value: Any) -> Path:
        raise ValueError(f"no such file: {value}")

    with pytest.raises(ConfigError) as info:
        convert({"file": "x"}, Files, "f.toml", dec_hook=hook)
    assert str(info.value) == "f.toml: file: no such file: x"


# ---------------------------------------------------------------- the config file on the schema


def test_fields_that_are_not_read_from_files_are_refused(tmp_path: Path) -> None:
    for text, key in [
        ("source = 'x'", "source"),
        ("[guidance]\nparams = 1", "guidance.params"),
        ("[guidance]\noverrides = {r0_m = 1.0}", "guidance.overrides"),
    ]:
        f = tmp_path / "c.toml"
        f.write_text(text + "\n")
        with pytest.raises(ConfigError, match=re.escape(f"{f}: {key}: unknown key")):
            load_config(f)


def test_guidance_error_names_the_override_its_message_names() -> None:
    # The override out of range is found field by field, not from the message.
    for table in ({"damping": 9.0, "lookahead_m": -1.0}, {"heading_blend": 2.0, "r0_m": 0.9}):
        with pytest.raises(ConfigError) as info:
            parse_config({"guidance": table}, source="c.toml")
        name = info.value.key.removeprefix("guidance.")
        assert table[name] is not None
        assert f"guidance parameter {name} = " in info.value.reason


def test_overrides_keep_the_field_order_and_are_read_only() -> None:
    cfg = parse_config({"guidance": {"r0_m": 1, "lookahead_m": 0.6}}, source="c.toml")
    assert list(cfg.guidance.overrides) == ["lookahead_m", "r0_m"]
    assert cfg.guidance.overrides["r0_m"] == 1.0
    assert isinstance(cfg.guidance.overrides, MappingProxyType)


def test_config_stays_a_plain_frozen_dataclass() -> None:
    cfg = parse_config({"mission": {"on_done": "land"}}, source="c.toml")
    started = dataclasses.replace(cfg, mission=dataclasses.replace(cfg.mission, auto_start=True))
    assert started.mission.auto_start and started.mission.on_done == "land"
    assert started.source == "c.toml"
    assert CompanionConfig().source == "<defaults>"


def test_path_start_point_is_checked_item_by_item() -> None:
    wps = [{"north_m": 0, "east_m": 0, "down_m": 0}, {"north_m": 1, "east_m": 0, "down_m": 0}]
    with pytest.raises(PathFileError) as info:
        parse_path({"start_ned_m": [0, float("nan"), 0], "waypoint": wps}, "p.toml")
    assert str(info.value) == "p.toml: start_ned_m[1]: must be finite, got nan"
    path = parse_path({"start_ned_m": [0, 1, -2], "waypoint": wps}, "p.toml")
    assert path.start_ned_m == (0.0, 1.0, -2.0)
    assert path.name == "p"
