"""The recorder node: writes what the namespace says into a bag (omnizen.stack.recording.bag).

Subscribes to `{ns}/<pattern>` for each of `topics` (default `**`: every topic; Zenoh's `**`
never matches the `@`-chunks of liveliness and lockstep control), skips `exclude`, and
writes each payload unchanged with the wall time it was taken in. It is an observer: it
never publishes, and in a lockstep group the rounds do not wait for it (it takes samples off
the bus, not through the node's lockstep port).

Samples wait in the subscription's own FIFO (Zenoh's, on the Rust side: no Python callback
and no thread hand-off per sample) and one writer thread takes them in batches every
`poll_period` (10 ms), so a message's log time is when its batch was taken, within that of
its arrival, and the order is the order of arrival. Nothing is dropped: a full FIFO holds the
link back. The counts the node logs when it closes are what the bag holds (its writer's
`counts` per topic) and what was not an omnizen message (`rejected`).
"""

from __future__ import annotations

import contextlib
import json
import resource
import threading
import time
from typing import Any

import zenoh

from omnizen.stack.recording.bag import BagWriter
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import GroupConfig, NodeConfig
from omnizen.stack.runtime.node import Node, endpoint_token_key, topic_key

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
        self.poll_period = float(self.declare_param("poll_period", 0.01, "s between takes of what arrived"))
        if not self.file:
            raise ConfigError(f"node '{name}': param 'file' (the bag to write) is required")
        if not self.topics:
            raise ConfigError(f"node '{name}': 'topics' is empty: nothing to record")
        if not 0 < self.poll_period <= 1.0:
            raise ConfigError(f"node '{name}': poll_period must be in (0, 1] s")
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
        self._prefix = len(self.ns) + 1
        self._verdict: dict[str, int] = {}  # key -> index of the subscription that records it (-1: none)
        self._lock = threading.Lock()
        self._finished = False
        self._stop_writing = threading.Event()
        self._subs = [self.bus.subscribe_polled(str(expr)) for expr in self._include]
        self._writer_thread = threading.Thread(target=self._write_loop, name=f"{name}-writer", daemon=True)
        self._writer_thread.start()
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

    def _take(self) -> None:
        """Write what has arrived on every subscription since the last take."""
        log_time = time.time()
        with self._lock:
            for index, sub in enumerate(self._subs):
                for key, payload in sub.drain():
                    if self._records(key, index):
                        self.writer.write(key[self._prefix:], payload, log_time)

    def _write_loop(self) -> None:
        while not self._stop_writing.wait(self.poll_period):
            self._take()

    def counts(self) -> dict[str, int]:
        """Messages written per topic so far (`writer.rejected_by_topic`: those refused)."""
        with self._lock:
            return dict(self.writer.counts)

    def on_shutdown(self) -> None:
        self.finish()

    def finish(self) -> None:
        """Stop recording, write out what is queued and close the bag (idempotent)."""
        if self._finished:
            return
        self._finished = True
        self._stop_writing.set()
        self._writer_thread.join()
        self._take()
        for sub in self._subs:
            sub.undeclare()
        self._ready.undeclare()
        with contextlib.suppress(Exception):  # what came between the last take and the undeclare
            self._take()
        self.writer.close()
        total = sum(self.writer.counts.values())
        usage = resource.getrusage(resource.RUSAGE_SELF)  # the process's: in a group, the recorder's own
        self.log.info("recorded", file=",".join(str(f) for f in self.writer.files), messages=total,
                      topics=len(self.writer.counts), rejected=self.writer.rejected,
                      process_cpu_s=round(usage.ru_utime + usage.ru_stime, 2))

