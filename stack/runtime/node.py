"""The Node base class every omnizen process is built on.

A node owns one bus (omnizen.stack.runtime.bus: a Zenoh session, a peer, or the in-memory bus of an
in-process run), publishes and subscribes typed messages under its namespace, runs timers on
its clock (sim time or wall time), reads declared parameters, announces itself with a
liveliness token `{ns}/@node/<name>`, and shuts down cleanly. In a lockstep group
(omnizen.stack.runtime.lockstep) the same callbacks and timers run in the rounds the simulator
calls, in a canonical order; a node's code does not change.

Threading: Zenoh delivers samples on its own threads. The node decodes them there, then
hands them to the executor (the thread that calls `spin()`), which also runs the timers.
A node's own callbacks never run concurrently and need no locks: they run one at a time,
in arrival order, under the executor lock. That lock is held by the node's own code at all
times except while the executor is blocked waiting for work; a sample that arrives then,
with nothing queued, runs its callback directly on the Zenoh thread that decoded it. This
saves a thread wake-up per message (the main cost of a hand-off on a loaded machine) and
changes nothing else: timers, `call_soon` and everything queued still run on the executor.
On the in-memory bus, which delivers on the publisher's thread, callbacks run at once.

Sketch of a node::

    class Doubler(Node):
        def __init__(self, **kw):
            super().__init__("doubler", **kw)
            self.gain = self.declare_param("gain", 2.0, "output / input")
            self.out = self.publisher("cmd/twist", Twist)
            self.subscribe("teleop", self.on_twist, Twist)
            self.timer(0.1, self.on_tick)
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from omnizen.stack.runtime import msgs, validation
from omnizen.stack.runtime.bus import Bus, ZenohBus
from omnizen.stack.runtime.clock import Clock
from omnizen.stack.runtime.errors import DecodeError
from omnizen.stack.runtime.exit_hooks import close_before_exit
from omnizen.stack.runtime.lifecycle import StopFlag
from omnizen.stack.runtime.lockstep import TIMER_SLACK, Go, LockstepPort
from omnizen.stack.runtime.log import NodeLogger, RateLimited
from omnizen.stack.runtime.params import Params
from omnizen.stack.runtime.transport import TransportConfig

M = TypeVar("M", bound=msgs.Message)
T = TypeVar("T")

DEFAULT_NAMESPACE = "sbu"
# Topics whose last value a late joiner must receive.
LATCHED_TOPICS = frozenset({"map", "robot_description"})


def topic_key(ns: str, topic: str) -> str:
    """The Zenoh key of a topic: `{ns}/{topic}`."""
    return f"{ns.strip('/')}/{topic.strip('/')}"


def node_token_key(ns: str, name: str) -> str:
    return f"{ns.strip('/')}/@node/{name}"


def endpoint_token_key(ns: str, role: str, node: str, type_name: str, topic: str) -> str:
    """Liveliness key announcing a publisher (role 'pub') or subscriber ('sub') of a topic."""
    return f"{ns.strip('/')}/@{role}/{node}/{type_name}/{topic.strip('/')}"


@dataclass
class Timer:
    """A periodic callback on the node clock."""

    period: float
    callback: Callable[[], None]
    next_due: float = 0.0
    armed: bool = False


@dataclass
class NodeStats:
    """What a node's inputs and callbacks did. Per topic: payloads that did not decode
    (`decode_errors`), and messages that decoded but broke the input rule
    (omnizen.stack.runtime.validation) or the topic's own (`Node.expect`): `rejected`."""

    received: int = 0  # messages handed to callbacks
    published: int = 0
    decode_errors: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    callback_errors: int = 0

    def counters(self) -> dict[str, float]:
        """Totals every status/<name> report carries (`TypedPublisher` adds them)."""
        return {"in_received": self.received, "in_decode_errors": sum(self.decode_errors.values()),
                "in_rejected": sum(self.rejected.values()), "callback_errors": self.callback_errors}


class TypedPublisher(Generic[M]):
    """Publishes one message type on one topic, stamping header.stamp/seq/frame."""

    def __init__(self, node: Node, topic: str, msg_type: type[M], frame: str, latched: bool) -> None:
        self.node = node
        self.topic = topic
        self.msg_type = msg_type
        self.frame = frame
        self.key = topic_key(node.ns, topic)
        self._seq = 0
        self._encode = msgs.encoder(msg_type)
        self._now = node.now
        self._lockstep = node.lockstep
        self._attachment = node.lockstep.attachment if node.lockstep else None
        self._pub = node.bus.publisher(self.key, latched=latched, block=node.lockstep is not None)
        self._token = node.bus.token(endpoint_token_key(node.ns, "pub", node.name, msg_type.TYPE, topic))
        self._status = issubclass(msg_type, msgs.Status)

    def publish(self, msg: M, stamp: float | None = None) -> None:
        """Send `msg`; its header gets the node's time (or `stamp`), the next seq and the frame.
        A `Status` report gets the node's input and callback counters (`NodeStats.counters`)."""
        if type(msg) is not self.msg_type and not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.topic} carries {self.msg_type.TYPE}, got {type(msg).__name__}")
        if self._status:
            msg.counters = {**msg.counters, **self.node.stats.counters()}  # type: ignore[attr-defined]
        self._seq = seq = self._seq + 1
        header = msg.header
        header.stamp = self._now() if stamp is None else stamp
        header.seq = seq
        if not header.frame:
            header.frame = self.frame
        self._pub.put(self._encode(msg), self._attachment)
        self.node.stats.published += 1
        if self._lockstep is not None:
            self._lockstep.published(self.topic, seq)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._token.undeclare()
            self._pub.undeclare()


_SHUTDOWN = object()
_WAKE = object()


class _ClosesOnFailedInit(type):
    """A node whose constructor raises (a bad parameter, say) closes what it already opened.

    Otherwise its Zenoh session would outlive the error and keep the process from exiting.
    """

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        node: Any = object.__new__(cls)  # type: ignore[arg-type]  # cls is a class: the metaclass instance
        try:
            node.__init__(*args, **kwargs)
        except BaseException:
            node.close()
            raise
        node._constructed = True
        return node


class Node(metaclass=_ClosesOnFailedInit):
    """Base class of omnizen nodes. See the module docstring."""

    _constructed = False  # set once __init__ (the subclass's too) has returned

    def __init__(
        self,
        name: str,
        *,
        ns: str = DEFAULT_NAMESPACE,
        params: dict[str, Any] | None = None,
        transport: TransportConfig | None = None,
        use_sim_time: bool = False,
        bus: Bus | None = None,
        lockstep: bool = False,
        sensors: str = "",
    ) -> None:
        """`bus`: the transport (default: a Zenoh session per `transport`). `lockstep`: run in
        the simulator's rounds (omnizen.stack.runtime.lockstep); needs `use_sim_time`.
        `sensors`: the run's sensor choice, a set of robot.toml's [sensors.sets] or a `+` sum
        ("" = its default set); the group's `sensors` key sets it for every node, and nodes
        resolve it with omnizen.stack.core.robot.node_sensors."""
        self.name = name
        self.ns = ns.strip("/")
        self.sensor_choice = sensors
        self.params = Params(params, where=f"node '{name}'")
        self.clock = Clock(use_sim_time)
        self.log = NodeLogger(name, self.clock.now)
        self.stats = NodeStats()
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        # Held whenever node code may run; released only while the executor waits for work.
        self._exec_lock = threading.Lock()
        self._exec_lock.acquire()
        self._backlog = 0  # queued callbacks not yet run; guarded by _backlog_lock
        self._backlog_lock = threading.Lock()
        self._timers: list[Timer] = []
        self._closers: list[Callable[[], None]] = []
        self._stop = StopFlag()  # set from signal handlers
        self._decode_log = RateLimited(2.0)
        self._reject_log = RateLimited(2.0)
        self._expectations: dict[str, Callable[[Any], str | None]] = {}
        self._callback_log = RateLimited(2.0)
        if lockstep and not use_sim_time:
            raise ValueError(f"node '{name}': lockstep runs on sim time (use_sim_time=True)")
        self.transport = transport or TransportConfig.from_env()
        self.bus: Bus = bus if bus is not None else ZenohBus.open(self.transport.zenoh_config())
        # A node nobody closed still lets its process exit (it undeclares first: an
        # advanced subscriber outlives a bare session.close()).
        self._exit_hook = close_before_exit(self.close)
        self._token = self.bus.token(node_token_key(self.ns, name))
        self.lockstep: LockstepPort | None = None
        if lockstep:
            self.lockstep = LockstepPort(
                name, self.ns, self.bus, set_time=self.clock.set_sim_time, run_timers=self._fire_timers,
                run_callback=self._run_callback, log=self.log, local=self.owns_time)
            self.lockstep.open(self._on_go)
        elif use_sim_time:
            self._clock_sub = self.bus.subscribe(topic_key(self.ns, "clock"), self._on_clock_sample)

    #: The simulator owns time: in lockstep it runs the rounds instead of taking part in them.
    owns_time = False

    @property
    def session(self) -> Any:
        """The Zenoh session, for nodes that speak Zenoh itself (the ROS 2 bridge)."""
        if not isinstance(self.bus, ZenohBus):
            raise RuntimeError(f"node '{self.name}' needs Zenoh itself: it cannot run on an in-memory bus")
        return self.bus.session

    # ------------------------------------------------------------------ declarations
    def declare_param(self, name: str, default: Any, doc: str = "", kind: type | None = None) -> Any:
        """Declare a parameter; returns the configured value or the default."""
        return self.params.declare(name, default, doc, kind)

    def declare_params(self, cls: type[T], **kw: Any) -> T:
        """Declare the `param` fields of config dataclass `cls`; returns the config built from
        the defaults and the configured values (see `Params.declare_params` for `base`,
        `only`, `skip`, `rename`, `prefix`)."""
        return self.params.declare_params(cls, **kw)

    def publisher(
        self, topic: str, msg_type: type[M] | None = None, *, frame: str = "", latched: bool | None = None
    ) -> TypedPublisher[M]:
        """A typed publisher on `{ns}/{topic}`; the type defaults to the topic map's."""
        kind: Any = msg_type or msgs.topic_type(topic)
        pub: TypedPublisher[M] = TypedPublisher(
            self, topic, kind, frame, topic in LATCHED_TOPICS if latched is None else latched
        )
        self._closers.append(pub.close)
        return pub

    def subscribe(
        self,
        topic: str,
        callback: Callable[[M], None],
        msg_type: type[M] | None = None,
        *,
        latched: bool | None = None,
        in_lockstep: bool = True,
    ) -> None:
        """Call `callback(msg)` on the executor thread for each valid message on the topic.

        Invalid payloads (they do not decode) and messages that break the input rule
        (omnizen.stack.runtime.validation) or the topic's own (`expect`) are counted per
        topic, logged (rate-limited) and dropped.
        `in_lockstep=False`: in a lockstep group, take the messages as they come instead of in
        the rounds (for an observer that only records, stamps and all: the rounds do not wait
        for it).
        """
        kind: Any = msg_type or msgs.topic_type(topic)
        key = topic_key(self.ns, topic)
        decode = msgs.decoder(kind)
        check = validation.checker(kind)
        expectations = self._expectations
        dispatch = self._dispatch
        port = self.lockstep if in_lockstep else None

        def on_sample(payload: bytes, attachment: bytes | None) -> None:
            try:
                msg = decode(payload)
            except DecodeError as exc:
                self._count_decode_error(topic, exc)
                return
            problem = check(msg)
            if problem is None and expectations:
                expected = expectations.get(topic)
                problem = expected(msg) if expected is not None else None
            if problem is not None:
                self.reject(topic, problem)
                return
            self.stats.received += 1
            if port is not None:
                port.deliver(topic, attachment, msg, callback)
            else:
                dispatch(callback, msg)

        if port is not None:
            port.add_subscription(topic)
        sub = self.bus.subscribe(key, on_sample, latched=topic in LATCHED_TOPICS if latched is None else latched)
        token = self.bus.token(endpoint_token_key(self.ns, "sub", self.name, kind.TYPE, topic))

        def close() -> None:
            token.undeclare()
            sub.undeclare()

        self._closers.append(close)

    def expect(self, topic: str, check: Callable[[Any], str | None]) -> None:
        """Add `topic`'s own input rule: `check(msg)` says what is wrong with a message that
        decoded and passed the common rule, or None; such messages are rejected like those.
        One rule per topic (a second replaces the first)."""
        self._expectations[topic] = check

    def timer(self, period: float, callback: Callable[[], None]) -> Timer:
        """Run `callback()` every `period` seconds of node-clock time."""
        if not period > 0:
            raise ValueError(f"timer period must be > 0, got {period}")
        t = Timer(period, callback)
        self._timers.append(t)
        return t

    def call_soon(self, callback: Callable[[], None]) -> None:
        """Run `callback()` on the executor thread (safe from any thread). On a synchronous bus
        (in memory: one thread for every node) it runs at once."""
        if self.bus.synchronous:
            self._run_callback(callback)
            return
        with self._backlog_lock:
            self._backlog += 1
            self._queue.put((lambda _msg: callback(), None))

    # ------------------------------------------------------------------ time
    def now(self) -> float:
        """The node clock: sim time under a simulator, wall time otherwise."""
        return self.clock.now()

    def drive_clock(self, t: float) -> None:
        """For the simulator, which owns time: set this node's sim time to `t` and wake timers."""
        self.clock.use_sim_time = True
        self.clock.set_sim_time(t)
        self._queue.put(_WAKE)

    def _on_clock_sample(self, payload: bytes, _attachment: bytes | None) -> None:
        try:
            tick = msgs.Clock.decode(payload)
        except DecodeError as exc:
            self._count_decode_error("clock", exc)
            return
        problem = validation.problem(tick)
        if problem is not None:
            self.reject("clock", problem)
            return
        if tick.time < self.clock.now() - 1.0:
            # The simulator restarted: follow it back in time.
            self.clock.reset_sim_time(tick.time)
            for t in self._timers:
                t.armed = False
        else:
            self.clock.set_sim_time(tick.time)
        if self.bus.synchronous:
            self._run_due_timers()
        else:
            self._queue.put(_WAKE)

    def _on_go(self, payload: bytes, _attachment: bytes | None) -> None:
        """The simulator's go for a lockstep round: handled on the executor, like any callback."""
        try:
            go = Go.decode(payload)
        except Exception as exc:
            self.log.error("lockstep: malformed go", error=str(exc))
            return
        port = self.lockstep
        assert port is not None
        if self.bus.synchronous:
            port.run_round(go)
        elif port.has_all(go):
            # Everything it names is here: run it at once if the executor is idle (as
            # `_dispatch` does for messages), saving a thread wake-up per round.
            self._dispatch(port.run_round, go)
        else:  # wait for the rest on the executor, not on a Zenoh thread
            self.call_soon(lambda: port.run_round(go))

    # ------------------------------------------------------------------ errors
    def _count_decode_error(self, topic: str, exc: DecodeError) -> None:
        counts = self.stats.decode_errors
        counts[topic] = counts.get(topic, 0) + 1
        if self._decode_log.ready():
            self.log.warning(
                "dropped invalid message", topic=topic, error=str(exc), total=counts[topic],
                suppressed=self._decode_log.take_suppressed(),
            )

    def reject(self, topic: str, problem: str) -> None:
        """Count and log (rate-limited) a message of `topic` that decoded but is unfit: the
        subscriptions call it for the input rules; a callback may too, for a problem only the
        node's state shows (a map with no free cell for the localizer)."""
        counts = self.stats.rejected
        counts[topic] = counts.get(topic, 0) + 1
        if self._reject_log.ready():
            self.log.warning(
                "rejected implausible message", topic=topic, problem=problem, total=counts[topic],
                suppressed=self._reject_log.take_suppressed(),
            )

    def _run_callback(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # a node's bug in one callback must not kill the process
            self._callback_failed(fn, exc)

    def _callback_failed(self, fn: Callable[..., None], exc: Exception) -> None:
        self.stats.callback_errors += 1
        if self._callback_log.ready():
            self.log.error(
                "callback failed", callback=getattr(fn, "__qualname__", repr(fn)),
                error=f"{exc.__class__.__name__}: {exc}", total=self.stats.callback_errors,
            )

    # ------------------------------------------------------------------ executor
    def _dispatch(self, callback: Callable[[Any], None], msg: Any) -> None:
        """From a Zenoh thread: run now if the executor is idle and nothing is queued, else queue.
        On a synchronous bus (in memory) the publisher's thread runs it at once."""
        if self.bus.synchronous:
            self._run_callback(callback, msg)
            return
        with self._backlog_lock:
            if self._backlog or not self._exec_lock.acquire(False):
                self._backlog += 1
                self._queue.put((callback, msg))
                return
        try:
            callback(msg)
        except Exception as exc:  # as in _run_callback, without its extra call per message
            self._callback_failed(callback, exc)
        finally:
            self._exec_lock.release()

    def _next_item(self, timeout: float) -> Any:
        """The next queued item; blocks up to `timeout` with the executor lock released."""
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            if timeout <= 0:
                raise
        self._exec_lock.release()
        try:
            return self._queue.get(timeout=timeout)
        finally:
            self._exec_lock.acquire()

    def _fire_timers(self) -> float:
        """Lockstep: fire the timers due now; the earliest next due time (inf if none)."""
        earliest = self._run_due_timers(lockstep_round=True)
        return math.inf if earliest is None else earliest

    def _run_due_timers(self, lockstep_round: bool = False) -> float | None:
        """Fire due timers; return the earliest next due time (clock seconds) or None.
        Under lockstep, timers fire only in the rounds the simulator calls."""
        if not self.clock.started or (self.lockstep is not None and not lockstep_round):
            return None
        now = self.clock.now()
        earliest: float | None = None
        for t in self._timers:
            if not t.armed:
                t.next_due, t.armed = now + t.period, True
            elif now >= t.next_due - TIMER_SLACK:
                self._run_callback(t.callback)
                # Skip missed periods rather than bursting to catch up.
                t.next_due += t.period * max(1, int((now - t.next_due) // t.period) + 1)
            earliest = t.next_due if earliest is None else min(earliest, t.next_due)
        return earliest

    def spin_once(self, timeout: float = 0.05) -> None:
        """Process queued messages and due timers for at most about `timeout` wall seconds."""
        deadline = time.monotonic() + timeout
        while True:
            due = self._run_due_timers()
            wait = deadline - time.monotonic()
            wall = self.clock.wall_seconds_until(due) if due is not None else None
            if wall is not None:
                wait = min(wait, wall)
            try:
                item = self._next_item(max(0.0, wait))
            except queue.Empty:
                if time.monotonic() >= deadline:
                    self._run_due_timers()
                    return
                continue
            if item is _SHUTDOWN:
                self._stop.set()
                return
            if item is not _WAKE:
                callback, msg = item
                self._run_callback(callback, msg)
                with self._backlog_lock:
                    self._backlog -= 1

    def spin(self, until: Callable[[], bool] | None = None) -> None:
        """Run the executor until shutdown is requested (or `until()` turns true)."""
        self.begin()
        while not self._stop.is_set() and not (until and until()):
            self.spin_once(0.1)

    def begin(self) -> None:
        """Check the parameters, run `on_start`, and join the lockstep group if in one. `spin()`
        calls it; an in-process run calls it for each node."""
        self.params.check_unknown()
        self.on_start()
        if self.lockstep is not None:
            self.lockstep.hello()

    def on_start(self) -> None:
        """Hook run once before spinning (after parameters are checked)."""

    def request_shutdown(self) -> None:
        """Ask spin() to return (safe from signal handlers and other threads)."""
        self._stop.set()
        self._queue.put(_SHUTDOWN)

    @property
    def shutting_down(self) -> bool:
        return self._stop.is_set()

    def on_shutdown(self) -> None:
        """Hook run before the session closes: e.g. publish a final stop command."""

    def close(self) -> None:
        """Undeclare everything and close the session. Idempotent."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        if hook := getattr(self, "_exit_hook", None):
            hook.cancel()
        if self._constructed:  # a half-built node has nothing to shut down gracefully
            self._run_callback(self.on_shutdown)
        if not hasattr(self, "bus"):
            return
        for closer in reversed(getattr(self, "_closers", [])):
            with contextlib.suppress(Exception):
                closer()
        if getattr(self, "lockstep", None) is not None:
            with contextlib.suppress(Exception):
                self.lockstep.close()  # type: ignore[union-attr]
        with contextlib.suppress(Exception):
            self._token.undeclare()
        with contextlib.suppress(Exception):
            self.bus.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
