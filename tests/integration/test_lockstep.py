"""Lockstep through processes: the same seed gives the same run as in one process, on a loaded
machine too; a node that dies does not freeze the group, and it rejoins when restarted."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import pytest

from omnizen.stack.runtime.supervisor import dies_with_this_process

from .conftest import Launched, Network

pytestmark = pytest.mark.timeout(300)


@pytest.fixture
def cpu_hog() -> Iterator[None]:
    """A CPU-bound process beside the run (the machine has two cores)."""
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=dies_with_this_process())
    try:
        yield
    finally:
        hog.kill()
        hog.wait()


def scenario(network: Network, *args: str) -> dict:
    r = network.cli("scenario", *args, "--json", timeout=280)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert lines, f"no JSON result; stderr:\n{r.stderr[-3000:]}"
    return json.loads(lines[-1])


def test_one_seed_one_run_in_process_and_through_processes_beside_a_cpu_hog(network: Network, cpu_hog: None) -> None:
    args = ("maze", "--behaviour", "bug2", "--seed", "3", "--max-sim-time", "25")
    through = scenario(network, *args)
    inside = scenario(network, *args, "--in-process")
    print(json.dumps(through), json.dumps(inside), sep="\n")
    assert through["lockstep"] and not through["in_process"] and inside["in_process"]
    assert through["outcome"] == inside["outcome"]
    assert abs(through["path_length_m"] - inside["path_length_m"]) <= 0.001
    assert abs(through["sim_time_s"] - inside["sim_time_s"]) <= 0.05
    assert through["collisions"] == inside["collisions"]
    assert through["hit_points"] == inside["hit_points"]  # the same decisions, bit for bit
    assert through["path_length_m"] > 2.0  # the robot did drive


LOCKSTEP_GROUP = """
[group]
name = "ls"
use_sim_time = true
[nodes.sim]
class = "omnizen.sim.sim_node:SimNode"
restart = "never"
[nodes.sim.params]
world = "room"
speed = 4.0
lockstep_timeout = 2.0
[nodes.kinematics]
class = "omnizen.stack.motion.kinematics_node:KinematicsNode"
after = ["sim"]
restart = "on-failure"
backoff = 0.5
"""


def sim_time(network: Network) -> float:
    r = network.cli("topic", "echo", "clock", "--once", "--json", timeout=20)
    return float(json.loads(r.stdout.strip().splitlines()[-1])["time"])


def test_a_killed_node_is_left_out_then_rejoins_and_sim_time_goes_on(
        network: Network, launch: Callable[..., Launched]) -> None:
    group = launch(LOCKSTEP_GROUP, "--lockstep")
    group.wait_for(r"lockstep: node joined node=kinematics", timeout=60)
    t0 = sim_time(network)
    os.kill(group.pids()["kinematics"], signal.SIGKILL)
    group.wait_for(r"lockstep: node gone.*node=kinematics", timeout=20)
    t1 = sim_time(network)
    assert t1 > t0  # the steps went on without it
    deadline = time.monotonic() + 30
    while len(re.findall(r"lockstep: node joined node=kinematics", group.output())) < 2:
        assert time.monotonic() < deadline, group.output()[-3000:]
        time.sleep(0.2)
    assert sim_time(network) > t1
