"""The runtime with real processes: supervisor, restarts, liveliness, shutdown, CLI, sim time."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.introspect import open_session
from omnizen.stack.runtime.lifecycle import SHUTDOWN_DEADLINE_S, SUPERVISOR_PID_ENV
from omnizen.stack.runtime.node import node_token_key, topic_key
from omnizen.stack.runtime.transport import tcp_endpoint_open

from .conftest import REPO, pid_alive, process_state, wait_until_it_handles

pytestmark = pytest.mark.timeout(120)

RELAY_GROUP = """
[group]
name = "relays"
[nodes.relay]
class = "tests.nodes:Relay"
restart = "on-failure"
backoff = 0.2
params = { gain = 2.0 }
[nodes.relay2]
class = "tests.nodes:Relay"
after = ["relay"]
params = { heartbeat_topic = "test/hb2" }
"""


class Collector:
    """Subscribes to a topic in this test process and keeps decoded messages."""

    def __init__(self, session: zenoh.Session, ns: str, topic: str) -> None:
        self.items: list[msgs.Message] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(topic_key(ns, topic), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.items.append(msgs.decode(sample.payload.to_bytes()))
            self.cond.notify_all()

    def wait(self, pred, timeout: float = 10.0) -> bool:  # noqa: ANN001
        with self.cond:
            return self.cond.wait_for(lambda: pred(self.items), timeout)


class Liveliness:
    def __init__(self, session: zenoh.Session, ns: str) -> None:
        self.events: list[tuple[str, str]] = []
        self.cond = threading.Condition()
        self.prefix = node_token_key(ns, "")
        self.sub = session.liveliness().declare_subscriber(self.prefix + "*", self._on, history=True)

    def _on(self, sample: zenoh.Sample) -> None:
        with self.cond:
            kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            self.events.append((kind, str(sample.key_expr)[len(self.prefix):]))
            self.cond.notify_all()

    def wait(self, event: tuple[str, str], after: int = 0, timeout: float = 15.0) -> int:
        with self.cond:
            ok = self.cond.wait_for(lambda: event in self.events[after:], timeout)
            assert ok, f"never saw {event}; saw {self.events}"
            return self.events.index(event, after)


def test_group_exchanges_messages_and_restarts_a_killed_node(network, launch) -> None:
    group = launch(RELAY_GROUP)
    with open_session(network.transport) as s:
        live = Liveliness(s, network.ns)
        live.wait(("alive", "relay"))
        live.wait(("alive", "relay2"))
        odom = Collector(s, network.ns, "odom/wheel")
        pub = s.declare_publisher(topic_key(network.ns, "cmd/twist"))

        def relayed() -> bool:
            pub.put(msgs.Twist(vx=0.25).encode())
            return odom.wait(lambda items: any(abs(m.pose[0] - 0.5) < 1e-12 for m in items), 0.3)

        assert any(relayed() for _ in range(30)), "relay (gain 2) never answered a twist"

        pid = group.pids()["relay"]
        os.kill(pid, signal.SIGKILL)
        gone = live.wait(("gone", "relay"))
        live.wait(("alive", "relay"), after=gone + 1)
        assert group.pids()["relay"] != pid
        odom.items.clear()
        assert any(relayed() for _ in range(30)), "the restarted relay does not relay"
    assert "restarting relay" in group.output()


def test_sigterm_stops_every_child_within_the_grace_period(network, launch) -> None:
    group = launch(RELAY_GROUP)
    group.wait_for(r"started relay2")
    with open_session(network.transport) as s:
        Liveliness(s, network.ns).wait(("alive", "relay2"))
    pids = group.pids()
    t0 = time.monotonic()
    group.proc.send_signal(signal.SIGTERM)
    group.proc.wait(timeout=10)
    elapsed = time.monotonic() - t0
    assert not [p for p in pids.values() if pid_alive(p)]
    assert elapsed < 2 + 2.0  # --grace 2, plus the router
    assert group.proc.returncode == 0


def test_children_die_even_if_the_supervisor_is_killed(network, launch) -> None:
    group = launch(RELAY_GROUP)
    group.wait_for(r"started relay2")
    pids = group.pids()
    group.proc.kill()
    group.proc.wait()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(pid_alive(p) for p in pids.values()):
        time.sleep(0.05)
    assert not {name: process_state(p) for name, p in pids.items() if pid_alive(p)}


def test_a_node_whose_shutdown_hangs_is_ended_by_its_deadline(network, launch) -> None:
    group = launch("""
        [group]
        name = "hangs"
        [nodes.stubborn]
        class = "tests.nodes:HangsOnShutdown"
    """)
    group.wait_for(r"started stubborn")
    pid = group.pids()["stubborn"]
    wait_until_it_handles(pid, signal.SIGTERM)  # its token is up before its handlers are
    group.proc.kill()  # no supervisor left to escalate: the node gets SIGTERM and hangs
    group.proc.wait()
    t0 = time.monotonic()
    while time.monotonic() - t0 < SHUTDOWN_DEADLINE_S + 5 and pid_alive(pid):
        time.sleep(0.05)
    assert not pid_alive(pid), process_state(pid)
    assert time.monotonic() - t0 > SHUTDOWN_DEADLINE_S - 1  # it did hang, until its deadline



@pytest.mark.parametrize(("node", "hangs"), [("Relay", False), ("HangsOnShutdown", True)])
def test_a_burst_of_signals_ends_a_node_on_time(network, node: str, hangs: bool) -> None:
    # Several signals at once (a death signal, a supervisor's SIGTERM, a user's Ctrl-C) run the
    # handler inside itself: it must neither deadlock nor skip the deadline. A clean node ends
    # at once (the signals still in flight may land after Python restored their defaults); a
    # hung one by its deadline.
    router = subprocess.Popen([sys.executable, "-m", "omnizen.stack.runtime.router", "--listen", *network.transport.connect],
                              env=network.env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    proc = subprocess.Popen([sys.executable, "-m", "omnizen.stack.runtime.noderun", f"tests.nodes:{node}",
                             "--name", "burst", "--ns", network.ns],
                            env=network.env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with open_session(network.transport) as s:
            Liveliness(s, network.ns).wait(("alive", "burst"))
        wait_until_it_handles(proc.pid, signal.SIGTERM)  # then SIGINT's handler is ours too
        t0 = time.monotonic()
        with contextlib.suppress(ProcessLookupError):
            for i in range(400):
                proc.send_signal(signal.SIGTERM if i % 2 else signal.SIGINT)
        proc.wait(timeout=SHUTDOWN_DEADLINE_S + 5)
        took = time.monotonic() - t0
        if hangs:
            assert proc.returncode == -signal.SIGALRM
            assert SHUTDOWN_DEADLINE_S - 1 < took < SHUTDOWN_DEADLINE_S + 1.5
        else:
            assert proc.returncode in (0, -signal.SIGTERM, -signal.SIGINT)
            assert took < SHUTDOWN_DEADLINE_S - 1
    finally:
        for p in (proc, router):
            if p.poll() is None:
                p.kill()
            p.wait(10)


def assert_gone_once_its_shell_dies(shell: subprocess.Popen[str], pid: int, within: float = 5.0) -> None:
    """Kill the shell standing in for a supervisor; the process `pid` it started must end by itself."""
    shell.kill()
    shell.wait()
    t0 = time.monotonic()
    while time.monotonic() - t0 < within and pid_alive(pid):
        time.sleep(0.05)
    assert not pid_alive(pid), process_state(pid)

def test_a_node_shuts_down_when_its_supervisor_is_gone_even_without_a_death_signal(network) -> None:
    # A shell stands in for a supervisor whose death signal was lost: it sets no
    # PR_SET_PDEATHSIG, so killing it sends the node nothing.
    router = subprocess.Popen([sys.executable, "-m", "omnizen.stack.runtime.router", "--listen", *network.transport.connect],
                              env=network.env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    shell = subprocess.Popen(
        ["sh", "-c", f'{SUPERVISOR_PID_ENV}=$$ "$0" -m omnizen.stack.runtime.noderun tests.nodes:Relay --ns {network.ns} '
                     '& echo $!; wait', sys.executable],
        env=network.env, cwd=REPO, stdout=subprocess.PIPE, text=True,
    )
    pid: int | None = None
    try:
        assert shell.stdout is not None
        pid = int(shell.stdout.readline())
        with open_session(network.transport) as s:
            Liveliness(s, network.ns).wait(("alive", "relay"))
        assert_gone_once_its_shell_dies(shell, pid)
    finally:
        if pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        router.terminate()
        router.wait(10)


def test_a_router_shuts_down_when_its_supervisor_is_gone_even_without_a_death_signal(network) -> None:
    # As for a node above: a shell stands in for a supervisor whose death signal was lost
    # (it landed between fork and exec), so killing it sends the router nothing.
    shell = subprocess.Popen(
        ["sh", "-c", f'{SUPERVISOR_PID_ENV}=$$ "$0" -m omnizen.stack.runtime.router --listen {network.transport.connect[0]} '
                     '& echo $!; wait', sys.executable],
        env=network.env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    pid: int | None = None
    try:
        assert shell.stdout is not None
        pid = int(shell.stdout.readline())
        t0 = time.monotonic()
        while not tcp_endpoint_open(network.transport.connect[0]):
            assert time.monotonic() - t0 < 20 and pid_alive(pid), "the router never listened"
            time.sleep(0.05)
        assert_gone_once_its_shell_dies(shell, pid)
    finally:
        if pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


# The router's session.close() never returns: what a router stuck in its shutdown does.
HANGING_CLOSE_ROUTER = """
import sys, time
import omnizen.stack.runtime.router as router

class HangingClose:
    def __init__(self, session):
        self.info = session.info
    def close(self):
        while True:
            time.sleep(1)

real_open = router.open_session
router.open_session = lambda config: HangingClose(real_open(config))
sys.exit(router.main(sys.argv[1:]))
"""


def test_a_router_whose_shutdown_hangs_is_ended_by_the_kernel_deadline(network) -> None:
    # Its signal handlers only ask the main thread to stop: once that thread is stuck, every
    # later SIGTERM or SIGINT is a no-op. SIGALRM's default action ends it all the same.
    proc = subprocess.Popen([sys.executable, "-c", HANGING_CLOSE_ROUTER, "--listen", *network.transport.connect],
                            env=network.env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        assert "listening on" in proc.stderr.readline()
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=SHUTDOWN_DEADLINE_S + 5)
        assert proc.returncode == -signal.SIGALRM
        assert time.monotonic() - t0 > SHUTDOWN_DEADLINE_S - 1  # it did hang, until its deadline
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_required_node_that_fails_for_good_takes_the_group_down(launch) -> None:
    group = launch("""
        [nodes.ok]
        class = "tests.nodes:Relay"
        [nodes.broken]
        class = "tests.nodes:Relay"
        required = true
        restart = "on-failure"
        max_restarts = 1
        backoff = 0.1
        params = { no_such_param = 1 }
        """)
    group.proc.wait(timeout=60)
    assert group.proc.returncode != 0
    out = group.output()
    assert "unknown parameter(s) ['no_such_param']" in out
    assert "required node broken failed for good" in out


def test_a_broken_config_names_file_key_and_expectation(network, tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[nodes.a]\nclass = "tests.nodes:Relay"\nrestart = "sometimes"\n')
    r = network.cli("launch", str(bad))
    assert r.returncode == 2
    assert f"{bad}: nodes.a.restart = 'sometimes': expected one of" in r.stderr


def test_cli_lists_echoes_measures_and_publishes(network, launch) -> None:
    launch(RELAY_GROUP)
    with open_session(network.transport) as s:
        Liveliness(s, network.ns).wait(("alive", "relay2"))
    nodes = network.cli("node", "list")
    assert nodes.stdout.split() == ["relay", "relay2"]
    topics = network.cli("topic", "list").stdout
    assert "odom/wheel" in topics and "Odometry" in topics and "relay,relay2" in topics

    echo = network.cli("topic", "echo", "test/heartbeat", "--once", "--json", "--timeout", "10")
    beat = json.loads(echo.stdout)
    assert beat["topic"] == "test/heartbeat" and beat["type"] == "Clock"

    hz = network.cli("topic", "hz", "test/hb2", "--duration", "2.5")
    rate = float(hz.stdout.strip().splitlines()[-1].split()[1])
    assert 8.0 < rate < 12.0  # the relay beats at 10 Hz of wall time

    listener = subprocess.Popen(
        [sys.executable, "-m", "omnizen.stack.cli.main", "topic", "echo", "odom/wheel", "--count", "1",
         "--json", "--timeout", "20"], env=network.env, cwd=REPO, stdout=subprocess.PIPE, text=True,
    )
    time.sleep(1.5)
    pub = network.cli("topic", "pub", "cmd/twist", '{"vx": 0.5}', "--rate", "10", "--count", "20")
    assert pub.returncode == 0, pub.stderr
    out, _ = listener.communicate(timeout=20)
    assert json.loads(out)["pose"][0] in (0.5, 1.0)  # relayed by the gain-1 or the gain-2 relay

    bad = network.cli("topic", "pub", "cmd/twist", '{"vz": 1}')
    assert bad.returncode == 2 and "unknown field" in bad.stderr
    unknown = network.cli("topic", "pub", "no/such/topic", "{}")
    assert unknown.returncode == 2 and "unknown topic" in unknown.stderr


def test_malformed_payloads_are_dropped_and_the_node_keeps_working(network, launch) -> None:
    group = launch(RELAY_GROUP)
    with open_session(network.transport) as s:
        Liveliness(s, network.ns).wait(("alive", "relay2"))
        odom = Collector(s, network.ns, "odom/wheel")
        pub = s.declare_publisher(topic_key(network.ns, "cmd/twist"))
        time.sleep(0.5)
        for junk in (b"", b"\xff\x00garbage", msgs.Clock(time=1).encode(), b"\x81\xa4type\xa5Twist"):
            pub.put(junk)
        pub.put(msgs.Twist(vx=1.0).encode())
        assert odom.wait(lambda items: any(m.pose[0] == 2.0 for m in items))
    group.wait_for(r"dropped invalid message topic=cmd/twist")
    assert group.proc.poll() is None


def test_timers_follow_sim_time(network, launch) -> None:
    """Under a clock running 10x faster than wall time, a 10 Hz timer beats at ~100 Hz wall."""
    group = launch("""
        [group]
        use_sim_time = true
        [nodes.relay]
        class = "tests.nodes:Relay"
        """)
    with open_session(network.transport) as s:
        Liveliness(s, network.ns).wait(("alive", "relay"))
        beats = Collector(s, network.ns, "test/heartbeat")
        clock = s.declare_publisher(topic_key(network.ns, "clock"))
        time.sleep(0.5)
        assert not beats.items, "a sim-time node must stand still before the first clock tick"
        sim_t, t0 = 0.0, time.monotonic()
        while time.monotonic() - t0 < 2.0:
            sim_t += 0.01
            clock.put(msgs.Clock(time=sim_t).encode())
            time.sleep(0.001)
        wall = time.monotonic() - t0
    stamps = [m.time for m in beats.items]
    speedup = sim_t / wall
    expected = speedup * wall * 10  # 10 Hz of sim time
    assert speedup > 3
    assert 0.8 * expected < len(stamps) <= expected + 2
    assert all(0 < s <= sim_t for s in stamps)
    assert group.proc.poll() is None
