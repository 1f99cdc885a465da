"""Two hosts on one machine: network namespaces joined by a veth pair, made and removed by a test.

Each namespace has its own loopback and one end of the veth link (10.X.Y.1 and 10.X.Y.2/24),
and nothing else: no route to the machine's own network, so what runs there can reach only
the other namespace. Needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN) and iproute2.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from dataclasses import dataclass, field


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no `ip`, or a container that forbids it)."""


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        raise NetnsUnavailable(f"`ip {' '.join(args)}` failed: {done.stderr.strip()}")


@dataclass
class Host:
    """One namespace: its name and its address on the veth link."""

    netns: str
    address: str

    def command(self, *argv: str) -> list[str]:
        """`argv` run inside this namespace."""
        return ["ip", "netns", "exec", self.netns, *argv]


@dataclass
class TwoHosts:
    """A robot host and an operator host; `close()` removes both (and so the link)."""

    robot: Host
    operator: Host
    _made: list[str] = field(default_factory=list)

    @classmethod
    def make(cls) -> TwoHosts:
        if os.geteuid() != 0:
            raise NetnsUnavailable("network namespaces need root")
        if shutil.which("ip") is None:
            raise NetnsUnavailable("no `ip` command (iproute2)")
        tag = uuid.uuid4().hex[:6]
        subnet = f"10.{200 + int(tag[:2], 16) % 50}.{int(tag[2:4], 16)}"
        hosts = cls(Host(f"oz-robot-{tag}", f"{subnet}.1"), Host(f"oz-operator-{tag}", f"{subnet}.2"))
        try:
            for host in (hosts.robot, hosts.operator):
                _ip("netns", "add", host.netns)
                hosts._made.append(host.netns)
                _ip("-n", host.netns, "link", "set", "lo", "up")
            _ip("link", "add", f"ozr{tag}", "netns", hosts.robot.netns, "type", "veth",
                "peer", "name", f"ozo{tag}", "netns", hosts.operator.netns)
            for host, link in ((hosts.robot, f"ozr{tag}"), (hosts.operator, f"ozo{tag}")):
                _ip("-n", host.netns, "addr", "add", f"{host.address}/24", "dev", link)
                _ip("-n", host.netns, "link", "set", link, "up")
        except NetnsUnavailable:
            hosts.close()
            raise
        return hosts

    def close(self) -> None:
        for netns in self._made:
            subprocess.run(["ip", "netns", "del", netns], capture_output=True, timeout=10)
        self._made.clear()
