"""The bridge's configuration (`configs/bridge.toml`): ROS identity, session, frames, routes.

A *route* forwards one omnizen topic to one ROS topic (`[[out]]`) or one ROS topic to one
omnizen topic (`[[in]]`); its `kind` names the conversion (see `omnizen.bridge.convert`),
which fixes both message types, so types are never retyped in the config. Several routes
may feed one ROS topic (`/tf` gets odom->base_link, map->odom and the wheel links); they
share one ROS publisher and must agree on its QoS. `{i}` in a ROS name or frame expands to
the sensor index (1-based) for the per-sensor kinds (sonar, IR).

Route `options`: `field_of_view` (rad, IR/sonar routes: drawn for single-ray sensors) and
`yield` (true: forward only while no one else publishes the destination topic; the bridge
then fills a gap and never becomes a second producer, see `omnizen.bridge.relay`). A
yielding route must be the only route to its destination (one ROS name for `[[out]]`, one
omnizen topic for `[[in]]`), since the bridge closes its publisher there while it yields.

`[[export]]` routes are `[[out]]` routes that only `omnizen bag export` uses: the live
bridge ignores them. They carry what a ROS bag of the run should hold but the bridge must
not publish, such as omnizen's `cmd/twist` as /cmd_vel, which the bridge takes *in* from ROS.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omnizen.bridge.convert import IN_KINDS, OUT_KINDS  # the kinds live with their code
from omnizen.bridge.frames import Frames
from omnizen.bridge.rmw_zenoh import QoS, normalise_namespace
from omnizen.stack.core.robot import config_path
from omnizen.stack.runtime.configfile import read_toml
from omnizen.stack.runtime.errors import ConfigError

DEFAULT_BRIDGE = "bridge.toml"
SESSION_MODES = ("shared", "peer", "router")


@dataclass(frozen=True)
class Route:
    """One forwarding rule. `topics` are omnizen keys (without namespace): for `[[out]]` the
    sources in priority order, for `[[in]]` the one destination."""

    direction: str  # "out" (omnizen -> ROS), "in" (ROS -> omnizen) or "export" (out, bags only)
    kind: str
    ros: str
    topics: tuple[str, ...]
    qos: QoS
    frame: str = ""  # per-sensor frame pattern for ranges routes; "" = from [frames]
    options: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def yields(self) -> bool:
        """Whether the route yields to other producers of its destination (option `yield`)."""
        return bool(self.options.get("yield", False))

    def ros_names(self, count: int = 1) -> list[str]:
        """The ROS topic name(s): one per sensor when the name contains `{i}`."""
        if "{i}" not in self.ros:
            return [self.ros]
        return [self.ros.replace("{i}", str(i + 1)) for i in range(count)]


@dataclass(frozen=True)
class SessionConfig:
    """Which Zenoh session carries the ROS side.

    shared: the node's own session (same network as omnizen; its router, or a running
    rmw_zenohd on tcp/127.0.0.1:7447, serves both). peer: a separate peer session connecting
    to `connect`. router: a separate session that *is* the router ROS nodes connect to.
    """

    mode: str = "shared"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()  # default: tcp/127.0.0.1:0 (peer), tcp/127.0.0.1:7447 (router)


@dataclass(frozen=True)
class BridgeConfig:
    domain_id: int = 0
    namespace: str = "/"
    node_name: str = "omnizen_bridge"
    enclave: str = "/"
    legacy_attachment: bool = False
    source_timeout: float = 1.0  # s: a lower-priority source is used after this much silence
    session: SessionConfig = field(default_factory=SessionConfig)
    frames: Frames = field(default_factory=Frames)
    routes: tuple[Route, ...] = ()
    source: str = ""

    def out_routes(self) -> list[Route]:
        return [r for r in self.routes if r.direction == "out"]

    def in_routes(self) -> list[Route]:
        return [r for r in self.routes if r.direction == "in"]

    def export_routes(self) -> list[Route]:
        """The routes of a ROS bag export: the out routes, then the `[[export]]` ones."""
        return self.out_routes() + [r for r in self.routes if r.direction == "export"]


# --------------------------------------------------------------------------- parsing
_ROS_KEYS = {"domain_id", "namespace", "node_name", "enclave", "attachment", "source_timeout"}
_SESSION_KEYS = {"mode", "connect", "listen"}
_ROUTE_KEYS = {"ros", "kind", "from", "to", "qos", "frame", "options"}
_QOS_KEYS = {"reliability", "durability", "depth", "history"}


def _table(doc: dict[str, Any], name: str, allowed: set[str], where: str) -> dict[str, Any]:
    t = doc.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(f"{where}: [{name}] must be a table")
    unknown = set(t) - allowed
    if unknown:
        raise ConfigError(f"{where}: [{name}] has unknown key(s) {sorted(unknown)}; known: {sorted(allowed)}")
    return t


def _strings(value: Any, where: str) -> tuple[str, ...]:
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not all(isinstance(v, str) and v for v in items):
        raise ConfigError(f"{where}: expected a string or a list of strings, got {value!r}")
    return tuple(items)


def _qos(value: Any, where: str) -> QoS:
    if not isinstance(value, dict) or set(value) - _QOS_KEYS:
        raise ConfigError(f"{where}: qos must be a table with keys from {sorted(_QOS_KEYS)}")
    depth = value.get("depth", 10)
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise ConfigError(f"{where}: qos depth must be a non-negative integer")
    try:
        return QoS.of(
            str(value.get("reliability", "reliable")), str(value.get("durability", "volatile")),
            depth, str(value.get("history", "keep_last")),
        )
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _route(direction: str, n: int, t: Any, where: str) -> Route:
    here = f"{where}: [[{direction}]] #{n + 1}"
    if not isinstance(t, dict):
        raise ConfigError(f"{here} must be a table")
    unknown = set(t) - _ROUTE_KEYS
    if unknown:
        raise ConfigError(f"{here} has unknown key(s) {sorted(unknown)}")
    for key in ("ros", "kind"):
        if not isinstance(t.get(key), str) or not t[key]:
            raise ConfigError(f"{here} needs a string '{key}'")
    here = f"{here} ({t['ros']})"
    topic_key = "to" if direction == "in" else "from"
    wrong = "from" if direction == "in" else "to"
    if wrong in t:
        raise ConfigError(f"{here}: [[{direction}]] routes use '{topic_key}', not '{wrong}'")
    topics = _strings(t.get(topic_key, []), f"{here} {topic_key}") if topic_key in t else ()
    if direction == "in" and len(topics) != 1:
        raise ConfigError(f"{here}: 'to' must name exactly one omnizen topic")
    options = t.get("options", {})
    if not isinstance(options, dict):
        raise ConfigError(f"{here}: options must be a table")
    frame = t.get("frame", "")
    if not isinstance(frame, str):
        raise ConfigError(f"{here}: frame must be a string")
    return Route(direction, t["kind"], t["ros"], topics, _qos(t.get("qos", {}), here), frame, options)


def parse_bridge(doc: dict[str, Any], source: str = "<bridge>") -> BridgeConfig:
    """Build a BridgeConfig from a parsed TOML document; raises ConfigError with the place."""
    unknown = set(doc) - {"ros", "zenoh", "frames", "out", "in", "export"}
    if unknown:
        raise ConfigError(f"{source}: unknown table(s) {sorted(unknown)}")
    ros = _table(doc, "ros", _ROS_KEYS, source)
    domain = ros.get("domain_id", 0)
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
        raise ConfigError(f"{source}: [ros] domain_id must be an integer in 0..232")
    attachment = ros.get("attachment", "current")
    if attachment not in ("current", "legacy"):
        raise ConfigError(f"{source}: [ros] attachment must be 'current' or 'legacy'")
    timeout = ros.get("source_timeout", 1.0)
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or timeout <= 0:
        raise ConfigError(f"{source}: [ros] source_timeout must be a positive number")

    z = _table(doc, "zenoh", _SESSION_KEYS, source)
    mode = z.get("mode", "shared")
    if mode not in SESSION_MODES:
        raise ConfigError(f"{source}: [zenoh] mode must be one of {SESSION_MODES}, got {mode!r}")
    session = SessionConfig(
        mode=mode,
        connect=_strings(z["connect"], f"{source}: [zenoh] connect") if z.get("connect") else
        (() if mode == "router" else SessionConfig.connect),
        listen=_strings(z["listen"], f"{source}: [zenoh] listen") if z.get("listen") else (),
    )

    frame_keys = set(Frames.__dataclass_fields__)
    f = _table(doc, "frames", frame_keys, source)
    if not all(isinstance(v, str) and v for v in f.values()):
        raise ConfigError(f"{source}: [frames] values must be non-empty strings")

    routes: list[Route] = []
    for direction, kinds in (("out", OUT_KINDS), ("in", IN_KINDS), ("export", OUT_KINDS)):
        items = doc.get(direction, [])
        if not isinstance(items, list):
            raise ConfigError(f"{source}: use [[{direction}]] (an array of tables)")
        for n, t in enumerate(items):
            r = _route(direction, n, t, source)
            if r.kind not in kinds:
                raise ConfigError(
                    f"{source}: [[{direction}]] {r.ros}: unknown kind {r.kind!r}; known: {sorted(kinds)}"
                )
            if kinds[r.kind].needs_source and not r.topics:
                raise ConfigError(f"{source}: [[{direction}]] {r.ros}: kind {r.kind!r} needs 'from'")
            routes.append(r)

    cfg = BridgeConfig(
        domain_id=domain,
        namespace=normalise_namespace(str(ros.get("namespace", "/"))),
        node_name=str(ros.get("node_name", "omnizen_bridge")),
        enclave=normalise_namespace(str(ros.get("enclave", "/"))),
        legacy_attachment=attachment == "legacy",
        source_timeout=float(timeout),
        session=session,
        frames=Frames(**f),
        routes=tuple(routes),
        source=source,
    )
    _check_shared_topics(cfg)
    _check_yielding(cfg)
    return cfg


def _check_shared_topics(cfg: BridgeConfig) -> None:
    """Routes feeding one ROS topic (live or in an exported bag) must carry one type with one QoS."""
    seen: dict[str, Route] = {}
    for r in cfg.export_routes():
        first = seen.setdefault(r.ros, r)
        if OUT_KINDS[first.kind].ros_type != OUT_KINDS[r.kind].ros_type:
            raise ConfigError(f"{cfg.source}: /{r.ros.lstrip('/')} gets two ROS types "
                              f"({first.kind} and {r.kind})")
        if first.qos != r.qos:
            raise ConfigError(f"{cfg.source}: routes to {r.ros} disagree on QoS")


def _check_yielding(cfg: BridgeConfig) -> None:
    """`yield` is a boolean, on a route that alone feeds its destination."""
    for r in cfg.routes:
        value = r.options.get("yield", False)
        here = f"{cfg.source}: [[{r.direction}]] {r.ros}"
        if not isinstance(value, bool):
            raise ConfigError(f"{here}: options.yield must be true or false, got {value!r}")
        if not value:
            continue
        if r.direction == "export":
            raise ConfigError(f"{here}: options.yield has no meaning for an [[export]] route (a bag has "
                              "no other producers)")
        kinds = OUT_KINDS if r.direction == "out" else IN_KINDS
        kind = kinds[r.kind]
        if kind.per_sensor or not kind.needs_source:
            raise ConfigError(f"{here}: kind {r.kind!r} cannot yield (only single-topic routes with a source)")
        if r.direction == "out":
            sharing = [o for o in cfg.out_routes() if o.ros == r.ros and o is not r]
            what = f"ROS topic {r.ros!r}"
        else:
            sharing = [o for o in cfg.in_routes() if o.topics == r.topics and o is not r]
            what = f"omnizen topic {r.topics[0]!r}"
        if sharing:
            raise ConfigError(f"{here}: a yielding route must be the only route to {what} "
                              f"(also fed by kind {sharing[0].kind!r})")


def load_bridge(path: str | Path | None = None) -> BridgeConfig:
    """Load a bridge config; None means the shipped `configs/bridge.toml`."""
    p = Path(path) if path is not None else config_path(DEFAULT_BRIDGE)
    return parse_bridge(read_toml(p, "bridge config"), str(p))
