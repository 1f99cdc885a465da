"""Structured logging for nodes: `LEVEL message key=value ...`, with the node clock's time.

Set OMNIZEN_LOG_FORMAT=json for one JSON object per line. OMNIZEN_LOG_LEVEL sets the level.
`RateLimited` keeps floods (e.g. a stream of bad payloads) to one line per interval.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from collections.abc import Callable
from typing import Any


class NodeLogger:
    """A logger bound to a node name and clock; extra keyword arguments become fields."""

    def __init__(self, name: str, now: Callable[[], float]) -> None:
        self.name = name
        self._now = now
        self._json = os.environ.get("OMNIZEN_LOG_FORMAT", "text") == "json"
        level = os.environ.get("OMNIZEN_LOG_LEVEL", "INFO").upper()
        self._level = logging.getLevelNamesMapping().get(level, logging.INFO)

    def _emit(self, level: int, msg: str, fields: dict[str, Any]) -> None:
        if level < self._level:
            return
        name = logging.getLevelName(level)
        if self._json:
            line = json.dumps({"t": self._now(), "level": name, "node": self.name, "msg": msg, **fields},
                              default=str)
        else:
            extra = "".join(f" {k}={v}" for k, v in fields.items())
            line = f"{name:<5} t={self._now():.3f} {msg}{extra}"
        # A node outlives its supervisor briefly, and its stderr was a pipe to it: a log
        # line must not raise into the shutdown that follows.
        with contextlib.suppress(OSError):
            print(line, file=sys.stderr, flush=True)

    def debug(self, msg: str, **fields: Any) -> None:
        self._emit(logging.DEBUG, msg, fields)

    def info(self, msg: str, **fields: Any) -> None:
        self._emit(logging.INFO, msg, fields)

    def warning(self, msg: str, **fields: Any) -> None:
        self._emit(logging.WARNING, msg, fields)

    def error(self, msg: str, **fields: Any) -> None:
        self._emit(logging.ERROR, msg, fields)


class RateLimited:
    """Allow one event per `interval` wall seconds; count the ones suppressed in between."""

    def __init__(self, interval: float = 1.0) -> None:
        self.interval = interval
        self._last = -float("inf")
        self.suppressed = 0

    def ready(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.interval:
            self._last = now
            return True
        self.suppressed += 1
        return False

    def take_suppressed(self) -> int:
        n, self.suppressed = self.suppressed, 0
        return n
