"""Typed parameters from the command line: ``--set name=value`` checked against a dataclass.

Every configurable thing (a method, a backbone) declares its parameters as a frozen dataclass; this
module turns strings into those types, rejects unknown names with the list of valid ones, checks each
value against its declared range (``param(0.5, "probability", ge=0, le=1)``) with the range in the
message, and describes the parameters for ``stfbench methods`` / ``stfbench backbones``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, Literal, get_args, get_origin

from .errors import StfbenchError

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def param(
    default: Any,
    help: str = "",
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> Any:
    """A dataclass field with a help text and a valid range (``ge``/``le`` inclusive, ``gt``/``lt`` not)."""
    bounds = {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt)) if v is not None}
    return dataclasses.field(default=default, metadata={"help": help, "range": bounds})


def range_text(bounds: Mapping[str, float]) -> str:
    """``[0, 1]``, ``(0, inf)``, ``[1, inf)``: the interval of a field's ``range`` metadata ("" if none)."""
    if not bounds:
        return ""
    low = f"[{bounds['ge']:g}" if "ge" in bounds else (f"({bounds['gt']:g}" if "gt" in bounds else "(-inf")
    high = f"{bounds['le']:g}]" if "le" in bounds else (f"{bounds['lt']:g})" if "lt" in bounds else "inf)")
    return f"{low}, {high}"


def _in_range(value: Any, bounds: Mapping[str, float]) -> bool:
    if isinstance(value, tuple):
        return all(_in_range(v, bounds) for v in value)
    if not isinstance(value, int | float) or isinstance(value, bool):
        return True
    return (
        value == value  # NaN is in no range
        and ("ge" not in bounds or value >= bounds["ge"])
        and ("gt" not in bounds or value > bounds["gt"])
        and ("le" not in bounds or value <= bounds["le"])
        and ("lt" not in bounds or value < bounds["lt"])
    )


def check_ranges(obj: Any, what: str) -> Any:
    """``obj`` (a dataclass instance) if every field lies in its declared range; else an error naming it."""
    for f in dataclasses.fields(obj):
        bounds = f.metadata.get("range")
        value = getattr(obj, f.name)
        if bounds and not _in_range(value, bounds):
            raise StfbenchError(f"{what} parameter {f.name}: {value!r} is outside its range {range_text(bounds)}")
    return obj


def parse_sets(items: Iterable[str]) -> dict[str, str]:
    """``["k=v", ...]`` -> ``{"k": "v"}``; a malformed item is an error naming it."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise StfbenchError(f"--set {item!r}: expected NAME=VALUE")
        if name.strip() in out and out[name.strip()] != value.strip():
            raise StfbenchError(
                f"--set {name.strip()}: given twice ({out[name.strip()]} and {value.strip()}); give it once"
            )
        out[name.strip()] = value.strip()
    return out


def _convert(value: Any, hint: Any, where: str) -> Any:
    origin = get_origin(hint)
    if origin in (types.UnionType, typing.Union) and type(None) in get_args(hint):  # ``X | None``: unset
        if value is None or (isinstance(value, str) and value.lower() in ("none", "")):
            return None
        (inner,) = (a for a in get_args(hint) if a is not type(None))
        return _convert(value, inner, where)
    if origin is Literal:
        choices = get_args(hint)
        for choice in choices:
            if value == choice or (isinstance(value, str) and str(choice) == value):
                return choice
        raise StfbenchError(f"{where}: {value!r} is not one of {', '.join(map(str, choices))}")
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in _TRUE | _FALSE:
            return value.lower() in _TRUE
        raise StfbenchError(f"{where}: expected true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool):
            raise StfbenchError(f"{where}: expected an integer, got {value!r}")
        try:
            if isinstance(value, str):
                return int(value)
            if float(value) == int(value):
                return int(value)
        except (TypeError, ValueError):
            pass
        raise StfbenchError(f"{where}: expected an integer, got {value!r}")
    if hint is float:
        try:
            if isinstance(value, bool):
                raise ValueError
            number = float(value)
        except (TypeError, ValueError):
            raise StfbenchError(f"{where}: expected a number, got {value!r}") from None
        if not math.isfinite(number):  # no parameter means anything at inf or NaN
            raise StfbenchError(f"{where}: expected a finite number, got {value!r}")
        return number
    if hint is str:
        return str(value)
    if origin is tuple:
        items = value.split(",") if isinstance(value, str) else list(value)
        inner = get_args(hint)[0]
        return tuple(_convert(v.strip() if isinstance(v, str) else v, inner, where) for v in items)
    raise StfbenchError(f"{where}: parameters of type {hint} cannot be set")


def coerce(cls: type, values: Mapping[str, Any], what: str, base: Any = None):
    """An instance of dataclass ``cls`` from ``base`` (default: the defaults) with ``values`` applied."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = [k for k in values if k not in names]
    if unknown:
        valid = ", ".join(names) if names else "(none)"
        raise StfbenchError(f"{what}: unknown parameter {unknown[0]!r}; valid: {valid}")
    converted = {k: _convert(v, hints[k], f"{what} parameter {k}") for k, v in values.items()}
    return check_ranges(dataclasses.replace(base, **converted) if base is not None else cls(**converted), what)


def _type_text(hint: Any) -> str:
    """``int``, ``'a' | 'b'``, ``'a' | 'b' | None``: a parameter's type as ``stfbench methods`` lists it."""
    if get_origin(hint) is Literal:
        return " | ".join(map(repr, get_args(hint)))
    if get_origin(hint) in (types.UnionType, typing.Union):
        return " | ".join("None" if a is type(None) else _type_text(a) for a in get_args(hint))
    return getattr(hint, "__name__", str(hint))


def describe(cls: type) -> list[tuple[str, str, str, str, str]]:
    """``(name, type, default, range, help)`` per parameter, from :func:`param`'s metadata."""
    hints = typing.get_type_hints(cls)
    rows = []
    for f in dataclasses.fields(cls):
        kind = _type_text(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        rows.append((f.name, kind, repr(default), range_text(f.metadata.get("range", {})), f.metadata.get("help", "")))
    return rows


def as_dict(obj: Any) -> dict[str, Any]:
    return dataclasses.asdict(obj)
