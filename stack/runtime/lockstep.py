"""Lockstep sim time: the simulator advances only once every node has finished what a step caused.

The protocol is a bulk-synchronous one, run by the simulator (the coordinator) over the
node's own bus, so it works the same through processes (Zenoh) and in one process (the
in-memory bus):

1. The simulator steps physics by one chunk and publishes that step's readings.
2. **Rounds.** The coordinator knows, from every node's reports, which messages each node has
   published (per topic, the publisher's last header seq) and which each node has been given.
   Each node with new messages on a topic it subscribes to, or a timer due by the step's time
   t, gets a *go* naming the messages it must handle (topic, publisher, seq). It waits until
   they have all arrived, handles them in a canonical order (stamp, topic, publisher, seq),
   fires its due timers, and sends a *report* with what it published meanwhile. What nodes
   publish in round r is handled in round r + 1. When a round leaves no node anything new,
   the step is complete and the simulator applies the last wheel command and steps again.
3. Every hop of a chain (sensors → kinematics → fusion → behaviour → kinematics → wheels) is
   handled within the step that caused it: lockstep adds no sim-time latency to a message.
   A message published in a round is never handled in that same round, so a node's input
   for a round does not depend on which other node finished first: one seed, one run.

Liveness: a node that does not report within `timeout` wall seconds, or whose liveliness
token goes, is left out with one log line, and the step goes on; it rejoins when it next
reports (a restart by the supervisor says hello). A node whose expected messages do not
arrive within `timeout` handles what it has, and says which were missing.

Membership: every lockstep node holds a token `{ns}/@lockstep/peer/<name>/<incarnation>` and
says hello (its subscriptions and its publishers' seqs) when it starts. The coordinator
admits newcomers between steps; what was published before a node was admitted is handled if
it arrived, and not waited for.

Messages from outside the lockstep group (a CLI, teleop) carry no lockstep attachment; a node
handles them in the next round it runs. A lockstep node that publishes outside a round (the
scenario runner's goal) reports it at once, and the coordinator hands it on in the next round.
"""

from __future__ import annotations

import math
import os
import threading
import time
import uuid
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgpack

from omnizen.stack.runtime.bus import Bus, BusPublisher

DEFAULT_TIMEOUT = 10.0  # wall s a node may take for one round before the step goes on without it
# A timer due within this of now is due: periods add up in floating point (0.1 + 0.05 > 0.15).
TIMER_SLACK = 1e-9
MAX_ROUNDS = 200  # per step: a feedback loop with no delay in it must not spin for ever
# A folder: each node writes there what it handled in each round (<name>.trace), to compare runs.
TRACE_ENV = "OMNIZEN_LOCKSTEP_TRACE"

# (topic, publisher id) -> the publisher's header seq on that topic
Key = tuple[str, str]


def peer_prefix(ns: str) -> str:
    return f"{ns}/@lockstep/peer/"


def go_key(ns: str, pid: str) -> str:
    return f"{ns}/@lockstep/go/{pid}"


def member_prefix(ns: str) -> str:
    """The coordinator's tokens `{ns}/@lockstep/member/<name>/<incarnation>`: who takes part."""
    return f"{ns}/@lockstep/member/"


def report_key(ns: str, pid: str) -> str:
    return f"{ns}/@lockstep/report/{pid}"


def new_participant_id(name: str) -> str:
    """`name/incarnation`: a restarted node is a new participant."""
    return f"{name}/{os.getpid():x}{uuid.uuid4().hex[:6]}"


@dataclass
class Go:
    """What one node must do in one round."""

    step: int
    round: int
    time: float
    expect: list[tuple[str, str, int]] = field(default_factory=list)  # handle up to these seqs
    baseline: list[tuple[str, str, int]] = field(default_factory=list)  # handle if here, no wait
    timers: bool = False
    hello: bool = False  # the coordinator asks for a hello (it missed the first one)

    def encode(self) -> bytes:
        return msgpack.packb({"s": self.step, "r": self.round, "t": self.time, "x": self.expect,
                              "b": self.baseline, "tm": self.timers, "h": self.hello})

    @classmethod
    def decode(cls, data: bytes) -> Go:
        d = msgpack.unpackb(data)
        return cls(int(d["s"]), int(d["r"]), float(d["t"]), [tuple(e) for e in d["x"]],
                   [tuple(e) for e in d["b"]], bool(d["tm"]), bool(d["h"]))


@dataclass
class Report:
    """A node's answer: what it has published (its last seq per topic) and its next timer."""

    pid: str
    kind: str  # "hello" | "done" (a round) | "sent" (published outside a round)
    step: int = -1
    round: int = -1
    sent: dict[str, int] = field(default_factory=dict)
    next_due: float = math.inf
    subs: list[str] = field(default_factory=list)  # its subscriptions (for a re-admission)

    def encode(self) -> bytes:
        return msgpack.packb({"id": self.pid, "k": self.kind, "s": self.step, "r": self.round,
                              "sent": self.sent, "due": None if math.isinf(self.next_due) else self.next_due,
                              "subs": self.subs})

    @classmethod
    def decode(cls, data: bytes) -> Report:
        d = msgpack.unpackb(data)
        due = d["due"]
        return cls(str(d["id"]), str(d["k"]), int(d["s"]), int(d["r"]),
                   {str(k): int(v) for k, v in d["sent"].items()},
                   math.inf if due is None else float(due), [str(s) for s in d["subs"]])


@dataclass(order=True)
class _Item:
    stamp: float
    topic: str
    publisher: str  # the publisher's name ('' for a message from outside the lockstep group)
    seq: int
    pid: str = field(compare=False)
    callback: Callable[[Any], None] = field(compare=False)
    msg: Any = field(compare=False)


class LockstepPort:
    """A node's side of lockstep: buffers what arrives, handles a round when told to.

    `run_timers(now)` fires the node's due timers and returns the earliest next due time;
    `run_callback(fn, msg)` runs one callback the way the node runs every callback.
    """

    def __init__(self, name: str, ns: str, bus: Bus, *, set_time: Callable[[float], None],
                 run_timers: Callable[[], float], run_callback: Callable[..., None],
                 log: Any, local: bool = False, timeout: float = DEFAULT_TIMEOUT) -> None:
        self.name, self.ns, self.bus = name, ns, bus
        self.pid = new_participant_id(name)
        self.attachment = self.pid.encode()
        self.local = local  # the coordinator's own node: reports are read, not sent
        self.timeout = timeout
        self._set_time, self._run_timers, self._run_callback = set_time, run_timers, run_callback
        self.log = log
        self.subs: list[str] = []
        self.sent: dict[str, int] = {}
        self.in_round = False
        self._cond = threading.Condition()
        self._inbox: list[_Item] = []
        self._received: dict[Key, int] = {}  # the newest seq heard per (topic, publisher)
        self._next_due = math.inf
        self._report_pub: BusPublisher | None = None
        self._token: Any = None
        trace_dir = os.environ.get(TRACE_ENV)
        self._trace = open(os.path.join(trace_dir, f"{name}.trace"), "w") if trace_dir else None  # noqa: SIM115

    # ------------------------------------------------------------------ set-up
    def open(self, on_go: Callable[[bytes, bytes | None], None]) -> None:
        """Declare the go subscription, the report publisher and the membership token."""
        self.bus.subscribe(go_key(self.ns, self.pid), on_go)
        self._report_pub = self.bus.publisher(report_key(self.ns, self.pid), block=True, express=True)
        self._token = self.bus.token(peer_prefix(self.ns) + self.pid)

    def add_subscription(self, topic: str) -> None:
        self.subs.append(topic)

    def hello(self) -> Report:
        report = Report(self.pid, "hello", sent=dict(self.sent), next_due=self._next_due, subs=list(self.subs))
        self._send(report)
        return report

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    # ------------------------------------------------------------------ traffic
    def deliver(self, topic: str, attachment: bytes | None, msg: Any, callback: Callable[[Any], None]) -> None:
        """A decoded message has arrived (any thread): keep it for the round that covers it."""
        pid = attachment.decode(errors="replace") if attachment else ""
        name = pid.partition("/")[0]
        item = _Item(float(msg.header.stamp), topic, name, int(msg.header.seq), pid, callback, msg)
        with self._cond:
            if pid:
                key = (topic, pid)
                if item.seq <= self._received.get(key, 0):
                    return  # a latched sample heard twice (history and live): a publisher's
                    # samples arrive in order, so an old seq is a repeat
                self._received[key] = item.seq
            self._inbox.append(item)
            self._cond.notify_all()

    def published(self, topic: str, seq: int) -> None:
        """The node published on `topic` (after the put). Outside a round, tell the coordinator."""
        self.sent[topic] = seq
        if not self.in_round and not self.local:
            self._send(Report(self.pid, "sent", sent=dict(self.sent), next_due=self._next_due,
                              subs=self.subs))

    # ------------------------------------------------------------------ rounds
    def run_round(self, go: Go) -> Report | None:
        """Handle one round: wait for what `go` names, handle it in canonical order, fire due
        timers, report. Returns the report (None for a hello request)."""
        if go.hello:
            self.hello()
            return None
        expect = {(topic, pid): seq for topic, pid, seq in go.expect}
        cover = dict(expect)
        for topic, pid, seq in go.baseline:
            cover[(topic, pid)] = max(seq, cover.get((topic, pid), 0))
        items = self._take(expect, cover)
        self._set_time(go.time)
        self.in_round = True
        try:
            for item in items:
                if self._trace is not None:
                    self._trace.write(f"{go.time:.3f} {go.round} {item.topic} {item.publisher} {item.seq} "
                                      f"{item.stamp!r} {zlib.crc32(item.msg.encode()):08x}\n")
                    self._trace.flush()
                self._run_callback(item.callback, item.msg)
            if go.timers:
                if self._trace is not None:
                    self._trace.write(f"{go.time:.3f} {go.round} timers\n")
                self._next_due = self._run_timers()
        finally:
            self.in_round = False
        report = Report(self.pid, "done", go.step, go.round, dict(self.sent), self._next_due, self.subs)
        self._send(report)
        return report

    def has_all(self, go: Go) -> bool:
        """Whether every message `go` names has arrived (so the round will not wait)."""
        with self._cond:
            return all(self._received.get((topic, pid), 0) >= seq for topic, pid, seq in go.expect)

    def _take(self, expect: dict[Key, int], cover: dict[Key, int]) -> list[_Item]:
        """The round's messages, in canonical order, once every expected one is here."""
        # Half the coordinator's patience: a node gives up waiting before it is given up on.
        deadline = time.monotonic() + self.timeout / 2
        with self._cond:
            while True:
                missing = [(k, s) for k, s in expect.items() if self._received.get(k, 0) < s]
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    break
                self._cond.wait(left)
            if missing:
                self.log.warning("lockstep: expected messages did not arrive; handling what is here",
                                 missing=[f"{t} from {p} up to seq {s}" for (t, p), s in missing[:5]],
                                 waited_s=self.timeout / 2)
            taken, kept = [], []
            for item in self._inbox:
                if not item.pid or item.seq <= cover.get((item.topic, item.pid), 0):
                    taken.append(item)
                else:
                    kept.append(item)
            self._inbox = kept
        taken.sort()
        return taken

    def _send(self, report: Report) -> None:
        if self.local or self._report_pub is None:
            return
        self._report_pub.put(report.encode())


@dataclass
class _Participant:
    pid: str
    name: str
    subs: set[str]
    next_due: float = math.inf
    given: dict[Key, int] = field(default_factory=dict)  # the newest seq named in a go
    baseline: list[tuple[str, str, int]] = field(default_factory=list)  # for its next go
    arm_timers: bool = True  # its first go arms its timers


class LockstepCoordinator:
    """The simulator's side of lockstep: runs the rounds of each step (see the module docstring).

    `local` is the simulator node's own port: its rounds run inline, on the caller's thread.
    """

    def __init__(self, ns: str, bus: Bus, local: LockstepPort, log: Any,
                 timeout: float = DEFAULT_TIMEOUT) -> None:
        self.ns, self.bus, self.local, self.log, self.timeout = ns, bus, local, log, timeout
        self.step = 0
        self.rounds_run = 0
        self._cond = threading.Condition()
        self._members: dict[str, _Participant] = {}
        self._sent: dict[str, dict[str, int]] = {}  # publisher id -> topic -> last seq
        self._hellos: dict[str, Report] = {}  # said hello, admitted at the next step
        self._alive: set[str] = set()  # ids holding a peer token
        self._reports: dict[str, Report] = {}  # this round's
        self._go_pubs: dict[str, BusPublisher] = {}
        self._hello_asked: dict[str, float] = {}
        self._member_tokens: dict[str, Any] = {}
        self._prefix = peer_prefix(ns)
        self._decls = [
            bus.subscribe(f"{ns}/@lockstep/report/**", self._on_report),
            bus.watch_tokens(self._prefix + "**", self._on_token),
        ]
        self._admit(local.hello())

    # ------------------------------------------------------------------ inputs (any thread)
    def _on_report(self, payload: bytes, _attachment: bytes | None) -> None:
        try:
            report = Report.decode(payload)
        except Exception as exc:  # a malformed report is a bug elsewhere: say it, keep going
            self.log.warning("lockstep: dropped a malformed report", error=str(exc))
            return
        with self._cond:
            member = self._members.get(report.pid)
            if member is None:
                # A newcomer, or a node left out after a timeout that has come back.
                self._hellos[report.pid] = report
            else:
                self._sent[report.pid] = dict(report.sent)
                if report.kind == "done":
                    member.next_due = report.next_due
                    if report.step == self.step:
                        self._reports[report.pid] = report
            self._cond.notify_all()

    def _on_token(self, key: str, alive: bool) -> None:
        pid = key[len(self._prefix):]
        with self._cond:
            if alive:
                self._alive.add(pid)
            else:
                self._alive.discard(pid)
                self._hellos.pop(pid, None)
                member = self._leave(pid)
                self._sent.pop(pid, None)
                if member is not None:
                    self.log.warning("lockstep: node gone (liveliness lost); the steps go on without it",
                                     node=member.name)
            self._cond.notify_all()

    # ------------------------------------------------------------------ membership
    def _admit(self, hello: Report) -> None:
        """Take a node in (under the lock, between steps)."""
        name = hello.pid.partition("/")[0]
        member = _Participant(hello.pid, name, set(hello.subs), hello.next_due)
        self._sent[hello.pid] = dict(hello.sent)
        # What was published before it joined is handed over if it arrived, not waited for.
        for pid, topics in self._sent.items():
            for topic, seq in topics.items():
                if topic in member.subs:
                    member.given[(topic, pid)] = seq
                    member.baseline.append((topic, pid, seq))
        for other in self._members.values():
            for topic, seq in hello.sent.items():
                if topic in other.subs:
                    other.given[(topic, hello.pid)] = seq
                    other.baseline.append((topic, hello.pid, seq))
        self._members[hello.pid] = member
        self._member_tokens[hello.pid] = self.bus.token(member_prefix(self.ns) + hello.pid)

    def _leave(self, pid: str) -> _Participant | None:
        member = self._members.pop(pid, None)
        token = self._member_tokens.pop(pid, None)
        if token is not None:
            token.undeclare()
        return member

    def _admit_newcomers(self) -> None:
        for pid, hello in list(self._hellos.items()):
            if pid in self._alive:  # else its token is still on its way (or it is gone)
                del self._hellos[pid]
                self._admit(hello)
                self.log.info("lockstep: node joined", node=hello.pid.partition("/")[0])
        # A token without a hello: its hello went out before we listened. Ask again.
        now = time.monotonic()
        for pid in self._alive - set(self._members) - set(self._hellos):
            if now - self._hello_asked.get(pid, -math.inf) > 0.2:
                self._hello_asked[pid] = now
                self._go_pub(pid).put(Go(self.step, -1, 0.0, hello=True).encode())

    def members(self) -> list[str]:
        with self._cond:
            return sorted(m.name for m in self._members.values())

    def waiting_for_hello(self) -> list[str]:
        """Nodes holding a lockstep token that have not been admitted yet."""
        with self._cond:
            return sorted(pid.partition("/")[0] for pid in self._alive - set(self._members))

    def wait_members(self, timeout: float, required: set[str] | frozenset[str] = frozenset()) -> bool:
        """Admit every node that holds a token and said hello. True once none is left waiting
        and every name in `required` takes part; False if that has not happened by `timeout`."""
        deadline = time.monotonic() + timeout
        while True:
            with self._cond:
                self._admit_newcomers()
                names = {m.name for m in self._members.values()}
                if not self._alive - set(self._members) and required <= names:
                    return True
                if time.monotonic() >= deadline:
                    return False
                self._cond.wait(min(0.02, max(0.0, deadline - time.monotonic())))

    # ------------------------------------------------------------------ steps
    def pending(self) -> bool:
        """Whether any node has messages it has not been given yet (or has been admitted with
        messages published before it joined)."""
        with self._cond:
            self._sent[self.local.pid] = dict(self.local.sent)
            return any(m.baseline or self._expectations(m) for m in self._members.values())

    def _expectations(self, member: _Participant) -> list[tuple[str, str, int]]:
        out = []
        for pid, topics in self._sent.items():
            for topic, seq in topics.items():
                if topic in member.subs and seq > member.given.get((topic, pid), 0):
                    out.append((topic, pid, seq))
        return out

    def settle(self, t: float, timers: bool = True) -> int:
        """Run the rounds of the step at sim time `t` until nothing is left to hand on. Fires the
        timers due by `t` when `timers`. Returns the number of rounds."""
        self.step += 1
        with self._cond:
            self._admit_newcomers()
        for rnd in range(MAX_ROUNDS):
            with self._cond:
                self._sent[self.local.pid] = dict(self.local.sent)
                self._reports.clear()
                gos: dict[str, Go] = {}
                for pid, m in self._members.items():
                    expect = self._expectations(m)
                    fire = rnd == 0 and (m.arm_timers or (timers and m.next_due <= t + TIMER_SLACK))
                    if not expect and not fire and not m.baseline:
                        continue
                    gos[pid] = Go(self.step, rnd, t, expect, m.baseline, timers=fire)
                    for topic, ppid, seq in expect:
                        m.given[(topic, ppid)] = seq
                    m.baseline = []
                    if fire:
                        m.arm_timers = False
            if not gos:
                return rnd
            self.rounds_run += 1
            for pid, go in gos.items():
                if pid != self.local.pid:
                    self._go_pub(pid).put(go.encode())
            if self.local.pid in gos:
                report = self.local.run_round(gos[self.local.pid])
                if report is not None:
                    with self._cond:
                        self._members[self.local.pid].next_due = report.next_due
            self._await_reports(set(gos) - {self.local.pid}, t, rnd)
        self.log.error("lockstep: a step did not settle; going on", sim_time=round(t, 3), rounds=MAX_ROUNDS)
        return MAX_ROUNDS

    def _await_reports(self, pids: set[str], t: float, rnd: int) -> None:
        deadline = time.monotonic() + self.timeout
        with self._cond:
            while True:
                left = [p for p in pids if p in self._members and p not in self._reports]
                if not left:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            for pid in left:
                member = self._leave(pid)
                assert member is not None
                self.log.error("lockstep: node did not finish its round in time; the steps go on "
                               "without it until it reports again", node=member.name,
                               sim_time=round(t, 3), round=rnd, waited_s=self.timeout)

    def _go_pub(self, pid: str) -> BusPublisher:
        pub = self._go_pubs.get(pid)
        if pub is None:
            pub = self._go_pubs[pid] = self.bus.publisher(go_key(self.ns, pid), block=True, express=True)
        return pub

    def close(self) -> None:
        if self.step:
            self.log.info("lockstep: done", steps=self.step, rounds=self.rounds_run,
                          rounds_per_step=round(self.rounds_run / self.step, 2))
        for pid in list(self._members):
            self._leave(pid)
        for d in self._decls:
            d.undeclare()
