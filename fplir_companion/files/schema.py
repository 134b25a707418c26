"""User files -> frozen dataclasses: msgspec checks the types, one translation of its errors.

A file's schema is its dataclasses: each field's type, with its constraints on the field itself
(``Annotated[float, msgspec.Meta(ge=0.05, le=50.0)]``), and, where a field needs words of its own
or a rule msgspec cannot express, a ``Says`` or a ``Check`` in the same ``Annotated``.
``convert`` reads a parsed document in three steps:

1. unknown and missing keys, table by table (msgspec ignores unknown keys of a dataclass);
2. ``msgspec.convert(..., strict=True)``: types, bounds, choices, lengths;
3. what msgspec lets through: non-finite floats (NaN passes a float without bounds) and
   ``Check`` functions.

Any mistake is one ``ConfigError(source, key, reason)``; keys are dotted, tables of an array
count from 1 and other arrays from 0, like the files' documentation
(``conductor[2].points_ned_m[1][0]``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import types
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from fplir_companion.errors import ConfigError

T = TypeVar("T")

#: Field metadata key: the keys a field takes in its table instead of its own name.
_KEYS = "fplir.keys"


@dataclass(frozen=True, slots=True)
class Says:
    """In ``Annotated[T, ...]``: the field's own words when its value is wrong (any way).

    ``reason`` may use ``{value!r}``, ``{kind}`` (the value's type) and ``{choices}`` (of a
    ``Literal``); ``missing`` is the reason when a required key is absent.
    """

    reason: str
    missing: str = "missing"


@dataclass(frozen=True, slots=True)
class Check:
    """In ``Annotated[T, ...]``: a rule on a value of type T; ``rule(value)`` is a reason or None."""

    rule: Callable[[Any], str | None]


def keys(*names: str) -> dict[str, tuple[str, ...]]:
    """Field metadata: the keys the field takes in its table (none: it is not read from files)."""
    return {_KEYS: names}


def one_of(choices: tuple[str, ...]) -> Check:
    """A ``Check`` that the value is one of ``choices`` (for choices not spelled as a Literal)."""
    return Check(lambda value: None if value in choices else _not_one_of(value, choices))


def convert(
    data: Any,
    cls: type[T],
    source: str,
    *,
    key: str = "",
    error: type[ConfigError] = ConfigError,
    dec_hook: Callable[[type, Any], Any] | None = None,
) -> T:
    """``data`` (a parsed document, or the table at ``key`` of one) as a ``cls``.

    Parameters
    ----------
    data:
        The parsed TOML.
    cls:
        A dataclass whose fields are the schema.
    source:
        The file, for error messages.
    key:
        Where ``data`` is in its file (``""``: it is the file).
    error:
        The ``ConfigError`` subclass to raise.
    dec_hook:
        msgspec's hook for types it does not know (``pathlib.Path``); a ``ValueError`` it raises
        is the reason.

    Raises
    ------
    ConfigError
        (or ``error``) naming ``source`` and the dotted key of the first mistake.
    """
    for where, value, tp in _walk(data, cls, key):
        _check_keys(where, value, tp, source, error)
    try:
        out = msgspec.convert(data, cls, strict=True, dec_hook=dec_hook)
    except msgspec.ValidationError as exc:
        theirs, at, path = str(exc).rpartition(" - at `")  # "... - at `$.safety.max_speed_m_s`"
        if not at:
            theirs, path = path, "$"
        where, value, tp = _locate(data, cls, key, path.rstrip("`"))
        raise error(source, where, _reason(value, tp, where, theirs)) from exc
    for where, value, tp in _walk(data, cls, key):
        base, extras = _unwrap(tp)
        if base is float and isinstance(value, float) and not math.isfinite(value):
            raise error(source, where, f"must be finite, got {value!r}")
        for check in (x for x in extras if isinstance(x, Check)):
            if (broken := check.rule(value)) is not None:
                raise error(source, where, broken)
    return out


def wrong_kind(what: str, value: object) -> str:
    """The reason for a value of the wrong type: ``must be a string, got int 7``."""
    return f"must be {what}, got {type(value).__name__} {value!r}"


# --------------------------------------------------------------------------------------------
# the schema's shape


def _unwrap(tp: Any) -> tuple[Any, tuple[Any, ...]]:
    """The type without ``Annotated`` and ``| None`` (TOML has no null), and its annotations."""
    extras: tuple[Any, ...] = ()
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp, *more = typing.get_args(tp)
            extras += tuple(more)
        elif origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(tp):
            rest = tuple(a for a in typing.get_args(tp) if a is not type(None))
            tp = rest[0] if len(rest) == 1 else typing.Union[rest]  # noqa: UP007
        else:
            return tp, extras


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=True)


@functools.cache
def _file_keys(cls: type) -> tuple[str, ...]:
    """The keys of ``cls``'s table, in order (its fields, as their ``keys`` metadata says)."""
    names = (f.metadata.get(_KEYS, (f.name,)) for f in dataclasses.fields(cls))
    return tuple(dict.fromkeys(n for some in names for n in some))


def _dataclass(tp: Any) -> type | None:
    """The dataclass that ``tp`` is, or None."""
    base = _unwrap(tp)[0]
    return base if isinstance(base, type) and dataclasses.is_dataclass(base) else None


def _is_table(tp: Any) -> bool:
    return _dataclass(tp) is not None or typing.get_origin(_unwrap(tp)[0]) in (dict, Mapping)


def _item(tp: Any, i: int) -> Any:
    """The type of item ``i`` of an array type (``object`` past the end of a fixed tuple)."""
    args = typing.get_args(_unwrap(tp)[0])
    if len(args) == 2 and args[1] is Ellipsis:
        return args[0]
    return args[i] if i < len(args) else object


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _index(key: str, i: int, item: Any) -> str:
    """Tables of an array count from 1 (``waypoint[1]``), values from 0 (``start_ned_m[0]``)."""
    return f"{key}[{i + 1}]" if _is_table(item) else f"{key}[{i}]"


def _walk(value: Any, tp: Any, key: str) -> Iterator[tuple[str, Any, Any]]:
    """Every (key, value, annotated type) of a document, depth first, as far as its shape fits."""
    yield key, value, tp
    base = _unwrap(tp)[0]
    origin = typing.get_origin(base)
    if (cls := _dataclass(base)) is not None and isinstance(value, dict):
        for f in dataclasses.fields(cls):
            if f.name in value and f.name in _file_keys(cls):
                yield from _walk(value[f.name], _hints(cls)[f.name], _join(key, f.name))
    elif origin in (tuple, list) and isinstance(value, list):
        for i, item in enumerate(value):
            yield from _walk(item, _item(base, i), _index(key, i, _item(base, i)))
    elif origin in (dict, Mapping) and isinstance(value, dict):
        for name, item in value.items():
            yield from _walk(item, typing.get_args(base)[1], _join(key, name))


def _check_keys(key: str, value: Any, tp: Any, source: str, error: type[ConfigError]) -> None:
    """Refuse an unknown key of a table, and a missing key that has no default."""
    cls = _dataclass(tp)
    if cls is None or not isinstance(value, dict):
        return
    allowed = _file_keys(cls)
    for name in value:
        if name not in allowed:
            raise error(source, _join(key, name), f"unknown key (allowed: {', '.join(allowed)})")
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if required and f.name not in value:
            says = _says(_hints(cls)[f.name])
            raise error(source, _join(key, f.name), says.missing if says else "missing")


# --------------------------------------------------------------------------------------------
# msgspec's errors in our words


def _locate(data: Any, cls: type, key: str, path: str) -> tuple[str, Any, Any]:
    """The key, value and type that msgspec's ``path`` (``$.waypoint[1].north_m``) points at."""
    value: Any = data
    tp: Any = cls
    for name, index in re.findall(r"\.(\w+)|\[(\d+|\.\.\.)\]", path):
        base = _unwrap(tp)[0]
        if name:
            value, tp, key = value[name], _hints(base)[name], _join(key, name)
        elif index == "...":  # a value of a mapping: msgspec does not say which
            tp = typing.get_args(base)[1]
            name, value = next((k, v) for k, v in value.items() if not _fits(v, tp))
            key = _join(key, name)
        else:
            i = int(index)
            if _is_table(_item(base, i)) and not isinstance(value[i], dict):
                break  # not an array of tables: the array is wrong, not its item
            value, tp, key = value[i], _item(base, i), _index(key, i, _item(base, i))
    return key, value, tp


def _fits(value: Any, tp: Any) -> bool:
    try:
        msgspec.convert(value, tp, strict=True)
    except msgspec.ValidationError:
        return False
    return True


def _says(tp: Any) -> Says | None:
    return next((x for x in _unwrap(tp)[1] if isinstance(x, Says)), None)


def _not_one_of(value: Any, choices: tuple[str, ...]) -> str:
    return f"{value!r} is not one of {', '.join(choices)}"


def _reason(value: Any, tp: Any, key: str, theirs: str) -> str:
    """Why ``value`` is not a ``tp``, in the words of the files' documentation.

    ``theirs`` (msgspec's, or the ``dec_hook``'s own words) is the reason only where the type
    gives none.
    """
    base, extras = _unwrap(tp)
    choices = tuple(str(a) for a in typing.get_args(base))
    if (says := _says(tp)) is not None:
        return says.reason.format(
            value=value, kind=type(value).__name__, choices=", ".join(choices)
        )
    meta = next((x for x in extras if isinstance(x, msgspec.Meta)), msgspec.Meta())
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if base is bool:
        return wrong_kind("true or false", value)
    if base is int and not (number and isinstance(value, int)):
        return wrong_kind("an integer", value)
    if base is float and not number:
        return wrong_kind("a number", value)
    if base is float and not math.isfinite(value):
        return f"must be finite, got {value!r}"
    if base in (int, float):
        low = meta.ge if meta.gt is None else meta.gt
        if meta.le is None:
            return f"must be {'>=' if meta.gt is None else '>'} {low}, got {base(value)!r}"
        return f"{value!r} is out of range {'[' if meta.gt is None else '('}{low}, {meta.le}]"
    if (base is str or typing.get_origin(base) is Literal) and not isinstance(value, str):
        return wrong_kind("a string", value)
    if typing.get_origin(base) is Literal:
        return _not_one_of(value, choices)
    if _is_table(base):
        return f"must be a table [{key}], got {type(value).__name__}"
    return theirs


# --------------------------------------------------------------------------------------------
# types the path and conductor files share

#: The frame of a file's coordinates: metres from the autopilot's local origin.
Frame = Annotated[Literal["local_ned"], Says("must be one of {choices}, got {value!r}")]

#: A point [north, east, down] (m).
NedPoint = Annotated[
    tuple[float, float, float], Says("must be a list of 3 numbers [north, east, down]")
]
