"""The ROS 2 bridge node: omnizen topics appear as a ROS 2 node speaking rmw_zenoh.

Out to ROS (by default, see configs/bridge.toml): /odom, /tf (odom->base_link, map->odom,
wheel links), /tf_static and /robot_description (from the robot description, latched),
/joint_states, /sonar_i, /ir_i, /scan, /map (latched), /plan, /pose, /clock. In from ROS:
/cmd_vel (Twist and TwistStamped) -> cmd/twist, /goal_pose -> goal, /initialpose ->
initialpose (a PoseEstimate for the localizer), /map (latched) -> map.

/map goes both ways and must neither loop nor double up (`omnizen.bridge.relay`): the
bridge drops ROS samples from its own publishers (by GID) and omnizen messages it published
itself (by content), and each map route yields: it forwards only while no other node
publishes the destination topic, so a ROS map (slam_toolbox, map_server) reaches omnizen's
planner and localizer when no omnizen mapper or map server runs, and omnizen's map reaches
rviz when no ROS node publishes /map.

Run it: `python -m omnizen.stack.runtime.noderun omnizen.bridge.bridge_node:BridgeNode` or from a group
(configs/ros.toml). Parameters choose the config file, the robot file and override the
domain and the ROS-side session.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import zenoh

from omnizen.bridge import convert
from omnizen.bridge.config import BridgeConfig, Route, SessionConfig, load_bridge
from omnizen.bridge.outbound import Outbound, source_handlers
from omnizen.bridge.participant import RosParticipant, RosPublisher, RosSubscription
from omnizen.bridge.relay import EchoGuard, YieldingRelay
from omnizen.bridge.rmw_zenoh import NodeInfo, fully_qualified_name
from omnizen.stack.core.robot import declare_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import Declaration
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.log import RateLimited
from omnizen.stack.runtime.node import Node, TypedPublisher, endpoint_token_key
from omnizen.stack.runtime.transport import TransportConfig, open_session

ROUTER_LISTEN = "tcp/127.0.0.1:7447"
PEER_LISTEN = "tcp/127.0.0.1:0"


def ros_session_config(session: SessionConfig) -> TransportConfig:
    """The Zenoh config of a separate ROS-side session (peer or router mode)."""
    default_listen = ROUTER_LISTEN if session.mode == "router" else PEER_LISTEN
    return TransportConfig(connect=list(session.connect), listen=list(session.listen) or [default_listen],
                           mode=session.mode)


class BridgeNode(Node):
    """omnizen <-> ROS 2 over rmw_zenoh's wire format. See the module docstring."""

    def __init__(self, name: str = "bridge", **kw: Any) -> None:
        super().__init__(name, **kw)
        path = self.declare_param("config", "", "bridge TOML ('' = the shipped configs/bridge.toml)")
        domain = self.declare_param("domain_id", -1, "ROS domain; -1: $ROS_DOMAIN_ID, else the config's")
        mode = self.declare_param("zenoh_mode", "", "ROS-side session: shared | peer | router ('' = config)")
        connect = self.declare_param("zenoh_connect", [], "ROS-side endpoints to connect to (peer mode)", list)
        listen = self.declare_param("zenoh_listen", [], "ROS-side endpoints to listen on (router mode)", list)
        self.cfg = _with_overrides(load_bridge(path or None), domain, mode, connect, listen)
        self.spec = declare_robot(self)

        self._own_session: zenoh.Session | None = None
        if self.cfg.session.mode == "shared":
            ros_session = self.session
        else:
            self._own_session = open_session(ros_session_config(self.cfg.session).zenoh_config())
            ros_session = self._own_session
        cfg = self.cfg
        self.ros = RosParticipant(
            ros_session, NodeInfo(cfg.node_name, cfg.namespace, cfg.domain_id, cfg.enclave),
            legacy_attachment=cfg.legacy_attachment,
        )
        self.frames = cfg.frames
        self.outbound = Outbound(self.spec, self.frames)
        self.urdf = self.outbound.urdf
        self._ros_pubs: dict[str, RosPublisher] = {}
        self._omnizen_pubs: dict[str, TypedPublisher[Any]] = {}
        self._handlers: dict[str, list[Callable[[Any], None]]] = {}
        self._statics: list[Callable[[], None]] = []
        self._next_goal_id = 1
        self.inbound_errors = 0
        self._inbound_log: dict[str, RateLimited] = {}
        self._watches: list[Declaration] = []
        #: omnizen messages the bridge published, recognised when they come back to it.
        self.echoes = EchoGuard()
        #: The yielding routes, by "out /map" / "in /map".
        self.relays: dict[str, YieldingRelay] = {}
        #: The ROS subscriptions, by (fully qualified name, kind).
        self.ros_subs: dict[tuple[str, str], RosSubscription] = {}
        self._out_sources = {t for r in cfg.out_routes() for t in r.topics}
        self._latched_sources = {t for r in cfg.out_routes() if r.qos.transient_local for t in r.topics}
        for route in cfg.out_routes():
            self._wire_out(route)
        for route in cfg.in_routes():
            self._wire_in(route)
        self.log.info("bridge up", ros_node=self.ros.entity.token, domain=cfg.domain_id,
                      session=cfg.session.mode, routes=len(cfg.routes))

    # ------------------------------------------------------------------ omnizen -> ROS
    def _ros_publisher(self, route: Route, name: str) -> RosPublisher:
        """One ROS publisher per topic name, shared by the routes feeding it."""
        full = fully_qualified_name(name, self.cfg.namespace)
        if full not in self._ros_pubs:
            self._ros_pubs[full] = self.ros.publisher(full, convert.OUT_KINDS[route.kind].ros_type, route.qos)
        return self._ros_pubs[full]

    def _wire_out(self, route: Route) -> None:
        if route.yields:
            self._wire_yielding_out(route)
            return
        pubs = {name: self._ros_publisher(route, name) for name in self.outbound.ros_names(route)}
        if not convert.OUT_KINDS[route.kind].needs_source:  # tf_static, robot_description
            pub = pubs[route.ros]
            self._statics.append(lambda: pub.publish(self.outbound.static(route, self.now())))
            return
        to_ros = self.outbound.converter(route)

        def forward(msg: Any) -> None:
            for name, ros_msg in to_ros(msg):
                pubs[name].publish(ros_msg)

        self._subscribe_sources(route, forward)

    def _wire_yielding_out(self, route: Route) -> None:
        """An out route that publishes on ROS only while no other ROS node publishes there."""
        kind = convert.OUT_KINDS[route.kind]
        full = fully_qualified_name(route.ros, self.cfg.namespace)
        sink = _RosSink(self, full, kind.ros_type, route.qos, self.outbound.builder(route))
        what = f"omnizen {','.join(route.topics)} -> ROS {full}"
        relay = YieldingRelay(sink, lambda yielding, names: self._yield_changed(what, yielding, names))
        self.relays[f"out {full}"] = relay
        self.ros.watch_publishers(full, kind.ros_type,
                                  lambda names: self.call_soon(lambda: relay.producers(names)))
        self._subscribe_sources(route, relay.offer)

    def _subscribe_sources(self, route: Route, forward: Callable[[Any], None]) -> None:
        msg_type = convert.OUT_KINDS[route.kind].omnizen_type
        for topic, handler in source_handlers(route, self.cfg.source_timeout, forward, self.now):
            self._on_topic(topic, msg_type, handler)

    def _on_topic(self, topic: str, msg_type: Any, handler: Callable[[Any], None]) -> None:
        """Subscribe once per omnizen topic and fan each message out to every route using it."""
        if topic not in self._handlers:
            handlers: list[Callable[[Any], None]] = []
            self._handlers[topic] = handlers

            echoes = self.echoes

            def fan_out(msg: Any) -> None:
                if echoes.watches(topic) and echoes.is_echo(topic, msg):
                    return  # the bridge's own import from ROS: never send it back
                failure: Exception | None = None
                for h in handlers:
                    try:
                        h(msg)
                    except Exception as exc:  # one bad route must not starve the others
                        failure = failure or exc
                if failure is not None:
                    raise failure

            self.subscribe(topic, fan_out, msg_type, latched=True if topic in self._latched_sources else None)
        self._handlers[topic].append(handler)

    # ------------------------------------------------------------------ ROS -> omnizen
    def _wire_in(self, route: Route) -> None:
        kind = convert.IN_KINDS[route.kind]
        topic = route.topics[0]
        full = fully_qualified_name(route.ros, self.cfg.namespace)
        latched = True if route.qos.transient_local else None  # transient_local <-> latched
        deliver: Callable[[msgs.Message], None]
        if route.yields:
            sink = _OmnizenSink(self, topic, kind.omnizen_type, latched)
            what = f"ROS {full} -> omnizen {topic}"
            relay = YieldingRelay(sink, lambda yielding, names: self._yield_changed(what, yielding, names))
            self.relays[f"in {full}"] = relay
            self._watch_omnizen_publishers(topic, relay.producers)
            deliver = relay.offer
        else:
            if topic not in self._omnizen_pubs:  # /cmd_vel as Twist and TwistStamped share cmd/twist
                self._omnizen_pubs[topic] = self.publisher(topic, kind.omnizen_type, latched=latched)
            out = self._omnizen_pubs[topic]

            def deliver(msg: msgs.Message) -> None:
                self._publish_in(topic, out, msg)

        to_omnizen = self._reader(route)

        def on_ros(ros_msg: Any) -> None:  # on a Zenoh thread: convert here, publish on ours
            msg = to_omnizen(ros_msg)
            self.call_soon(lambda: deliver(msg))

        self._inbound_log.setdefault(full, RateLimited(2.0))
        self.ros_subs[(full, route.kind)] = self.ros.subscription(
            full, kind.ros_type, route.qos, on_ros, lambda exc: self._on_inbound_error(full, exc))

    def _publish_in(self, topic: str, pub: TypedPublisher[Any], msg: msgs.Message) -> None:
        """Publish a message from ROS on omnizen, remembered if an out route reads the topic."""
        if topic in self._out_sources:
            self.echoes.sent(topic, msg)
        pub.publish(msg)

    def _watch_omnizen_publishers(self, topic: str, on_change: Callable[[frozenset[str]], None]) -> None:
        """Call `on_change(nodes)` on the executor whenever the set of omnizen nodes other than
        this one announcing a publisher on `topic` changes."""
        prefix = f"{self.ns.strip('/')}/@pub/"  # endpoint_token_key: {ns}/@pub/{node}/{type}/{topic}
        others: dict[str, str] = {}  # token -> node name
        lock = threading.Lock()

        def on_token(key: str, alive: bool) -> None:
            node = key[len(prefix):].split("/", 1)[0]
            if node == self.name:
                return
            with lock:
                before = set(others)
                if alive:
                    others[key] = node
                else:
                    others.pop(key, None)
                if set(others) == before:
                    return
                names = frozenset(others.values())
            self.call_soon(lambda: on_change(names))

        self._watches.append(self.bus.watch_tokens(endpoint_token_key(self.ns, "pub", "*", "*", topic), on_token))

    def _yield_changed(self, what: str, yielding: bool, names: frozenset[str]) -> None:
        if yielding:
            self.log.warning("not forwarding: another node publishes the destination", route=what,
                             publishers=",".join(sorted(names)))
        else:
            self.log.info("forwarding again: no other publisher at the destination", route=what)

    def _reader(self, route: Route) -> Callable[[Any], msgs.Message]:
        f = self.frames
        if route.kind == "twist":
            return lambda r: convert.twist_from_ros(r, "base_link")
        if route.kind == "twist_stamped":
            return lambda r: convert.twist_stamped_from_ros(r, "base_link")
        if route.kind == "goal":
            return lambda r: convert.goal_from_ros(r, self._goal_id(), f)
        if route.kind == "map":
            return lambda r: convert.grid_from_ros(r, f)
        return lambda r: convert.initialpose_from_ros(r, f)

    def _goal_id(self) -> int:
        gid, self._next_goal_id = self._next_goal_id, self._next_goal_id + 1
        return gid

    def _on_inbound_error(self, ros_topic: str, exc: Exception) -> None:
        """A ROS message that could not be read or converted (on a Zenoh thread): counted,
        and logged at most once per 2 s per topic with the number left unsaid."""
        self.inbound_errors += 1
        total = self.inbound_errors
        limiter = self._inbound_log[ros_topic]
        if limiter.ready():
            suppressed = limiter.take_suppressed()
            self.call_soon(lambda: self.log.warning("dropped a ROS message", topic=ros_topic, error=str(exc),
                                                    total=total, suppressed=suppressed))

    # ------------------------------------------------------------------ lifecycle
    def on_start(self) -> None:
        for publish_static in self._statics:
            publish_static()

    def on_shutdown(self) -> None:
        for watch in self._watches:
            with contextlib.suppress(Exception):
                watch.undeclare()
        self.ros.close()
        if self._own_session is not None:
            with contextlib.suppress(Exception):
                self._own_session.close()


class _OmnizenSink:
    """A yielding in route's destination: the bridge's omnizen publisher on one topic."""

    def __init__(self, bridge: BridgeNode, topic: str, msg_type: Any, latched: bool | None) -> None:
        self.bridge, self.topic, self.msg_type, self.latched = bridge, topic, msg_type, latched
        self.pub: TypedPublisher[Any] | None = None

    def open(self) -> None:
        if self.pub is None:
            self.pub = self.bridge.publisher(self.topic, self.msg_type, latched=self.latched)

    def close(self) -> None:
        if self.pub is not None:
            self.pub.close()
            self.pub = None

    def send(self, msg: msgs.Message) -> None:
        assert self.pub is not None, "send on a closed sink"
        self.bridge._publish_in(self.topic, self.pub, msg)


class _RosSink:
    """A yielding out route's destination: the bridge's ROS publisher on one topic."""

    def __init__(self, bridge: BridgeNode, topic: str, ros_type: str, qos: Any,
                 build: Callable[[Any], Any]) -> None:
        self.bridge, self.topic, self.ros_type, self.qos, self.build = bridge, topic, ros_type, qos, build
        self.pub: RosPublisher | None = None

    def open(self) -> None:
        if self.pub is None:
            self.pub = self.bridge.ros.publisher(self.topic, self.ros_type, self.qos)
            self.bridge._ros_pubs[self.topic] = self.pub

    def close(self) -> None:
        if self.pub is not None:
            self.bridge.ros.remove(self.pub)
            self.bridge._ros_pubs.pop(self.topic, None)
            self.pub = None

    def send(self, msg: Any) -> None:
        assert self.pub is not None, "send on a closed sink"
        self.pub.publish(self.build(msg))


def _with_overrides(cfg: BridgeConfig, domain: int, mode: str, connect: list[Any],
                    listen: list[Any]) -> BridgeConfig:
    """Apply node parameters (and $ROS_DOMAIN_ID) over the file's values."""
    if domain < 0 and os.environ.get("ROS_DOMAIN_ID", "").strip():
        try:
            domain = int(os.environ["ROS_DOMAIN_ID"])
        except ValueError:
            raise ConfigError(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']!r} is not an integer") from None
    if domain > 232:
        raise ConfigError(f"bridge: domain_id {domain} outside 0..232")
    if mode and mode not in ("shared", "peer", "router"):
        raise ConfigError(f"bridge: zenoh_mode must be shared, peer or router, got {mode!r}")
    session = replace(
        cfg.session,
        mode=mode or cfg.session.mode,
        connect=tuple(str(c) for c in connect) or cfg.session.connect,
        listen=tuple(str(c) for c in listen) or cfg.session.listen,
    )
    return replace(cfg, domain_id=domain if domain >= 0 else cfg.domain_id, session=session)
