"""Named dataclasses from the plain dicts they were logged as (``dataclasses.asdict``).

Run configurations are logged whole (JSON in a scene record or MCAP metadata) so that a
run can be rebuilt exactly; this turns such a dict back into the nested dataclasses by
their type hints. Hand-written because the field's libraries (dacite, cattrs) are one
function's worth of what is needed here and would be a new dependency."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

from sim.errors import ConfigError


def from_dict(cls: type, data: Any, where: str = "", names: dict | None = None) -> Any:
    """An instance of dataclass ``cls`` from ``data`` (nested dicts and lists, as
    :func:`dataclasses.asdict` makes them); :class:`ConfigError` names an unknown key.
    ``names``: classes the type hints name that their module imports only for typing."""
    where = where or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping for {cls.__name__}, got {data!r}")
    hints = typing.get_type_hints(cls, localns=names)
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown} for {cls.__name__}")
    return cls(**{k: _value(hints[k], v, f"{where}.{k}", names) for k, v in data.items()})


def _value(hint: Any, value: Any, where: str, names: dict | None) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _value(args[0], value, where, names) if len(args) == 1 else value
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where, names)
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(args[0], v, where, names) for v in value)
        return tuple(_value(a, v, where, names) for a, v in zip(args, value, strict=False))
    return value
