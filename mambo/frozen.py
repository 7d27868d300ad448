"""Constructors of frozen slotted dataclasses for the hot paths, generated from their fields.

A frozen dataclass's ``__init__`` sets every field through ``object.__setattr__`` (frozen
forbids plain assignment), about 0.1 us a field. The fleet's hot paths build several such
messages per drone per tick (a :class:`protocol.messages.Command` per drone per 30 ms, a
jitter buffer :class:`protocol.jitter_buffer.Setpoint` per command, a drone's telemetry,
the lab's mocap frames), where that is a noticeable part of the tick. :func:`maker` returns
a function that builds the same object (same class, same field values, still frozen: a later
assignment raises as before) by setting the slots through their descriptors, generated once
from :func:`dataclasses.fields`, so a field added to the class is in the maker too.

Only for frozen, slotted dataclasses; one with ``__post_init__`` only with
``post_init_done=True``: the caller then promises that what the hook would do (e.g. freeze a
mapping) is already true of its arguments. The hot paths' makers are checked against the
classes' own ``__init__`` in ``tests/test_frozen.py``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def maker(cls: type[T], *, post_init_done: bool = False) -> Callable[..., T]:
    """A constructor ``make(f0, f1, ...)`` of ``cls`` equal to ``cls(f0, f1, ...)``: the
    fields in declaration order, positional or by keyword, with the class's plain defaults
    (a field with a ``default_factory`` must be passed). TypeError for a class that is not
    a frozen slotted dataclass, or has ``__post_init__`` without ``post_init_done``."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"maker: {cls!r} is not a dataclass")
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"maker: {cls.__name__} is not frozen (a plain __init__ is as fast)")
    if "__slots__" not in cls.__dict__:
        raise TypeError(f"maker: {cls.__name__} has no __slots__ (declare it slots=True)")
    if hasattr(cls, "__post_init__") and not post_init_done:
        raise TypeError(f"maker: {cls.__name__} has __post_init__: pass post_init_done=True only "
                        "when its arguments already are what the hook makes of them")
    fields = [f for f in dataclasses.fields(cls) if f.init]
    if len(fields) != len(dataclasses.fields(cls)):
        raise TypeError(f"maker: {cls.__name__} has init=False fields")
    ns: dict[str, Any] = {"_mk_new": object.__new__, "_mk_cls": cls}
    args, body = [], []
    seen_default = False
    for i, f in enumerate(fields):
        ns[f"_mk_set{i}"] = getattr(cls, f.name).__set__
        if f.default is not dataclasses.MISSING:
            ns[f"_mk_def{i}"] = f.default
            args.append(f"{f.name}=_mk_def{i}")
            seen_default = True
        elif f.default_factory is not dataclasses.MISSING or not seen_default:
            args.append(f.name)  # required (a factory's value must be passed)
        else:
            raise TypeError(f"maker: {cls.__name__}.{f.name} has no default after a defaulted field")
        body.append(f"    _mk_set{i}(_mk_o, {f.name})")
    src = (f"def make_{cls.__name__}({', '.join(args)}):\n    _mk_o = _mk_new(_mk_cls)\n"
           + "\n".join(body) + "\n    return _mk_o\n")
    exec(compile(src, f"<maker of {cls.__qualname__}>", "exec"), ns)  # noqa: S102 - generated from the class's own field names
    fn: Callable[..., T] = ns[f"make_{cls.__name__}"]
    fn.__doc__ = f"``{cls.__name__}(...)`` without the frozen ``__init__`` (mambo.frozen.maker)."
    return fn
