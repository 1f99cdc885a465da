"""The recorder node: writes what the namespace says into a bag (omnizen.stack.recording.bag).

Subscribes to `{ns}/<pattern>` for each of `topics` (default `**`: every topic; Zenoh's `**`
never matches the `@`-chunks of liveliness and lockstep control), skips `exclude`, and
writes each payload unchanged with the wall time it arrived. It is an observer: it never
publishes, and in a lockstep group the rounds do not wait for it (it takes samples as they
come, off the bus, not through the node's lockstep port).

Zenoh delivers samples on its own threads; they are queued and written by one writer
thread, so a slow disk never holds up a Zenoh thread. Nothing is dropped on the way: the
queue is unbounded, and the counts the node logs when it closes (`received` per topic) are
what the bag holds plus what was not an omnizen message (`rejected`).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from typing import Any

import zenoh

from omnizen.stack.recording.bag import BagWriter
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import GroupConfig, NodeConfig
from omnizen.stack.runtime.node import Node, endpoint_token_key, topic_key

_STOP = object()
RECORDER = "recorder"
RECORDER_CLASS = f"{__name__}:RecorderNode"
# Its own process runs at a lower CPU priority: on a busy machine the recorder takes the CPU the
# group leaves idle (its queue holds what it has not written yet) instead of slowing the group.
RECORDER_NICE = 10


def ready_token_key(ns: str, name: str = RECORDER) -> str:
    """The liveliness token a recorder declares once it is subscribed."""
    return endpoint_token_key(ns, "sub", name, "raw", "all")


def recorder_config(group: GroupConfig, file: str, overwrite: bool = False, run: str = "") -> NodeConfig:
    """The recorder node a group gets with `omnizen launch --record FILE`: every topic, the
    group itself in the bag's metadata (so `omnizen bag replay` can re-run its nodes), never
    restarted (a restart would begin the file again)."""
    if RECORDER in group.nodes:
        raise ConfigError(f"group '{group.name}' already has a node named '{RECORDER}'")
    params: dict[str, Any] = {"file": file, "group": json.dumps(group.to_dict()), "overwrite": overwrite}
    if run:
        params["run"] = run
    # Wall time, outside lockstep: it only listens, and the rounds must not wait for it.
    return NodeConfig(name=RECORDER, cls=RECORDER_CLASS, command=None, params=params,
                      restart="never", use_sim_time=False, stop_timeout=15.0, nice=RECORDER_NICE)


class RecorderNode(Node):
    """Records topics of the namespace into an MCAP bag (see the module docstring)."""

    def __init__(self, name: str = RECORDER, **kw: Any) -> None:
        super().__init__(name, **kw)
        self.file = str(self.declare_param("file", "", "the bag to write, NAME.mcap (required)"))
        self.topics: list[str] = list(self.declare_param("topics", ["**"], "key expressions under the namespace"))
        self.exclude: list[str] = list(self.declare_param("exclude", [], "key expressions not to record"))
        split_mb = float(self.declare_param("split_size", 0.0, "MB of messages per file, then a new one (0: never)"))
        split_s = float(self.declare_param("split_duration", 0.0, "s per file, then a new one (0: never)"))
        compression = str(self.declare_param("compression", "zstd", "chunk compression: zstd, lz4 or none"))
        overwrite = bool(self.declare_param("overwrite", False, "replace an existing bag file"))
        group_json = str(self.declare_param("group", "", "the recorded group (GroupConfig.to_dict() as JSON)"))
        run_json = str(self.declare_param("run", "", "what the run was (JSON: world, behaviour, seed, ...)"))
        if not self.file:
            raise ConfigError(f"node '{name}': param 'file' (the bag to write) is required")
        if not self.topics:
            raise ConfigError(f"node '{name}': 'topics' is empty: nothing to record")
        try:
            self._include = [zenoh.KeyExpr(topic_key(self.ns, t)) for t in self.topics]
            self._exclude = [zenoh.KeyExpr(topic_key(self.ns, t)) for t in self.exclude]
        except Exception as exc:
            raise ConfigError(f"node '{name}': bad key expression in topics/exclude: {exc}") from exc
        metadata = {"omnizen": {"namespace": self.ns, "recorded_by": name, "topics": json.dumps(self.topics),
                                "exclude": json.dumps(self.exclude), "sensors": self.sensor_choice}}
        if group_json:
            metadata["group"] = {"json": group_json}
        if run_json:
            metadata["run"] = {"json": run_json}
        self.writer = BagWriter(self.file, metadata=metadata, split_bytes=int(split_mb * 1e6),
                                split_seconds=split_s, compression=compression, overwrite=overwrite)
        self.received: dict[str, int] = {}
        self._prefix = len(self.ns) + 1
        self._verdict: dict[str, int] = {}  # key -> index of the subscription that records it (-1: none)
        self._samples: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._finished = False
        self._writer_thread = threading.Thread(target=self._write_loop, name=f"{name}-writer", daemon=True)
        self._writer_thread.start()
        self._subs = [self.bus.subscribe_keyed(str(expr), self._on_sample_of(i)) for i, expr in enumerate(self._include)]
        # Said once the subscriptions exist: a runner waits for it before starting the run.
        self._ready = self.bus.token(ready_token_key(self.ns, name))
        self.log.info("recording", file=self.file, topics=self.topics, exclude=self.exclude)

    def _records(self, key: str, index: int) -> bool:
        """Whether subscription `index` records `key`: the first matching one does (overlapping
        patterns record a message once), unless an exclude pattern matches."""
        verdict = self._verdict.get(key)
        if verdict is None:
            k = zenoh.KeyExpr(key)
            if any(e.intersects(k) for e in self._exclude):
                verdict = -1
            else:
                verdict = next(i for i, e in enumerate(self._include) if e.intersects(k))
            self._verdict[key] = verdict
        return verdict == index

    def _on_sample_of(self, index: int) -> Any:
        def on_sample(key: str, payload: bytes, _attachment: bytes | None) -> None:
            if self._records(key, index):
                self._samples.put((key[self._prefix:], payload, time.time()))

        return on_sample

    def _write_loop(self) -> None:
        while True:
            item = self._samples.get()
            if item is _STOP:
                return
            topic, payload, log_time = item
            with self._lock:
                self.received[topic] = self.received.get(topic, 0) + 1
                self.writer.write(topic, payload, log_time)

    def counts(self) -> dict[str, int]:
        """Messages received per topic so far (written once the queue drains)."""
        with self._lock:
            return dict(self.received)

    def on_shutdown(self) -> None:
        self.finish()

    def finish(self) -> None:
        """Stop recording, write out what is queued and close the bag (idempotent)."""
        if self._finished:
            return
        self._finished = True
        for sub in self._subs:
            sub.undeclare()
        self._ready.undeclare()
        self._samples.put(_STOP)
        self._writer_thread.join()
        self.writer.close()
        total = sum(self.received.values())
        self.log.info("recorded", file=",".join(str(f) for f in self.writer.files), messages=total,
                      topics=len(self.received), rejected=self.writer.rejected)

