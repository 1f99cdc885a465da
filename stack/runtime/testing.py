"""Helpers for tests: isolated transports and private process groups on their own ports."""

from __future__ import annotations

import uuid

from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port


def isolated_transport() -> TransportConfig:
    """A Zenoh session that talks to nobody (no router, no scouting)."""
    return TransportConfig(connect=[], listen=["tcp/127.0.0.1:0"])


def private_network() -> tuple[TransportConfig, str]:
    """A fresh router endpoint on a free loopback port and a unique namespace, for one test."""
    port = free_tcp_port()
    ns = f"test{uuid.uuid4().hex[:8]}"
    return TransportConfig(connect=[f"tcp/127.0.0.1:{port}"]), ns
