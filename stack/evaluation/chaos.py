"""Chaos for a scenario run: SIGKILL a random node every PERIOD seconds of sim time, seeded.

`omnizen scenario ... --chaos PERIOD` (through processes, in lockstep) kills one node of the
group at run times PERIOD, 2·PERIOD, ... (sim s after the start), drawn by a
`random.Random(seed)` from the nodes that may die: every node but the simulator (the world
does not crash) and the observers outside the rounds (the live view, the recorder). The
supervisor restarts it by its restart policy (the scenario gives each victim one that
survives every kill the run can make: `restart_policy`).

One node is down at a time: a kill that falls due while the last victim has not taken part
in the rounds again (a new incarnation of it in the lockstep membership) waits until it has.
Each kill is kept with when it happened, when its node was back, how fast the robot was
moving then and how long the robot took to stand still, all from the run's sim time and
ground truth (judging only: no node sees it).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from omnizen.stack.runtime.group import NodeConfig

SIMULATOR = "sim"
# The robot stands still once its true body speed is below these (m/s, rad/s).
STILL_SPEED, STILL_TURN = 0.01, 0.05


@dataclass
class Kill:
    """One SIGKILL: times are run times (sim s after the start), speeds from truth."""

    node: str
    at_s: float
    pid: int
    speed_mps: float = math.nan  # the robot's true speed when it was killed
    turn_radps: float = math.nan  # and its true turn rate (absolute)
    stopped_s: float | None = None  # from the kill until the robot stood still (None: it did not)
    back_s: float | None = None  # when the restarted node took part again (None: not by the end)

    def to_json(self) -> dict[str, Any]:
        return {k: (round(v, 3) if isinstance(v, float) and math.isfinite(v) else
                    None if isinstance(v, float) else v) for k, v in asdict(self).items()}


def victims(nodes: dict[str, NodeConfig], observers: Iterable[str]) -> list[str]:
    """The nodes chaos may kill, sorted (the draw must not depend on dict order)."""
    spared = {SIMULATOR, *observers}
    return sorted(name for name in nodes if name not in spared)


def restart_policy(node: NodeConfig, kills: int) -> NodeConfig:
    """`node` with a restart policy that brings it back after each of `kills` SIGKILLs: a
    SIGKILLed process exits non-zero, so "on-failure" restarts it (unless it restarts
    "always" already), and `max_restarts` covers every kill."""
    restart = node.restart if node.restart == "always" else "on-failure"
    return replace(node, restart=restart, max_restarts=max(node.max_restarts, kills))


def kills_in(max_sim_time: float, period: float) -> int:
    """The most kills a run of `max_sim_time` can see."""
    return math.floor(max_sim_time / period) + 1


class Chaos:
    """The kill schedule of one run. `tick` is called often (each few ms of wall time) with
    the run time and the lockstep members (participant ids, `name/incarnation`); it calls
    `kill(name)` (which returns the pid signalled, None if the node was not running) when a
    kill is due. `judge` adds what truth says about each kill once the run is over."""

    def __init__(self, period: float, seed: int, names: list[str], kill: Callable[[str], int | None]) -> None:
        if not period > 0:
            raise ValueError(f"chaos period must be > 0, got {period}")
        if not names:
            raise ValueError("chaos: the group has no node that may be killed")
        self.period, self.names, self._kill = period, list(names), kill
        self.rng = random.Random(seed)
        self.kills: list[Kill] = []
        self._due = period
        self._down: Kill | None = None  # the last victim, until it takes part again
        self._down_ids: set[str] = set()  # its participant ids when it was killed

    def tick(self, t: float, members: set[str]) -> Kill | None:
        """Note who is back by run time `t`; kill a node if one is due. Returns the new kill."""
        down = self._down
        if down is not None:
            if any(m.partition("/")[0] == down.node and m not in self._down_ids for m in members):
                down.back_s, self._down = t, None
            else:
                return None
        if t < self._due:
            return None
        name = self.rng.choice(self.names)
        pid = self._kill(name)
        self._due += self.period
        if pid is None:  # not running (still starting, or failed for good): nothing killed
            return None
        kill = Kill(name, t, pid)
        self.kills.append(kill)
        self._down, self._down_ids = kill, {m for m in members if m.partition("/")[0] == name}
        return kill

    def judge(self, speeds: np.ndarray) -> None:
        """From the robot's true speed (rows: run time, speed m/s, |turn rate| rad/s), each
        kill's speed at the kill and the time until the robot stood still (before the node
        was back: once it is, the robot may move again)."""
        for k in self.kills:
            rows = speeds[speeds[:, 0] >= k.at_s]
            if not len(rows):
                continue
            k.speed_mps, k.turn_radps = float(rows[0, 1]), float(rows[0, 2])
            if k.back_s is not None:
                rows = rows[rows[:, 0] <= k.back_s]
            still = rows[(rows[:, 1] < STILL_SPEED) & (rows[:, 2] < STILL_TURN)]
            k.stopped_s = float(still[0, 0] - k.at_s) if len(still) else None
