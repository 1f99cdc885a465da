"""Bags end to end: a Bug2 run recorded through processes, its counts, played back through
Zenoh into another namespace and into a free-running fusion node, and replayed into the
estimators in lockstep, reproducing what they published."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from omnizen.stack.evaluation.replay import replay_bag
from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner
from omnizen.stack.recording.bag import BagReader
from omnizen.stack.recording.recorder_node import RECORDER_NICE
from omnizen.stack.runtime.supervisor import dies_with_this_process
from omnizen.stack.runtime.transport import TransportConfig, open_session

from .conftest import REPO, Launched, Network

pytestmark = pytest.mark.timeout(400)


def start_recorder(network: Network, ns: str, out: Path, *topics: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-m", "omnizen.stack.cli.main", "bag", "record", "--ns", ns,
                             "-o", str(out), "--json", *topics], env=network.env, cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=dies_with_this_process())
    assert proc.stderr is not None
    deadline = time.monotonic() + 30
    line = ""
    while "recording" not in line and time.monotonic() < deadline:  # its subscriptions are declared
        line = proc.stderr.readline()
        if proc.poll() is not None:
            break
    assert "recording" in line, line + proc.stderr.read()
    return proc


@pytest.fixture
def router(network: Network) -> Iterator[subprocess.Popen[str]]:
    """A router on the test's private endpoint, for CLI processes started after a scenario
    (whose supervisor stopped its own router)."""
    proc = subprocess.Popen([sys.executable, "-m", "omnizen.stack.cli.main", "router", "--listen",
                             network.transport.connect[0]], env=network.env, cwd=REPO, text=True,
                            stderr=subprocess.PIPE, preexec_fn=dies_with_this_process())
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert "listening" in line, line
    yield proc
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def stop_recorder(proc: subprocess.Popen[str]) -> dict:
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def test_a_bug2_run_is_recorded_and_played_back(network: Network, tmp_path: Path, request) -> None:
    bag = tmp_path / "bug2.mcap"
    r = network.cli("scenario", "maze", "--max-sim-time", "60", "--record", str(bag), "--json", timeout=300)
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert result["sim_time_s"] >= 55.0 or result["outcome"] == "reached", r.stderr[-2000:]
    received = result["recording"]["topics"]

    # bag info counts equal what the recorder received, truth and every sensor included
    info = network.cli("bag", "info", str(bag), "--json")
    assert info.returncode == 0, info.stderr
    summary = json.loads(info.stdout)
    assert {t: s["count"] for t, s in summary["topics"].items()} == received
    assert {"sim/truth", "sensors/encoders", "sensors/sonar", "sensors/ir", "cmd/twist", "state/pose",
            "clock"} <= set(received)
    assert received["sensors/encoders"] >= 100 * 55  # 100 Hz of sim time
    assert summary["topics"]["sensors/encoders"]["stamp_rate"] == pytest.approx(100.0, rel=0.01)

    # played back through Zenoh into another namespace, at 20x: every message arrives, unchanged
    request.getfixturevalue("router")
    launch = request.getfixturevalue("launch")
    other = network.ns + "_play"
    rec = start_recorder(network, other, tmp_path / "played.mcap")
    play = network.cli("bag", "play", str(bag), "--ns", other, "--rate", "20", "--delay", "1", timeout=120)
    assert play.returncode == 0, play.stderr
    time.sleep(0.5)
    played = stop_recorder(rec)
    assert played["topics"] == received
    original = [m.data for m in BagReader(bag).messages(["state/pose"])]
    assert [m.data for m in BagReader(tmp_path / "played.mcap").messages(["state/pose"])] == original

    # --clock: a free-running sim-time fusion node runs on the played stamps and publishes the
    # recorded pose again. Which stamps it publishes at depends on when clock ticks arrive
    # (free-running), so most, not all, match. Order across topics is not kept at the node (each
    # subscription delivers on its own thread), so the start pose is played first, on its own.
    fusion_ns = network.ns + "_fusion"
    group: Launched = launch(f"""
        [group]
        name = "fusion_only"
        namespace = "{fusion_ns}"
        use_sim_time = true
        [nodes.fusion]
        class = "omnizen.stack.estimation.fusion_node:FusionNode"
    """, "--ns", fusion_ns)
    group.wait_for(r"started fusion")
    rec = start_recorder(network, fusion_ns, tmp_path / "fused.mcap", "state/pose")
    time.sleep(1.0)
    for topics in (["initialpose"], ["sensors/encoders"]):
        play = network.cli("bag", "play", str(bag), "--ns", fusion_ns, "--rate", "10", "--clock", "--delay", "1",
                           "--topics", *topics, timeout=120)
        assert play.returncode == 0, play.stderr
        if topics == ["initialpose"]:
            group.wait_for("initial pose set", timeout=30)
    time.sleep(1.0)
    stop_recorder(rec)
    recorded = {m.publish_time: m.decode() for m in BagReader(bag).messages(["state/pose"])}
    fused = [m.decode() for m in BagReader(tmp_path / "fused.mcap").messages(["state/pose"])]
    pairs = [(recorded[m.header.stamp], m) for m in fused if m.header.stamp in recorded]
    assert len(pairs) >= 0.5 * len(recorded)
    worst = max(math.dist(a.pose[:2], b.pose[:2]) for a, b in pairs)  # type: ignore[attr-defined]
    assert worst <= 1e-3


def test_replay_into_the_estimators_reproduces_what_they_published(tmp_path: Path) -> None:
    bag = tmp_path / "explore.mcap"
    opts = ScenarioOptions(world="room", behaviour="explore", max_sim_time=30.0, in_process=True,
                           record=str(bag))
    result = ScenarioRunner(opts).run()
    assert result.recording is not None and result.recording["messages"] > 10_000
    replay = replay_bag(bag, out=tmp_path / "replayed.mcap")
    assert replay.nodes == ["fusion", "mapper"]
    assert set(replay.inputs) == {"initialpose", "sensors/encoders", "sensors/ir", "sensors/sonar"}
    pose = replay.topics["state/pose"]
    assert pose.recorded >= 1400 and pose.matched == pose.recorded == pose.replayed
    assert pose.max_position_error_m is not None and pose.max_position_error_m <= 1e-3
    assert pose.identical == pose.recorded  # lockstep: the same inputs in the same order
    grid = replay.topics["map"]
    assert grid.recorded >= 25 and grid.identical == grid.recorded
    assert BagReader(tmp_path / "replayed.mcap").summary().topics["state/pose"].count == pose.replayed
    # a changed parameter changes the output: the replay is a real re-run of the node
    slower = replay_bag(bag, nodes=["fusion"], overrides={"fusion": {"rate": 25.0}})
    assert slower.topics["state/pose"].replayed == pytest.approx(pose.recorded / 2, abs=2)


def test_the_bag_cli_says_what_is_wrong(network: Network, tmp_path: Path) -> None:
    r = network.cli("bag", "info", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "no bag" in r.stderr
    (tmp_path / "junk.mcap").write_bytes(b"junk" * 10)
    r = network.cli("bag", "info", str(tmp_path / "junk.mcap"))
    assert r.returncode == 2 and "not an MCAP file" in r.stderr
    r = network.cli("bag", "record", "-o", str(tmp_path / "new.mcap"), "--duration", "0.1")
    assert r.returncode == 2 and "no Zenoh router reachable" in r.stderr  # a tool needs its router
    router = open_session(TransportConfig(connect=[], listen=network.transport.connect, mode="router").zenoh_config())
    try:
        r = network.cli("bag", "record", "-o", str(tmp_path / "junk.mcap"), "--duration", "0.1")
    finally:
        router.close()
    assert r.returncode == 2 and "exists" in r.stderr
    r = network.cli("bag", "replay", str(tmp_path / "junk.mcap"))
    assert r.returncode == 2


def test_launch_record_keeps_the_group_and_a_complete_file_on_stop(launch, tmp_path: Path) -> None:
    bag = tmp_path / "launched.mcap"
    group = launch("""
        [group]
        name = "sim_alone"
        use_sim_time = true
        [nodes.sim]
        class = "omnizen.sim.sim_node:SimNode"
        params = { world = "room", speed = 4.0 }
    """, "--record", str(bag))
    group.wait_for(r"\[recorder\].*recording")
    group.wait_for(r"\[sim\].*simulator ready")
    pids = group.pids()
    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert os.getpriority(os.PRIO_PROCESS, pids["recorder"]) == min(19, base + RECORDER_NICE)  # yields to the group
    assert os.getpriority(os.PRIO_PROCESS, pids["sim"]) == base
    time.sleep(2.0)
    group.proc.send_signal(signal.SIGTERM)
    assert group.proc.wait(timeout=30) == 0, group.output()[-2000:]
    summary = BagReader(bag).summary()
    assert not summary.cut_short
    assert summary.recorded == {t: s.count for t, s in summary.topics.items()}  # the tally matches
    assert summary.topics["clock"].count > 100 and "sim/truth" in summary.topics
    assert json.loads(summary.metadata["group"]["json"])["nodes"]["sim"]["params"]["world"] == "room"
