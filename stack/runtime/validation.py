"""The input rule: what a message must be, beyond its schema, before a node acts on it.

Decoding (omnizen.stack.runtime.msgs) refuses what is not a well-formed message of the
topic's type: garbage bytes, wrong types, missing or extra fields, wrong array shapes, NaN
and inf where the schema does not allow them. A message can pass all that and still be
absurd: a twist of 1e308 m/s (inverse kinematics overflows to inf and the saturation turns it
into NaN), a clock at 1e300 s (a timer's count of missed periods overflows), a stamp before
the epoch. `Node.subscribe` applies `problem` to every message that decoded, and a node can
add a topic's own rule (`Node.expect`: a sonar ring of the robot's size, say). A message that
breaks one is dropped, counted per topic in `NodeStats.rejected` and logged rate-limited, as
decode errors are.

The rule, for every message type:
- every finite number (scalar fields, float arrays, the header stamp) is within
  ±`MAX_MAGNITUDE` (1e12: stamps are about 2e9 s, anything physical is far below; squares of
  such values stay far from overflow);
- the header stamp is a time on a node clock, sim time from 0 or wall (Unix) time: >= 0.
  So is a `Clock`'s time.
Fields the schema lets be NaN or inf (a scan's no-return, a goal's free heading) may still be.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import fields
from typing import Any

import numpy as np

from omnizen.stack.runtime import msgs

MAX_MAGNITUDE = 1e12
_SMALL = 16  # arrays up to this many values are checked in Python (cheaper than numpy calls)

Check = Callable[[Any], "str | None"]


def _float_fields(cls: type[msgs.Message]) -> tuple[list[str], list[tuple[str, bool]]]:
    """(float scalar fields, [(float array field, must be finite)]) of a message class."""
    scalars: list[str] = []
    arrays: list[tuple[str, bool]] = []
    defaults = msgs.default_fields(cls)
    for f in fields(cls):
        spec = f.metadata.get("array")
        if spec is not None:
            if np.dtype(spec.dtype).kind == "f":
                arrays.append((f.name, spec.finite))
        elif f.name != "header" and type(defaults.get(f.name)) is float:
            scalars.append(f.name)
    return scalars, arrays


def _array_problem(arr: np.ndarray, finite: bool) -> bool:
    """True if a finite value of `arr` is beyond ±MAX_MAGNITUDE."""
    if arr.size == 0:
        return False
    if not finite:
        a = np.abs(arr)
        return bool(np.any((a > MAX_MAGNITUDE) & np.isfinite(a)))
    if arr.size <= _SMALL:
        values = arr.ravel().tolist()
        return max(values) > MAX_MAGNITUDE or min(values) < -MAX_MAGNITUDE
    return bool(arr.max() > MAX_MAGNITUDE or arr.min() < -MAX_MAGNITUDE)


def _build(cls: type[msgs.Message]) -> Check:
    scalars, arrays = _float_fields(cls)
    is_clock = cls is msgs.Clock
    limit = MAX_MAGNITUDE

    def check(msg: Any) -> str | None:
        stamp = msg.header.stamp
        if not 0.0 <= stamp <= limit:
            return f"header.stamp {stamp!r} outside [0, {limit:g}] s"
        if is_clock and not 0.0 <= msg.time <= limit:
            return f"clock time {msg.time!r} outside [0, {limit:g}] s"
        for name in scalars:
            value = getattr(msg, name)
            if limit < abs(value) < math.inf:
                return f"field '{name}' = {value!r} beyond ±{limit:g}"
        for name, finite in arrays:
            if _array_problem(getattr(msg, name), finite):
                return f"field '{name}' has values beyond ±{limit:g}"
        return None

    return check


_checks: dict[type[msgs.Message], Check] = {}


def checker(cls: type[msgs.Message]) -> Check:
    """The rule for messages of `cls`: `check(msg)` is None, or what is wrong with it."""
    check = _checks.get(cls)
    if check is None:
        check = _checks[cls] = _build(cls)
    return check


def problem(msg: msgs.Message) -> str | None:
    """What breaks the input rule in `msg` (see the module docstring), or None."""
    return checker(type(msg))(msg)
