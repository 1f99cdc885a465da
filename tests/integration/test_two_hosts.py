"""The robot and an operator's laptop as two hosts (network namespaces joined by a veth pair),
both on mutual TLS: the robot host runs sim, kinematics, fusion and bug2 (configs/bug2.toml),
the operator host the CLI. Data flows both ways; a session without a certificate on the
operator host gets nothing and moves nothing; from the machine itself nothing reaches the robot."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from omnizen.stack.runtime.keys import init_keys
from omnizen.stack.runtime.supervisor import dies_with_this_process
from tests.integration.conftest import REPO, Launched
from tests.integration.netns import Host, NetnsUnavailable, TwoHosts

PORT = 7447  # each namespace has its own ports: the default is free there


@pytest.fixture
def hosts() -> Iterator[TwoHosts]:
    try:
        made = TwoHosts.make()
    except NetnsUnavailable as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the two-host test: {exc}")
        pytest.skip(f"two hosts need network namespaces: {exc}")
    yield made
    made.close()


def _omnizen(host: Host, *args: str, ns: str, timeout: float = 40.0) -> subprocess.CompletedProcess[str]:
    """`omnizen ARGS` on a host, as the operator would type it."""
    env = {**os.environ, "OMNIZEN_NS": ns, "PYTHONUNBUFFERED": "1"}
    for var in ("OMNIZEN_CONNECT", "OMNIZEN_LISTEN", "OMNIZEN_SECURITY", "OMNIZEN_IDENTITY"):
        env.pop(var, None)
    return subprocess.run(host.command(sys.executable, "-m", "omnizen.stack.cli.main", *args), env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_robot_and_operator_on_two_hosts_over_mutual_tls(hosts: TwoHosts, tmp_path: Path) -> None:
    robot, operator = hosts.robot, hosts.operator
    router = f"tcp/{robot.address}:{PORT}"
    keys = init_keys(tmp_path / "keys", hosts=(robot.address, operator.address)).folder
    ns = "twohosts"
    log = tmp_path / "robot.log"
    env = {**os.environ, "OMNIZEN_NS": ns, "OMNIZEN_CONNECT": router, "PYTHONUNBUFFERED": "1"}
    env.pop("OMNIZEN_LISTEN", None)
    proc = subprocess.Popen(
        robot.command(sys.executable, "-m", "omnizen.stack.cli.main", "launch", str(REPO / "configs/bug2.toml"),
                      "--secure", str(keys), "--grace", "2", "-p", "sim.world=empty"),
        env=env, cwd=REPO, stdout=log.open("w"), stderr=subprocess.STDOUT, text=True,
        preexec_fn=dies_with_this_process())
    group = Launched(proc, log)
    try:
        group.wait_for(r"started bug2", timeout=60)
        group.wait_for(rf"listening on tls/{re.escape(robot.address)}:{PORT} \(mutual TLS")
        op = ("--secure", str(keys), "--connect", router)
        # the link is the namespaces' own: from the machine itself, even the operator's identity
        # reaches no robot (its routes do not lead into the namespaces)
        outside = subprocess.run([sys.executable, "-m", "omnizen.stack.cli.main", "topic", "echo", "sim/truth",
                                  "--once", "--timeout", "3", "--ns", ns, *op], cwd=REPO, capture_output=True,
                                 text=True, timeout=40)
        assert outside.returncode != 0 and "sim/truth" not in outside.stdout, outside.stdout
        truth = _omnizen(operator, "topic", "echo", "sim/truth", "--once", "--json", "--timeout", "20", *op, ns=ns)
        assert truth.returncode == 0, truth.stderr + group.output()[-2000:]
        start = json.loads(truth.stdout)["pose"]

        # no certificate, on the operator's host: nothing in, nothing out
        plain = _omnizen(operator, "topic", "echo", "sim/truth", "--once", "--timeout", "3", "--connect", router, ns=ns)
        assert plain.returncode != 0 and "sim/truth" not in plain.stdout, plain.stdout
        _omnizen(operator, "topic", "pub", "cmd/twist", '{"vx": 0.3}', "--rate", "20", "--count", "40",
                 "--connect", router, ns=ns)
        still = json.loads(_omnizen(operator, "topic", "echo", "sim/truth", "--once", "--json", *op, ns=ns).stdout)
        assert math.dist(start[:2], still["pose"][:2]) < 1e-3

        # the operator's goal reaches bug2 on the robot host, and the robot drives towards it
        goal = {"x": start[0] + 1.0, "y": start[1]}
        sent = _omnizen(operator, "topic", "pub", "goal", json.dumps(goal), *op, ns=ns)
        assert sent.returncode == 0, sent.stderr
        moved = 0.0
        deadline = time.monotonic() + 40
        while moved < 0.3 and time.monotonic() < deadline:
            now = _omnizen(operator, "topic", "echo", "sim/truth", "--once", "--json", *op, ns=ns)
            moved = math.dist(start[:2], json.loads(now.stdout)["pose"][:2])
        assert moved >= 0.3, group.output()[-3000:]
    finally:
        group.stop()
