"""The executor contract with inline dispatch: callbacks never overlap, keep arrival order,
and run only while the executor is idle in `spin()` (never before it, never during a timer).

Two nodes in this process, peer to peer on a private loopback port (no router, no scouting).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def pair() -> Iterator[tuple[Node, Node]]:
    """(sender, receiver) joined directly: the receiver listens, the sender connects."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"disp{time.monotonic_ns() % 10**9}"
    receiver = Node("receiver", ns=ns, transport=TransportConfig(connect=[], listen=[endpoint]))
    sender = Node("sender", ns=ns, transport=TransportConfig(connect=[endpoint]))
    try:
        yield sender, receiver
    finally:
        sender.close()
        receiver.close()


def spin_in_thread(node: Node) -> threading.Thread:
    thread = threading.Thread(target=node.spin, daemon=True)
    thread.start()
    return thread


def stop(node: Node, thread: threading.Thread) -> None:
    node.request_shutdown()
    thread.join(5)
    assert not thread.is_alive()


def wait_until(pred, timeout: float = 10.0) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def twist(i: int) -> msgs.Twist:
    return msgs.Twist(vx=float(i))


def connect(sender: Node, receiver: Node, topic: str, seen: list[float]) -> None:
    """Publish until the receiver's subscription sees a first message (routes are up)."""
    pub = sender.publisher(topic, msgs.Twist)
    assert wait_until(lambda: (pub.publish(twist(-1)), bool(seen))[1], 10.0), "no route between the nodes"


def test_callbacks_never_overlap_and_keep_order(pair: tuple[Node, Node]) -> None:
    sender, receiver = pair
    active = 0
    overlaps = 0
    seen: dict[str, list[float]] = {"a": [], "b": []}
    threads: set[int] = set()

    def make(topic: str):  # noqa: ANN202
        def on(msg: msgs.Twist) -> None:
            nonlocal active, overlaps
            active += 1
            overlaps += active > 1
            threads.add(threading.get_ident())
            time.sleep(0.0005)  # long enough for the other topic's samples to collide
            seen[topic].append(msg.vx)
            active -= 1
        return on

    receiver.subscribe("test/a", make("a"), msgs.Twist)
    receiver.subscribe("test/b", make("b"), msgs.Twist)
    thread = spin_in_thread(receiver)
    try:
        connect(sender, receiver, "test/a", seen["a"])
        connect(sender, receiver, "test/b", seen["b"])
        pubs = {t: sender.publisher(f"test/{t}", msgs.Twist) for t in "ab"}
        n = 300
        for i in range(n):
            pubs["a"].publish(twist(i))
            pubs["b"].publish(twist(i))
            if i % 20 == 0:
                time.sleep(0.002)
        assert wait_until(lambda: all(v and v[-1] == n - 1 for v in seen.values()))
    finally:
        stop(receiver, thread)
    assert overlaps == 0
    for values in seen.values():
        got = [v for v in values if v >= 0]
        assert got == sorted(got), "callbacks of one topic ran out of arrival order"
        assert len(got) == n
    assert len(threads) >= 1


def test_nothing_runs_before_spin_and_everything_runs_after(pair: tuple[Node, Node]) -> None:
    sender, receiver = pair
    seen: list[float] = []
    receiver.subscribe("test/a", lambda m: seen.append(m.vx), msgs.Twist)
    pub = sender.publisher("test/a", msgs.Twist)
    # Receiver not spinning: samples must be queued, not run on the Zenoh thread.
    assert wait_until(lambda: (pub.publish(twist(1)), receiver.stats.received > 0)[1])
    time.sleep(0.2)
    assert seen == []
    queued = receiver.stats.received
    receiver.spin_once(0.2)
    assert len(seen) == queued and set(seen) == {1.0}


def test_idle_executor_runs_callbacks_on_the_receiving_thread_but_timers_on_its_own(
    pair: tuple[Node, Node],
) -> None:
    sender, receiver = pair
    where: dict[str, set[int]] = {"sub": set(), "timer": set()}
    in_timer = threading.Event()
    overlap = threading.Event()
    seen: list[float] = []

    def on_tick() -> None:
        where["timer"].add(threading.get_ident())
        in_timer.set()
        time.sleep(0.02)
        in_timer.clear()

    def on_msg(msg: msgs.Twist) -> None:
        where["sub"].add(threading.get_ident())
        if in_timer.is_set():
            overlap.set()
        seen.append(msg.vx)

    receiver.subscribe("test/a", on_msg, msgs.Twist)
    receiver.timer(0.05, on_tick)
    thread = spin_in_thread(receiver)
    try:
        connect(sender, receiver, "test/a", seen)
        pub = sender.publisher("test/a", msgs.Twist)
        for i in range(200):
            pub.publish(twist(i))
            time.sleep(0.002)
        assert wait_until(lambda: seen and seen[-1] == 199)
    finally:
        stop(receiver, thread)
    assert where["timer"] == {thread.ident}
    assert not overlap.is_set(), "a subscription callback ran while a timer was running"
    # Idle executor: at least some samples ran straight on the Zenoh callback thread.
    assert where["sub"] - {thread.ident}


def test_call_soon_from_another_thread_runs_on_the_executor(pair: tuple[Node, Node]) -> None:
    _, receiver = pair
    ran_on: list[int] = []
    thread = spin_in_thread(receiver)
    try:
        time.sleep(0.05)  # executor now idle, waiting
        threading.Thread(target=lambda: receiver.call_soon(lambda: ran_on.append(threading.get_ident()))).start()
        assert wait_until(lambda: bool(ran_on), 5.0)
    finally:
        stop(receiver, thread)
    assert ran_on == [thread.ident]
