"""Close what is still open before the interpreter joins its threads, so a process always exits.

Zenoh serves subscriber callbacks from non-daemon threads that end only when their session
closes. CPython joins non-daemon threads *before* it runs `atexit` hooks, so a script (or a
test) that forgets `Node.close()` would hang forever at exit. `threading._register_atexit`
is the pre-join hook `concurrent.futures` uses for the same reason; where it is missing we
fall back to `atexit`, which still helps when the threads are already gone.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import threading
from collections.abc import Callable

_pending: dict[int, Callable[[], None]] = {}
_ids = itertools.count()
_lock = threading.Lock()
_installed = False


def _run_pending() -> None:
    with _lock:
        closers = list(_pending.values())
        _pending.clear()
    for close in reversed(closers):  # newest first, like a stack of context managers
        with contextlib.suppress(Exception):
            close()


def _install() -> None:
    global _installed
    if _installed:
        return
    _installed = True
    register = getattr(threading, "_register_atexit", None)
    try:
        if register is not None:
            register(_run_pending)
            return
    except RuntimeError:  # the interpreter is already shutting down
        pass
    atexit.register(_run_pending)


class ExitHook:
    """A registered closer; `cancel()` it once the resource was closed the normal way."""

    def __init__(self, key: int) -> None:
        self._key = key

    def cancel(self) -> None:
        with _lock:
            _pending.pop(self._key, None)


def close_before_exit(close: Callable[[], None]) -> ExitHook:
    """Call `close` at interpreter exit, before non-daemon threads are joined, unless cancelled."""
    with _lock:
        _install()
        key = next(_ids)
        _pending[key] = close
    return ExitHook(key)
