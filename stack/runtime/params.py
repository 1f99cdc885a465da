"""Node parameters: declared by the node with a type and default, set by the group TOML and
overridden on the command line (`--param key=value`, value in TOML syntax).

Undeclared keys and wrong types are configuration errors naming the node and the key.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from typing import Any

from omnizen.stack.runtime.errors import ConfigError


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    doc: str
    kind: type


def parse_value(text: str) -> Any:
    """Parse a CLI value as TOML (numbers, booleans, arrays, quoted strings); else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """['rate=20', 'world="maze"'] -> {'rate': 20, 'world': 'maze'}."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--param {item!r}: expected key=value")
        out[key.strip()] = parse_value(value.strip())
    return out


def _coerce(spec: ParamSpec, value: Any, where: str) -> Any:
    kind = spec.kind
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is object or isinstance(value, kind) and not (kind is int and isinstance(value, bool)):
        return value
    raise ConfigError(
        f"{where}: parameter '{spec.name}' = {value!r}: expected {kind.__name__}"
        f" ({spec.doc or 'no description'}), got {type(value).__name__}"
    )


class Params:
    """The values a node was given, checked against what it declares."""

    def __init__(self, values: dict[str, Any] | None = None, where: str = "node") -> None:
        self._given = dict(values or {})
        self._specs: dict[str, ParamSpec] = {}
        self._values: dict[str, Any] = {}
        self.where = where

    def declare(self, name: str, default: Any, doc: str = "", kind: type | None = None) -> Any:
        """Declare a parameter and return its value (given, or the default)."""
        if kind is None:
            kind = object if default is None else type(default)
        spec = ParamSpec(name, default, doc, kind)
        self._specs[name] = spec
        value = _coerce(spec, self._given[name], self.where) if name in self._given else default
        self._values[name] = value
        return value

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def check_unknown(self) -> None:
        """Raise for values nobody declared (typos in configs must not pass silently)."""
        unknown = sorted(set(self._given) - set(self._specs))
        if unknown:
            known = ", ".join(sorted(self._specs)) or "none"
            raise ConfigError(f"{self.where}: unknown parameter(s) {unknown}; this node declares: {known}")

    def describe(self) -> list[ParamSpec]:
        return list(self._specs.values())

    def values(self) -> dict[str, Any]:
        return dict(self._values)
