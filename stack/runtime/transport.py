"""Zenoh session settings: where a node listens, whom it connects to, and nothing else leaks.

Defaults keep every byte on loopback: multicast scouting off, peers listening on
127.0.0.1 with an OS-chosen port, gossip through a router on tcp/127.0.0.1:7447 (the port
rmw_zenoh uses, so a running ROS 2 `rmw_zenohd` serves as well as omnizen's own router).
Environment variables let a whole process group move to other endpoints (tests use them):
OMNIZEN_CONNECT, OMNIZEN_LISTEN (comma-separated endpoints), OMNIZEN_ZENOH_CONFIG (a JSON5
file applied first), OMNIZEN_SECURITY / OMNIZEN_IDENTITY (mutual TLS and access control with a
keys folder: omnizen.stack.runtime.security) and OMNIZEN_INSECURE.

Listening beyond loopback without security is refused unless `insecure` is set: on a shared
network an open session could read everything and drive the robot.

Links between machines are compressed by Zenoh itself (LZ4, negotiated per link: a peer
without compression, such as a ROS 2 router, gets plain bytes). That is where compression
pays: a 40 KB map of free rooms and unknown space shrinks to a few hundred bytes on a Wi-Fi
link, while between processes on one machine Zenoh moves payloads above 3 KB through shared
memory, where compressing would only add latency. A Zenoh config file, when given, decides
this for itself.

Reconnection: a peer that loses its router (it died; the supervisor starts a new one) tries
its `connect` endpoints again after 0.1 s, then every 0.2, 0.4, 0.5, 0.5 ... s
(CONNECT_RETRY, Zenoh's `connect/retry`), so it is back within half a second of the new
router listening; Zenoh's default (1 s, doubling to 4 s) took up to 4 s.
"""

from __future__ import annotations

import json
import os
import socket
from dataclasses import dataclass, field

import zenoh

from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.exit_hooks import close_before_exit
from omnizen.stack.runtime.keys import ROBOT
from omnizen.stack.runtime.security import (
    IDENTITY_ENV,
    INSECURE_ENV,
    SECURITY_ENV,
    Security,
    check_exposure,
    secure_endpoint,
)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
# Zenoh 1.x `connect/retry`: how soon and how often a lost (or not yet listening) endpoint is
# tried again, in ms; a config file, when given, decides this for itself.
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


def _split(text: str | None) -> list[str]:
    return [e.strip() for e in (text or "").split(",") if e.strip()]


@dataclass
class TransportConfig:
    """How one process joins the Zenoh network."""

    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = field(default_factory=lambda: [DEFAULT_LISTEN])
    config_file: str | None = None
    mode: str = "peer"  # or "client": one link, to the router (the CLI's tools)
    multicast_scouting: bool = False
    security: Security | None = None
    insecure: bool = False  # listening beyond loopback without security is accepted

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None, *, identity: str | None = None) -> TransportConfig:
        """The settings the environment gives; `identity` (default OMNIZEN_IDENTITY, else the
        robot's) picks the certificate when OMNIZEN_SECURITY names a keys folder."""
        env = dict(os.environ if env is None else env)
        tc = cls()
        if env.get("OMNIZEN_CONNECT"):
            tc.connect = _split(env["OMNIZEN_CONNECT"])
        if env.get("OMNIZEN_LISTEN"):
            tc.listen = _split(env["OMNIZEN_LISTEN"])
        tc.config_file = env.get("OMNIZEN_ZENOH_CONFIG") or None
        if env.get(SECURITY_ENV):
            tc.security = Security.load(env[SECURITY_ENV], identity or env.get(IDENTITY_ENV) or ROBOT,
                                        env.get("OMNIZEN_NS") or "sbu")
        tc.insecure = env.get(INSECURE_ENV, "") not in ("", "0")
        return tc

    def with_overrides(
        self, connect: list[str] | None = None, listen: list[str] | None = None,
        config_file: str | None = None, *, security: Security | None = None, insecure: bool | None = None,
        namespace: str | None = None,
    ) -> TransportConfig:
        """A copy with the given settings replaced (`namespace`: the one access control guards)."""
        secured = security or self.security
        if secured is not None and namespace:
            secured = secured.for_namespace(namespace)
        return TransportConfig(
            connect=connect or self.connect,
            listen=listen or self.listen,
            config_file=config_file or self.config_file,
            mode=self.mode,
            multicast_scouting=self.multicast_scouting,
            security=secured,
            insecure=self.insecure if insecure is None else insecure,
        )

    @property
    def connect_endpoints(self) -> list[str]:
        """The endpoints sessions connect to: `tls/` in place of `tcp/` when secure."""
        return [secure_endpoint(e) for e in self.connect] if self.security else list(self.connect)

    @property
    def listen_endpoints(self) -> list[str]:
        return [secure_endpoint(e) for e in self.listen] if self.security else list(self.listen)

    def to_env(self) -> dict[str, str]:
        """The environment that makes a child process join the same network."""
        env = {"OMNIZEN_CONNECT": ",".join(self.connect), "OMNIZEN_LISTEN": ",".join(self.listen)}
        if self.config_file:
            env["OMNIZEN_ZENOH_CONFIG"] = self.config_file
        if self.security:
            env[SECURITY_ENV] = str(self.security.folder)
            env[IDENTITY_ENV] = self.security.identity
        if self.insecure:
            env[INSECURE_ENV] = "1"
        return env

    def zenoh_config(self) -> zenoh.Config:
        """Build the zenoh.Config; a JSON5 file, when given, is the base and our keys win.
        Raises ConfigError for a listener beyond loopback without security (see check_exposure)."""
        connect, listen = self.connect_endpoints, self.listen_endpoints
        check_exposure(listen, secure=self.security is not None, insecure=self.insecure)
        if self.config_file:
            try:
                cfg = zenoh.Config.from_file(self.config_file)
            except Exception as exc:  # zenoh raises ZError with the parser's message
                raise ConfigError(f"{self.config_file}: invalid Zenoh config: {exc}") from exc
        else:
            cfg = zenoh.Config()
            cfg.insert_json5("transport/unicast/compression/enabled", "true")
            cfg.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
        try:
            cfg.insert_json5("mode", json.dumps(self.mode))
            cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
            if self.mode == "client":
                # A client's one link is its router; gossip about peers' locators, which a
                # client never dials, delays its first samples by seconds (measured: 4.6 s).
                cfg.insert_json5("scouting/gossip/enabled", "false")
            cfg.insert_json5("connect/endpoints", json.dumps(connect))
            cfg.insert_json5("listen/endpoints", json.dumps(listen))
            # Advanced (latched) publishers need timestamps on samples.
            cfg.insert_json5("timestamping/enabled", "true")
        except Exception as exc:
            raise ConfigError(f"invalid Zenoh endpoint in {connect + listen}: {exc}") from exc
        if self.security:
            self.security.apply(cfg)
        return cfg


def open_session(config: zenoh.Config) -> zenoh.Session:
    """zenoh.open, with the session closed before interpreter exit if nobody closed it.

    An unclosed session keeps non-daemon callback threads alive, and the process would
    never exit (see omnizen.stack.runtime.exit_hooks). Closing twice is harmless.
    """
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        if "Unable to connect" not in str(exc):
            raise
        # A client (the CLI's tools) needs its router; a peer opens without one.
        endpoints = ", ".join(json.loads(config.get_json("connect/endpoints")))
        raise ConfigError(f"no Zenoh router reachable at {endpoints}: start the group (omnizen launch) or a "
                          "router (omnizen router), or pass --connect") from None
    close_before_exit(session.close)
    return session


def tcp_endpoint_open(endpoint: str, timeout: float = 0.3) -> bool:
    """True if something accepts TCP connections at a `tcp/host:port` or `tls/host:port` endpoint."""
    if not endpoint.startswith(("tcp/", "tls/")):
        return False
    host, _, port = endpoint[4:].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def free_tcp_port() -> int:
    """An unused loopback port (for tests and private groups)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
