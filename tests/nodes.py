"""Small nodes used as fixtures by the runtime tests (real processes, real Zenoh)."""

from __future__ import annotations

import time
from typing import Any

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node


class Relay(Node):
    """Republishes every `cmd/twist` it hears on `odom/wheel` as a pose, scaled by `gain`,
    and publishes a heartbeat Twist at `rate` on the node clock (to test timers)."""

    def __init__(self, name: str = "relay", **kw: Any) -> None:
        super().__init__(name, **kw)
        self.gain = self.declare_param("gain", 1.0, "output / input")
        rate = self.declare_param("rate", 10.0, "heartbeat rate, Hz")
        self.heartbeat_topic = self.declare_param("heartbeat_topic", "test/heartbeat", "where beats go")
        self.out = self.publisher("odom/wheel")
        self.beat = self.publisher(self.heartbeat_topic, msgs.Clock)
        self.subscribe("cmd/twist", self.on_twist)
        self.timer(1.0 / rate, self.on_tick)

    def on_twist(self, msg: msgs.Twist) -> None:
        self.out.publish(msgs.Odometry(pose=[self.gain * msg.vx, self.gain * msg.vy, 0.0]))

    def on_tick(self) -> None:
        self.beat.publish(msgs.Clock(time=self.now()))


class HangsOnShutdown(Node):
    """A node whose shutdown hook never returns (as if a close hung)."""

    def __init__(self, name: str = "stubborn", **kw: Any) -> None:
        super().__init__(name, **kw)

    def on_shutdown(self) -> None:
        time.sleep(3600)
