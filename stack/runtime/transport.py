"""Zenoh session settings: where a node listens, whom it connects to, and nothing else leaks.

Defaults keep every byte on loopback: multicast scouting off, peers listening on
127.0.0.1 with an OS-chosen port, gossip through a router on tcp/127.0.0.1:7447 (the port
rmw_zenoh uses, so a running ROS 2 `rmw_zenohd` serves as well as omnizen's own router).
Environment variables let a whole process group move to other endpoints (tests use them):
OMNIZEN_CONNECT, OMNIZEN_LISTEN (comma-separated endpoints), OMNIZEN_ZENOH_CONFIG (a JSON5
file applied first).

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
    mode: str = "peer"
    multicast_scouting: bool = False

    @classmethod
    def from_env(cls, env: dict[str, str] | None = None) -> TransportConfig:
        env = dict(os.environ if env is None else env)
        tc = cls()
        if env.get("OMNIZEN_CONNECT"):
            tc.connect = _split(env["OMNIZEN_CONNECT"])
        if env.get("OMNIZEN_LISTEN"):
            tc.listen = _split(env["OMNIZEN_LISTEN"])
        tc.config_file = env.get("OMNIZEN_ZENOH_CONFIG") or None
        return tc

    def with_overrides(
        self, connect: list[str] | None = None, listen: list[str] | None = None,
        config_file: str | None = None,
    ) -> TransportConfig:
        return TransportConfig(
            connect=connect or self.connect,
            listen=listen or self.listen,
            config_file=config_file or self.config_file,
            mode=self.mode,
            multicast_scouting=self.multicast_scouting,
        )

    def to_env(self) -> dict[str, str]:
        """The environment that makes a child process join the same network."""
        env = {"OMNIZEN_CONNECT": ",".join(self.connect), "OMNIZEN_LISTEN": ",".join(self.listen)}
        if self.config_file:
            env["OMNIZEN_ZENOH_CONFIG"] = self.config_file
        return env

    def zenoh_config(self) -> zenoh.Config:
        """Build the zenoh.Config; a JSON5 file, when given, is the base and our keys win."""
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
            cfg.insert_json5("connect/endpoints", json.dumps(self.connect))
            cfg.insert_json5("listen/endpoints", json.dumps(self.listen))
            # Advanced (latched) publishers need timestamps on samples.
            cfg.insert_json5("timestamping/enabled", "true")
        except Exception as exc:
            raise ConfigError(f"invalid Zenoh endpoint in {self.connect + self.listen}: {exc}") from exc
        return cfg


def open_session(config: zenoh.Config) -> zenoh.Session:
    """zenoh.open, with the session closed before interpreter exit if nobody closed it.

    An unclosed session keeps non-daemon callback threads alive, and the process would
    never exit (see omnizen.stack.runtime.exit_hooks). Closing twice is harmless.
    """
    session = zenoh.open(config)
    close_before_exit(session.close)
    return session


def tcp_endpoint_open(endpoint: str, timeout: float = 0.3) -> bool:
    """True if something accepts TCP connections at a `tcp/host:port` endpoint."""
    if not endpoint.startswith("tcp/"):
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
