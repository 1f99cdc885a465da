"""The bus seam: the narrow transport interface the node runtime talks to.

A node publishes bytes on keys, subscribes to keys, declares liveliness tokens and watches
other tokens; nothing else of the transport leaks into the runtime. Two implementations:

- `ZenohBus`: one Zenoh session (a peer), what `omnizen launch` runs. Unchanged on the wire:
  the payload is the msgpack message; lockstep runs add an attachment naming the publisher.
- `MemoryBus`: every bus of one `MemoryNetwork` lives in one process and a put is delivered
  synchronously, before `put` returns, to the matching subscribers in the order they were
  declared. Node unit tests and `omnizen scenario --in-process` use it.

Keys are Zenoh key expressions (`sbu/cmd/twist`, `sbu/@node/*`, `sbu/**`) on both buses.
"""

from __future__ import annotations

import contextlib
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import zenoh
import zenoh.ext as zext

from omnizen.stack.runtime.transport import open_session

# A sample as a subscriber sees it: the payload and the attachment (None when there is none).
OnSample = Callable[[bytes, bytes | None], None]
# A liveliness change: the token's key and whether it is alive now.
OnToken = Callable[[str, bool], None]


class Declaration(Protocol):
    """Something declared on a bus, undone by `undeclare()` (idempotent)."""

    def undeclare(self) -> None: ...


class BusPublisher(Protocol):
    def put(self, payload: bytes, attachment: bytes | None = None) -> None: ...

    def undeclare(self) -> None: ...


class PolledSubscription(Protocol):
    """What `Bus.subscribe_polled` returns."""

    def drain(self) -> list[tuple[str, bytes]]:
        """The samples that came since the last drain, in arrival order: (key, payload)."""
        ...

    def undeclare(self) -> None: ...


class Bus(Protocol):
    """What the node runtime needs of a transport."""

    #: True when a put reaches its subscribers before it returns, on the caller's thread.
    synchronous: bool

    def publisher(self, key: str, *, latched: bool = False, block: bool = False,
                  express: bool = False) -> BusPublisher:
        """A publisher on `key`. `latched`: late subscribers get the last sample. `block`: a full
        queue waits instead of dropping (lockstep runs must lose nothing). `express`: sent at
        once, never batched with others (the lockstep protocol's small control messages)."""
        ...

    def subscribe(self, key: str, on_sample: OnSample, *, latched: bool = False) -> Declaration:
        """Call `on_sample(payload, attachment)` for each sample on keys matching `key`.
        `latched`: also get the last sample of latched publishers that came before."""
        ...

    def subscribe_polled(self, key: str, capacity: int = 1 << 16) -> PolledSubscription:
        """Keep the samples on keys matching `key` until `drain()` takes them: no callback per
        sample, for a reader that takes them in batches (the recorder's `{ns}/**`). Once
        `capacity` samples wait, the transport holds back more (Zenoh: the link blocks)."""
        ...

    def token(self, key: str) -> Declaration:
        """Declare a liveliness token (gone when undeclared or when the process dies)."""
        ...

    def watch_tokens(self, key: str, on_change: OnToken) -> Declaration:
        """Report tokens matching `key` as they appear and go, those alive now included."""
        ...

    def close(self) -> None: ...


# ---------------------------------------------------------------------------- Zenoh
class _ZenohPublisher:
    def __init__(self, pub: Any) -> None:
        self._pub = pub

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        if attachment is None:
            self._pub.put(payload)
        else:
            self._pub.put(payload, attachment=attachment)

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._pub.undeclare()


class _ZenohPolled:
    """Samples wait in Zenoh's own FIFO (Rust side, no Python thread per sample) until drained."""

    def __init__(self, sub: Any) -> None:
        self._sub = sub

    def drain(self) -> list[tuple[str, bytes]]:
        out = []
        take = self._sub.try_recv
        while (sample := take()) is not None:
            out.append((str(sample.key_expr), sample.payload.to_bytes()))
        return out

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()


class ZenohBus:
    """A bus over one Zenoh session (see the module docstring)."""

    synchronous = False

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    @classmethod
    def open(cls, config: zenoh.Config) -> ZenohBus:
        """A bus on a new session (closed before interpreter exit if nobody closed it)."""
        return cls(open_session(config))

    def publisher(self, key: str, *, latched: bool = False, block: bool = False,
                  express: bool = False) -> BusPublisher:
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        if latched:
            pub: Any = zext.declare_advanced_publisher(
                self.session, key, cache=zext.CacheConfig(max_samples=1), publisher_detection=True,
                congestion_control=congestion, express=express)
        else:
            pub = self.session.declare_publisher(key, congestion_control=congestion, express=express)
        return _ZenohPublisher(pub)

    def subscribe(self, key: str, on_sample: OnSample, *, latched: bool = False) -> Declaration:
        def handler(sample: zenoh.Sample) -> None:
            att = sample.attachment
            on_sample(sample.payload.to_bytes(), None if att is None else att.to_bytes())

        if latched:
            sub: Declaration = zext.declare_advanced_subscriber(
                self.session, key, handler, history=zext.HistoryConfig(detect_late_publishers=True))
        else:
            sub = self.session.declare_subscriber(key, handler)
        return sub

    def subscribe_polled(self, key: str, capacity: int = 1 << 16) -> PolledSubscription:
        return _ZenohPolled(self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity)))

    def token(self, key: str) -> Declaration:
        return self.session.liveliness().declare_token(key)

    def watch_tokens(self, key: str, on_change: OnToken) -> Declaration:
        def handler(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self.session.liveliness().declare_subscriber(key, handler, history=True)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.session.close()


# ---------------------------------------------------------------------------- in memory
def _matches(expr: str, key: str) -> bool:
    return bool(zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key)))


@dataclass(eq=False)
class _Subscription:
    key: str
    on_sample: Any  # OnSample, or (key, payload, attachment) when `keyed`
    network: MemoryNetwork
    keyed: bool = False
    matched: dict[str, bool] = field(default_factory=dict)  # concrete key -> matches

    def accepts(self, key: str) -> bool:
        hit = self.matched.get(key)
        if hit is None:
            hit = self.matched[key] = _matches(self.key, key)
        return hit

    def undeclare(self) -> None:
        self.network._drop(self)


@dataclass(eq=False)
class _Watch:
    key: str
    on_change: OnToken
    network: MemoryNetwork

    def undeclare(self) -> None:
        self.network._drop(self)


@dataclass(eq=False)
class _Token:
    key: str
    network: MemoryNetwork

    def undeclare(self) -> None:
        self.network._drop_token(self)


class _MemoryPublisher:
    def __init__(self, network: MemoryNetwork, key: str, latched: bool) -> None:
        self.network, self.key, self.latched = network, key, latched

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        self.network.put(self.key, payload, attachment, latched=self.latched)

    def undeclare(self) -> None:
        pass


class MemoryNetwork:
    """The shared medium of the in-memory buses of one process (see the module docstring).

    Thread-safe: declarations and puts may come from any thread, and deliveries run on the
    putting thread, outside the network's lock (a callback may put again: that delivery runs
    first, depth first).
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subs: list[_Subscription] = []
        self._watches: list[_Watch] = []
        self._tokens: list[_Token] = []
        self._last: dict[str, tuple[bytes, bytes | None]] = {}  # latched key -> last sample
        # key -> its subscriptions, in declaration order; rebuilt after any (un)subscribe.
        # A put otherwise asks every subscription in turn, and there are dozens.
        self._routes: dict[str, list[_Subscription]] = {}
        self.delivered = 0

    def bus(self) -> MemoryBus:
        return MemoryBus(self)

    def put(self, key: str, payload: bytes, attachment: bytes | None, *, latched: bool = False) -> None:
        with self._lock:
            if latched:
                self._last[key] = (payload, attachment)
            targets = self._routes.get(key)
            if targets is None:
                targets = self._routes[key] = [s for s in self._subs if s.accepts(key)]
        for sub in targets:
            self.delivered += 1
            if sub.keyed:
                sub.on_sample(key, payload, attachment)
            else:
                sub.on_sample(payload, attachment)

    def subscribe(self, key: str, on_sample: Any, latched: bool, keyed: bool = False) -> _Subscription:
        sub = _Subscription(key, on_sample, self, keyed=keyed)
        with self._lock:
            self._subs.append(sub)
            self._routes.clear()
            history = [v for k, v in self._last.items() if latched and _matches(key, k)]
        for payload, attachment in history:
            on_sample(payload, attachment)
        return sub

    def token(self, key: str) -> _Token:
        token = _Token(key, self)
        with self._lock:
            self._tokens.append(token)
            watchers = [w for w in self._watches if _matches(w.key, key)]
        for w in watchers:
            w.on_change(key, True)
        return token

    def watch(self, key: str, on_change: OnToken) -> _Watch:
        watch = _Watch(key, on_change, self)
        with self._lock:
            self._watches.append(watch)
            alive = [t.key for t in self._tokens if _matches(key, t.key)]
        for k in alive:
            on_change(k, True)
        return watch

    def _drop(self, item: _Subscription | _Watch) -> None:
        with self._lock:
            for items in (self._subs, self._watches):
                if item in items:
                    items.remove(item)  # type: ignore[arg-type]
            self._routes.clear()

    def _drop_token(self, token: _Token) -> None:
        with self._lock:
            if token not in self._tokens:
                return
            self._tokens.remove(token)
            still = any(t.key == token.key for t in self._tokens)
            watchers = [] if still else [w for w in self._watches if _matches(w.key, token.key)]
        for w in watchers:
            w.on_change(token.key, False)


class _MemoryPolled:
    """Samples of an in-memory subscription kept until drained (appends are thread-safe)."""

    def __init__(self) -> None:
        self._kept: deque[tuple[str, bytes]] = deque()
        self.sub: Declaration | None = None

    def keep(self, key: str, payload: bytes, _attachment: bytes | None) -> None:
        self._kept.append((key, payload))

    def drain(self) -> list[tuple[str, bytes]]:
        out = []
        pop = self._kept.popleft
        with contextlib.suppress(IndexError):
            for _ in range(len(self._kept)):
                out.append(pop())
        return out

    def undeclare(self) -> None:
        if self.sub is not None:
            self.sub.undeclare()


class MemoryBus:
    """One node's view of a MemoryNetwork; `close()` undeclares what it declared."""

    synchronous = True

    def __init__(self, network: MemoryNetwork | None = None) -> None:
        self.network = network or MemoryNetwork()
        self._declared: list[Declaration] = []

    def publisher(self, key: str, *, latched: bool = False, block: bool = False,
                  express: bool = False) -> BusPublisher:
        return _MemoryPublisher(self.network, key, latched)

    def subscribe(self, key: str, on_sample: OnSample, *, latched: bool = False) -> Declaration:
        sub = self.network.subscribe(key, on_sample, latched)
        self._declared.append(sub)
        return sub

    def subscribe_polled(self, key: str, capacity: int = 1 << 16) -> PolledSubscription:
        polled = _MemoryPolled()
        polled.sub = self.network.subscribe(key, polled.keep, latched=False, keyed=True)
        self._declared.append(polled.sub)
        return polled

    def token(self, key: str) -> Declaration:
        token = self.network.token(key)
        self._declared.append(token)
        return token

    def watch_tokens(self, key: str, on_change: OnToken) -> Declaration:
        watch = self.network.watch(key, on_change)
        self._declared.append(watch)
        return watch

    def close(self) -> None:
        for d in reversed(self._declared):
            d.undeclare()
        self._declared.clear()
