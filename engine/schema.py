"""Records as types: frozen dataclasses written as JSON and read back checked.

The code that writes a record and the code that reads it back share its type
(``engine/records.py``). A record type is a dataclass whose fields hold JSON values
(numbers, strings, booleans, null), other dataclasses, tuples of them (JSON lists) or
``dict[str, ...]``. :func:`to_json` gives the dict to write; :func:`from_json` builds
the object from parsed JSON and raises one :class:`~models.errors.InputError` for the
first value of the wrong kind, naming the file and the key path::

    results.json: cycles[0].dig_pose.theta_deg must be a finite number, got 'x'

Wrong values are reported before missing keys. A key left out takes the field's
default (an error where the field has none); a type that admits None accepts null.
A dataclass whose own checks raise (``Region``: an empty dig region) is reported at
its key path. Keys the type does not know are ignored.

Field options, given with :func:`option`: ``min`` (integers; default 0, None: any), ``choices``
(strings), ``nonempty`` (lists), ``what`` (the description in errors), ``omit`` (left
out of the JSON while at its default) and ``json=False`` (not part of the JSON).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
import types
import typing
from typing import Any

from wlplan.models.errors import InputError

_MISSING = object()


def option(*, default=dataclasses.MISSING, default_factory=dataclasses.MISSING, **meta):
    """A dataclass field with the options of this module in its metadata."""
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def to_json(value) -> Any:
    """``value`` as JSON-ready data: dataclasses as dicts in field order, tuples as lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            if f.metadata.get("json", True) and not (f.metadata.get("omit")
                                                     and v == _default(f)):
                out[f.name] = to_json(v)
        return out
    if isinstance(value, tuple | list):
        return [to_json(v) for v in value]
    if isinstance(value, dict):
        return {k: to_json(v) for k, v in value.items()}
    return value


def from_json(cls: type, data, source) -> Any:
    """An instance of dataclass ``cls`` from parsed JSON ``data`` read from ``source``.

    ``cls.KIND`` names what the file should hold, for data that is not even an object.
    """
    if not isinstance(data, dict):
        kind = getattr(cls, "KIND", cls.__name__)
        raise InputError(f"{source} is not {kind} (not a JSON object)")
    return _object(cls, data, _At(str(source), ""))


@dataclasses.dataclass(frozen=True)
class _At:
    """Where a value was read: the file and the key path inside it."""

    source: str
    path: str

    def key(self, name: str) -> _At:
        return _At(self.source, f"{self.path}.{name}" if self.path else name)

    def item(self, i: int) -> _At:
        return _At(self.source, f"{self.path}[{i}]")

    def wrong(self, what: str, value) -> InputError:
        got = "nothing (missing)" if value is _MISSING else repr(value)[:60]
        return InputError(f"{self.source}: {self.path} must be {what}, got {got}")


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return _MISSING


@functools.cache
def _hints(cls: type) -> dict:
    return typing.get_type_hints(cls)


def _optional(tp) -> tuple[bool, Any]:
    """(whether ``tp`` admits None, ``tp`` without None)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) < len(typing.get_args(tp)):
            return True, functools.reduce(operator.or_, args)
    return False, tp


def _what(tp, meta: dict) -> str:
    """How an error describes a value of type ``tp``."""
    if "what" in meta:
        return meta["what"]
    nullable, tp = _optional(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp) or origin is dict:
        what = "an object"
    elif origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        items = " of objects" if dataclasses.is_dataclass(args[0]) else ""
        what = f"a{' non-empty' if meta.get('nonempty') else ''} list{items}"
    elif origin is tuple:
        what = f"a list of {len(args)} {_what(args[0], {}).removeprefix('a ')}s"
    elif tp is bool:
        what = "true or false"
    elif tp is int:
        what = "an integer" + ("" if meta.get("min", 0) is None else f" ≥ {meta.get('min', 0)}")
    elif tp is float:
        what = "a finite number"
    elif tp is str and "choices" in meta:
        what = f"one of {', '.join(meta['choices'])}"
    elif tp is str:
        what = "a string"
    else:
        raise TypeError(f"no JSON form for {tp!r}")
    return what + (" or null" if nullable else "")


def _read(declared, meta: dict, v, at: _At):
    nullable, tp = _optional(declared)
    if v is None and nullable:
        return None
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(v, dict):
            raise at.wrong(_what(declared, meta), v)
        return _object(tp, v, at)
    if origin is tuple:
        fixed = not (len(args) == 2 and args[1] is Ellipsis)
        if (not isinstance(v, list) or (fixed and len(v) != len(args))
                or (meta.get("nonempty") and not v)):
            raise at.wrong(_what(declared, meta), v)
        if fixed and all(_fits(a, x) for a, x in zip(args, v, strict=True)):
            return tuple(v)
        if fixed:
            raise at.wrong(_what(declared, meta), v)
        return tuple(_read(args[0], {}, x, at.item(i)) for i, x in enumerate(v))
    if origin is dict:
        if not isinstance(v, dict):
            raise at.wrong(_what(declared, meta), v)
        return {k: _read(args[1], {}, x, at.key(k)) for k, x in v.items()}
    if origin in (typing.Union, types.UnionType):
        if any(_fits(a, v) for a in args):
            return v
        raise at.wrong(_what(declared, meta), v)
    if not _fits(tp, v, meta):
        raise at.wrong(_what(declared, meta), v)
    return v


def _fits(tp, v, meta: dict | None = None) -> bool:
    """Whether ``v`` is a JSON scalar of type ``tp`` (within ``meta``'s bounds)."""
    meta = meta or {}
    if tp is bool:
        return isinstance(v, bool)
    if tp is int:
        low = meta.get("min", 0)
        return isinstance(v, int) and not isinstance(v, bool) and (low is None or v >= low)
    if tp is float:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    if tp is str:
        return isinstance(v, str) and v in meta.get("choices", (v,))
    raise TypeError(f"no JSON form for {tp!r}")


def _object(cls: type, data: dict, at: _At):
    hints, fields = _hints(cls), [f for f in dataclasses.fields(cls)
                                  if f.metadata.get("json", True)]
    values = {f.name: _read(hints[f.name], f.metadata, data[f.name], at.key(f.name))
              for f in fields if f.name in data}
    for f in fields:
        if f.name not in data and _default(f) is _MISSING:
            raise at.key(f.name).wrong(_what(hints[f.name], f.metadata), _MISSING)
    try:
        return cls(**values)
    except InputError as exc:  # the type's own checks (an empty Region, say)
        raise InputError(f"{at.source}: {at.path + ': ' if at.path else ''}{exc}") from None
