"""Node parameters: declared by the node with a type and default, set by the group TOML and
overridden on the command line (`--param key=value`, value in TOML syntax).

Undeclared keys and wrong types are configuration errors naming the node and the key.

An algorithm's parameters are written once, in its config dataclass: each tunable field is
defined with `param(default, doc)`, and a node declares them all in one call,
`Params.declare_params(Config)` (or `Node.declare_params`), which returns the config built
from the defaults and the given values. Fields without a doc are not parameters.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from omnizen.stack.runtime.errors import ConfigError

T = TypeVar("T")

#: Field types a parameter can have (TOML values: float fields accept integers too).
PARAM_KINDS: tuple[type, ...] = (bool, int, float, str)


def param(default: Any, doc: str) -> Any:
    """A config-dataclass field that nodes declare as a parameter: its default and its doc.

        max_speed: float = param(0.3, "m/s, planar |v|")
    """
    return dataclasses.field(default=default, metadata={"doc": doc})


def field_doc(f: dataclasses.Field[Any]) -> str:
    """The doc of a field defined with `param`, else ''."""
    return str(f.metadata.get("doc", ""))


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


def parse_node_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """The CLI's `--param NODE.KEY=VALUE` list -> {node: {key: value}}."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        node, sep, rest = item.partition(".")
        if not sep:
            raise ConfigError(f"--param {item!r}: expected node.key=value")
        out.setdefault(node, {}).update(parse_overrides([rest]))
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


def _show(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else repr(value)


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

    def declare_params(
        self,
        cls: type[T],
        *,
        base: T | None = None,
        only: Collection[str] | None = None,
        skip: Collection[str] = (),
        rename: Mapping[str, str] | None = None,
        prefix: str = "",
    ) -> T:
        """Declare the fields of config dataclass `cls` defined with `param` as parameters, and
        return the config built from the defaults and the given values.

        The defaults are those of `base` (an instance, e.g. with robot-derived values), else
        of `cls()`. `only` picks the fields (each needs a doc), `skip` leaves fields out (the
        node declares them itself). A field's parameter name is `prefix` + `rename.get(field,
        field)`. The type is the field's annotation; a value the config rejects (its
        `__post_init__` raising ConfigError or ValueError) is a ConfigError naming the node.
        """
        if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
            raise TypeError(f"declare_params: {cls!r} is not a dataclass")
        rename = dict(rename or {})
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        unknown = sorted((set(only or ()) | set(skip) | set(rename)) - set(fields))
        if unknown:
            raise TypeError(f"declare_params: {cls.__name__} has no field(s) {unknown}")
        if only is None:
            names = [n for n, f in fields.items() if field_doc(f) and n not in skip]
        else:
            names = [n for n in only if n not in skip]
        hints = typing.get_type_hints(cls)
        try:
            defaults: Any = cls() if base is None else base
            values: dict[str, Any] = {}
            for n in names:
                kind, doc = hints[n], field_doc(fields[n])
                if kind not in PARAM_KINDS or not doc:
                    raise TypeError(
                        f"declare_params: {cls.__name__}.{n} ({kind}) is not a parameter field:"
                        " it needs a bool/int/float/str type and param(default, doc)"
                    )
                values[n] = self.declare(prefix + rename.get(n, n), getattr(defaults, n), doc, kind)
            result: T = dataclasses.replace(defaults, **values)
        except (ConfigError, ValueError) as exc:
            message = str(exc)
            raise ConfigError(
                message if message.startswith(self.where) else f"{self.where}: {message}"
            ) from exc
        return result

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

    def format(self) -> str:
        """One line per declared parameter: name, type, value (and default when it differs), doc."""
        rows = []
        for spec in self._specs.values():
            value = self._values[spec.name]
            shown = _show(value) if value == spec.default else f"{_show(value)} (default {_show(spec.default)})"
            rows.append((spec.name, spec.kind.__name__, shown, spec.doc))
        widths = [max((len(r[i]) for r in rows), default=0) for i in range(3)]
        return "\n".join(
            f"{n:<{widths[0]}}  {k:<{widths[1]}}  {v:<{widths[2]}}  {d}".rstrip() for n, k, v, d in rows
        )

    def values(self) -> dict[str, Any]:
        return dict(self._values)
