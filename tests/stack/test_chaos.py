"""Chaos for scenario runs: the seeded kill schedule, who may die, their restart policy, what
truth says of each kill, and the supervisor's backoff for a node that is killed now and then."""

from __future__ import annotations

import io
import subprocess
import sys
import time

import numpy as np
import pytest

from omnizen.stack.evaluation.chaos import Chaos, kills_in, restart_policy, victims
from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import GroupConfig, NodeConfig
from omnizen.stack.runtime.supervisor import HEALTHY_RUN_S, Child, Supervisor


class Victims:
    """Stands in for the supervisor: records kills, gives pids."""

    def __init__(self) -> None:
        self.killed: list[str] = []

    def kill(self, name: str) -> int | None:
        self.killed.append(name)
        return 1000 + len(self.killed)


def run_schedule(seed: int, back_after: float = 1.0, until: float = 100.0) -> Victims:
    """Tick every 0.05 s of run time; each victim takes part again `back_after` s after its kill."""
    v = Victims()
    chaos = Chaos(20.0, seed, ["bug2", "fusion", "kinematics"], v.kill)
    members = {"bug2/a", "fusion/a", "kinematics/a"}
    incarnation = 0
    for t in np.arange(0.0, until, 0.05):
        for k in chaos.kills:
            if k.back_s is None and t >= k.at_s + back_after:
                incarnation += 1
                members = {m for m in members if not m.startswith(k.node + "/")} | {f"{k.node}/{incarnation}"}
        chaos.tick(float(t), members)
    return v


def test_one_seed_kills_the_same_nodes_at_the_same_times_and_another_seed_others() -> None:
    assert run_schedule(0).killed == run_schedule(0).killed
    draws = {tuple(run_schedule(seed).killed) for seed in range(6)}
    assert len(draws) > 1
    assert len(run_schedule(0).killed) == 4  # at 20, 40, 60, 80 s


def test_a_kill_waits_while_the_last_victim_is_not_back() -> None:
    v = Victims()
    chaos = Chaos(5.0, 0, ["fusion"], v.kill)
    chaos.tick(5.0, {"fusion/a"})
    assert v.killed == ["fusion"]
    chaos.tick(10.0, {"fusion/a"})  # its old incarnation still listed: not back yet
    chaos.tick(12.0, set())
    assert v.killed == ["fusion"]
    chaos.tick(12.5, {"fusion/b"})  # back, and a kill is overdue: now
    assert v.killed == ["fusion", "fusion"]
    assert chaos.kills[0].back_s == 12.5 and chaos.kills[1].at_s == 12.5


def test_judge_takes_the_time_until_the_robot_stands_still_from_truth() -> None:
    chaos = Chaos(5.0, 0, ["kinematics"], Victims().kill)
    chaos.tick(5.0, {"kinematics/a"})
    t = np.arange(0.0, 10.0, 0.01)
    speed = np.where(t < 5.6, 0.3, 0.0)  # it stood still 0.6 s after the kill
    chaos.tick(8.0, {"kinematics/b"})
    chaos.judge(np.c_[t, speed, np.zeros_like(t)])
    k = chaos.kills[0]
    assert k.speed_mps == pytest.approx(0.3) and k.stopped_s == pytest.approx(0.6, abs=0.011)
    assert k.back_s == 8.0


def test_victims_spare_the_simulator_and_observers_and_survive_every_kill() -> None:
    nodes = {n: NodeConfig(n, "x:Y", None, {}) for n in ("sim", "kinematics", "fusion", "viz")}
    assert victims(nodes, {"viz"}) == ["fusion", "kinematics"]
    policy = restart_policy(NodeConfig("fusion", "x:Y", None, {}, restart="never", max_restarts=2), kills_in(600, 20))
    assert policy.restart == "on-failure" and policy.max_restarts == 31


def test_chaos_options_that_cannot_work_are_refused_clearly() -> None:
    with pytest.raises(ConfigError, match="through processes"):
        ScenarioRunner(ScenarioOptions(world="maze", chaos=20.0, in_process=True))
    with pytest.raises(ConfigError, match="not a node chaos may kill"):
        ScenarioRunner(ScenarioOptions(world="maze", chaos=20.0, chaos_nodes=("sim",)))
    runner = ScenarioRunner(ScenarioOptions(world="maze", chaos=20.0))
    assert runner.chaos_victims == ["bug2", "fusion", "kinematics"]
    assert all(runner.group.nodes[n].restart == "on-failure" and runner.group.nodes[n].max_restarts >= 31
               for n in runner.chaos_victims)


def exited(code: int) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen([sys.executable, "-c", f"raise SystemExit({code})"])
    proc.wait()
    return proc


def test_the_backoff_starts_again_after_a_healthy_run_and_doubles_in_a_crash_loop() -> None:
    cfg = NodeConfig("n", "x:Y", None, {}, restart="on-failure", max_restarts=10, backoff=0.5)
    sup = Supervisor(GroupConfig("g", "ns", False, "none", {"n": cfg}, "test"), out=io.StringIO())
    child = sup.children["n"] = Child(cfg, "")
    delays = []
    for healthy in (False, False, True, False):
        child.proc = exited(1)
        now = time.monotonic()
        child.started_at = now - (HEALTHY_RUN_S + 1 if healthy else 0.1)
        assert sup.poll()
        delays.append(round(child.next_start - now, 1))
        child.next_start = 0.0
    assert delays == [0.5, 1.0, 0.5, 1.0]
    assert sup.restarts == 4
