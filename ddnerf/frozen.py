"""Read-only configs: once validated, a run's settings are never written again.

``freeze(cfg)`` gives every dataclass instance within ``cfg`` a read-only subclass of its own
schema, so that ``cfg.train.rounds = 5`` raises; values derived after validation live beside the
config (``ddnerf.config.Resolved``). The subclass keeps its schema's name, fields, class
attributes, ``isinstance`` and equality; ``dataclasses.replace`` and ``copy.deepcopy`` of a
frozen config give a frozen config (validated anew by ``replace``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any


class FrozenConfigError(dataclasses.FrozenInstanceError):
    """A write to a config after it was validated."""


def freeze(value: Any) -> Any:
    """Makes ``value`` and every dataclass instance within it (fields, lists, dicts) refuse
    writes; returns ``value``."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            freeze(getattr(value, f.name))
        if not is_frozen(value):
            object.__setattr__(value, "__class__", read_only(type(value)))
    elif isinstance(value, list | tuple):
        for item in value:
            freeze(item)
    elif isinstance(value, dict):
        for item in value.values():
            freeze(item)
    return value


def is_frozen(value: Any) -> bool:
    """Whether ``value`` is a config that ``freeze`` made read-only."""
    return getattr(type(value), "_schema", None) is not None


@functools.cache
def read_only(schema: type) -> type:
    """The read-only subclass of the dataclass ``schema`` (one per schema)."""

    def refuse(self, name: str, value: Any = None) -> None:
        raise FrozenConfigError(
            f"{schema.__name__}.{name}: the config is read-only once validated; values derived "
            "from it live in ddnerf.config.Resolved"
        )

    def init(self, *args: Any, **kwargs: Any) -> None:  # dataclasses.replace: a new config
        object.__setattr__(self, "__class__", schema)
        schema.__init__(self, *args, **kwargs)
        freeze(self)

    def eq(self, other: Any) -> bool:
        other_schema = getattr(type(other), "_schema", None) or type(other)
        if other_schema is not schema:
            return NotImplemented
        return all(getattr(self, f.name) == getattr(other, f.name) for f in fields)

    def reduce(self, protocol: int) -> tuple:  # copies and pickles: by the schema's name
        return _rebuild, (schema, dict(self.__dict__))

    fields = dataclasses.fields(schema)
    body = {
        "_schema": schema,
        "__init__": init,
        "__setattr__": refuse,
        "__delattr__": refuse,
        "__eq__": eq,
        "__hash__": None,
        "__reduce_ex__": reduce,
        "__module__": schema.__module__,
        "__qualname__": schema.__qualname__,
        "__doc__": schema.__doc__,
    }
    return type(schema.__name__, (schema,), body)


def _rebuild(schema: type, state: dict[str, Any]) -> Any:
    value = schema.__new__(schema)
    value.__dict__.update(state)
    return freeze(value)
