"""Process-group configs (`configs/<group>.toml`): which nodes run, with what, in what order.

Schema::

    [group]
    name = "sim"
    namespace = "sbu"            # topic prefix
    use_sim_time = true          # nodes follow {ns}/clock
    lockstep = false             # sim time waits for every node (omnizen.stack.runtime.lockstep)
    sensors = "robot"            # the sensors every node may use: a set of robot.toml's
                                 # [sensors.sets] or a `+` sum ("robot+lidar"); "": its default
    include = ["base.toml"]      # other groups, relative to this file; this file wins
    router = "auto"              # auto: use a router at the endpoint, start one if none; "none"

    [nodes.kinematics]
    class = "omnizen.stack.motion.kinematics_node:KinematicsNode"   # or: command = ["prog", "arg"]
                                 # ("{python}" in a command: the launching Python)
    restart = "on-failure"       # never | on-failure | always
    max_restarts = 5
    backoff = 0.5                # s, doubles after each restart
    required = false             # if it fails for good, the group stops (non-zero exit)
    after = ["sim"]              # start once these nodes are alive (liveliness)
    enabled = true               # false removes an included node
    replaces = "sim"             # takes an included node's place: it is removed, and every
                                 # `after` naming it names this node (the hardware swap); a
                                 # list takes the place of each one the group has (the SLAM
                                 # node: ["mapper", "map_server", "localization"])
    log_file = "kin.log"         # optional, relative to the launch directory
    nice = 10                    # optional: lower CPU priority (0..19), for a node off the
                                 # critical path (the recorder)
    [nodes.kinematics.params]
    rate = 50.0

Includes merge node tables key by key (params too), so a group can swap one node or
override one parameter of another group.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omnizen.stack.runtime.configfile import read_toml
from omnizen.stack.runtime.errors import ConfigError

RESTART_POLICIES = ("never", "on-failure", "always")
GROUP_KEYS = {"name", "namespace", "use_sim_time", "lockstep", "include", "router", "description", "sensors"}
NODE_KEYS = {
    "class", "command", "restart", "max_restarts", "backoff", "required", "after", "enabled",
    "log_file", "params", "use_sim_time", "stop_timeout", "replaces", "nice",
}


@dataclass
class NodeConfig:
    """One node of a group, fully resolved."""

    name: str
    cls: str | None
    command: list[str] | None
    params: dict[str, Any]
    restart: str = "on-failure"
    max_restarts: int = 5
    backoff: float = 0.5
    required: bool = False
    after: list[str] = field(default_factory=list)
    log_file: str | None = None
    use_sim_time: bool | None = None
    stop_timeout: float = 3.0
    nice: int = 0  # > 0: a lower CPU priority (os.nice) for a node off the critical path


@dataclass
class GroupConfig:
    name: str
    namespace: str
    use_sim_time: bool
    router: str
    nodes: dict[str, NodeConfig]
    source: str
    lockstep: bool = False  # the sim-time nodes run in the simulator's rounds
    sensors: str = ""  # the run's sensor choice (Node `sensors`); "": robot.toml's default set

    def to_dict(self) -> dict[str, Any]:
        """The group as a group file's tables (JSON- and TOML-friendly), includes resolved:
        `group_from_dict` reads it back."""
        nodes: dict[str, Any] = {}
        for n in self.nodes.values():
            t: dict[str, Any] = {"class": n.cls} if n.cls is not None else {"command": list(n.command or [])}
            t.update(params=dict(n.params), restart=n.restart, max_restarts=n.max_restarts, backoff=n.backoff,
                     required=n.required, after=list(n.after), stop_timeout=n.stop_timeout, nice=n.nice)
            if n.use_sim_time is not None:
                t["use_sim_time"] = n.use_sim_time
            nodes[n.name] = t
        return {"group": {"name": self.name, "namespace": self.namespace, "use_sim_time": self.use_sim_time,
                          "router": self.router, "lockstep": self.lockstep, "sensors": self.sensors},
                "nodes": nodes}

    def uses_sim_time(self, node: NodeConfig) -> bool:
        return self.use_sim_time if node.use_sim_time is None else node.use_sim_time

    def start_order(self) -> list[NodeConfig]:
        """Nodes sorted so each starts after the ones it names in `after`."""
        order: list[NodeConfig] = []
        state: dict[str, str] = {}

        def visit(name: str, chain: list[str]) -> None:
            if state.get(name) == "done":
                return
            if state.get(name) == "visiting":
                raise ConfigError(f"{self.source}: dependency cycle: {' -> '.join([*chain, name])}")
            state[name] = "visiting"
            for dep in self.nodes[name].after:
                visit(dep, [*chain, name])
            state[name] = "done"
            order.append(self.nodes[name])

        for name in self.nodes:
            visit(name, [])
        return order


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _raw_group(path: Path, seen: tuple[Path, ...]) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"{path}: include cycle: {' -> '.join(str(p) for p in (*seen, path))}")
    doc = read_toml(path, "group file")
    unknown_top = set(doc) - {"group", "nodes"}
    if unknown_top:
        raise ConfigError(f"{path}: unknown table(s) {sorted(unknown_top)}; expected [group] and [nodes.*]")
    group = doc.get("group", {})
    if not isinstance(group, dict):
        raise ConfigError(f"{path}: [group] must be a table")
    bad = set(group) - GROUP_KEYS
    if bad:
        raise ConfigError(f"{path}: [group] unknown key(s) {sorted(bad)}; expected {sorted(GROUP_KEYS)}")
    merged: dict[str, Any] = {"group": {}, "nodes": {}}
    includes = group.get("include", [])
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        raise ConfigError(f"{path}: [group] include must be a list of file names")
    for inc in includes:
        sub = _raw_group(path.parent / inc, (*seen, path))
        merged = _merge(merged, sub)
    nodes = doc.get("nodes", {})
    if not isinstance(nodes, dict):
        raise ConfigError(f"{path}: [nodes] must contain tables [nodes.<name>]")
    for name, table in nodes.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: nodes.{name} must be a table")
        table = dict(table)
        table.setdefault("_source", str(path))
        nodes[name] = table
    own = {k: v for k, v in group.items() if k != "include"}
    return _merge(merged, {"group": own, "nodes": nodes})


def _expect(value: Any, kind: type | tuple[type, ...], where: str, what: str) -> Any:
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, bool) and kind is not bool:
        raise ConfigError(f"{where}: expected {what}, got {value!r}")
    if not isinstance(value, kind):
        raise ConfigError(f"{where}: expected {what}, got {value!r} ({type(value).__name__})")
    return value


def _node(name: str, t: dict[str, Any]) -> NodeConfig:
    src = t.pop("_source", "?")
    where = f"{src}: nodes.{name}"
    bad = set(t) - NODE_KEYS
    if bad:
        raise ConfigError(f"{where}: unknown key(s) {sorted(bad)}; expected {sorted(NODE_KEYS)}")
    cls, command = t.get("class"), t.get("command")
    if (cls is None) == (command is None):
        raise ConfigError(f"{where}: give exactly one of 'class' (module:Class) or 'command' (list)")
    if cls is not None:
        _expect(cls, str, f"{where}.class", "'package.module:ClassName'")
        if ":" not in cls:
            raise ConfigError(f"{where}.class = {cls!r}: expected 'package.module:ClassName'")
    if command is not None and (
        not isinstance(command, list) or not command or not all(isinstance(c, str) for c in command)
    ):
        raise ConfigError(f"{where}.command: expected a non-empty list of strings")
    restart = t.get("restart", "on-failure")
    if restart not in RESTART_POLICIES:
        raise ConfigError(f"{where}.restart = {restart!r}: expected one of {list(RESTART_POLICIES)}")
    after = t.get("after", [])
    if not isinstance(after, list) or not all(isinstance(a, str) for a in after):
        raise ConfigError(f"{where}.after: expected a list of node names")
    params = _expect(t.get("params", {}), dict, f"{where}.params", "a table")
    sim_time = t.get("use_sim_time")
    return NodeConfig(
        name=name,
        cls=cls,
        command=command,
        params=params,
        restart=restart,
        max_restarts=_expect(t.get("max_restarts", 5), int, f"{where}.max_restarts", "an integer"),
        backoff=_expect(t.get("backoff", 0.5), float, f"{where}.backoff", "seconds"),
        required=_expect(t.get("required", False), bool, f"{where}.required", "true/false"),
        after=after,
        log_file=t.get("log_file"),
        use_sim_time=None if sim_time is None else _expect(sim_time, bool, f"{where}.use_sim_time", "true/false"),
        stop_timeout=_expect(t.get("stop_timeout", 3.0), float, f"{where}.stop_timeout", "seconds"),
        nice=_nice(t.get("nice", 0), f"{where}.nice"),
    )


def _nice(value: Any, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 19:
        raise ConfigError(f"{where}: expected an integer 0..19 (a lower CPU priority), got {value!r}")
    return value


def _apply_replacements(path: Path, tables: dict[str, Any], nodes: dict[str, NodeConfig]) -> None:
    """Each node with `replaces = "X"` (or a list of names) takes X's place: X is removed and
    `after` lists naming X name the replacement instead (a driver replacing the simulator,
    say). A name the group does not have is skipped."""
    for name, table in tables.items():
        targets = table.get("replaces")
        if targets is None or name not in nodes:
            continue
        names = [targets] if isinstance(targets, str) else targets
        if not isinstance(names, list) or not names or not all(isinstance(t, str) and t != name for t in names):
            raise ConfigError(f"{path}: nodes.{name}.replaces: expected the name of another node (or a list "
                              f"of them), got {targets!r}")
        for target in names:
            nodes.pop(target, None)
            for node in nodes.values():
                node.after = [name if dep == target else dep for dep in node.after
                              if not (dep == target and node.name == name)]
                node.after = list(dict.fromkeys(node.after))


def load_group(path: str | Path, overrides: dict[str, dict[str, Any]] | None = None) -> GroupConfig:
    """Load and validate a group file (with includes); `overrides` = {node: {param: value}}."""
    path = Path(path)
    return _build_group(_raw_group(path, ()), path, overrides)


def group_from_dict(doc: dict[str, Any], source: str,
                    overrides: dict[str, dict[str, Any]] | None = None) -> GroupConfig:
    """A group from the document `GroupConfig.to_dict()` made (a bag's record of the group that
    ran), validated as a group file is; `source` names it in errors."""
    if not isinstance(doc, dict) or not isinstance(doc.get("group"), dict) or not isinstance(doc.get("nodes"), dict):
        raise ConfigError(f"{source}: expected a group document with [group] and [nodes] tables")
    if not all(isinstance(t, dict) for t in doc["nodes"].values()):
        raise ConfigError(f"{source}: every node must be a table")
    raw = {"group": dict(doc["group"]), "nodes": {k: {**v, "_source": source} for k, v in doc["nodes"].items()}}
    return _build_group(raw, Path(source), overrides)


def _build_group(raw: dict[str, Any], path: Path, overrides: dict[str, dict[str, Any]] | None) -> GroupConfig:
    g = raw["group"]
    where = f"{path}: [group]"
    nodes: dict[str, NodeConfig] = {}
    for name, table in raw["nodes"].items():
        table = dict(table)
        if not _expect(table.pop("enabled", True), bool, f"{path}: nodes.{name}.enabled", "true/false"):
            continue
        nodes[name] = _node(name, table)
    _apply_replacements(path, raw["nodes"], nodes)
    for name, params in (overrides or {}).items():
        if name not in nodes:
            raise ConfigError(f"override for unknown node '{name}'; group has {sorted(nodes)}")
        nodes[name].params.update(params)
    for node in nodes.values():
        missing = [d for d in node.after if d not in nodes]
        if missing:
            raise ConfigError(f"{path}: nodes.{node.name}.after names unknown node(s) {missing}")
    if not nodes:
        raise ConfigError(f"{path}: the group has no enabled nodes")
    group = GroupConfig(
        name=_expect(g.get("name", path.stem), str, f"{where} name", "a string"),
        namespace=_expect(g.get("namespace", "sbu"), str, f"{where} namespace", "a string"),
        use_sim_time=_expect(g.get("use_sim_time", False), bool, f"{where} use_sim_time", "true/false"),
        router=_expect(g.get("router", "auto"), str, f"{where} router", "'auto', 'none' or an endpoint"),
        nodes=nodes,
        source=str(path),
        lockstep=_expect(g.get("lockstep", False), bool, f"{where} lockstep", "true/false"),
        sensors=_expect(g.get("sensors", ""), str, f"{where} sensors", "a sensor set name, e.g. 'robot+lidar'"),
    )
    if group.lockstep and not group.use_sim_time:
        raise ConfigError(f"{where} lockstep = true needs use_sim_time = true")
    group.start_order()  # reject cycles now, not at launch
    return group
