"""Suite-wide guards."""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from omnizen.stack.runtime.testing import Probe

# Every process the suite starts inherits this variable (tests pass os.environ on), so one
# still alive after the session is found by it, even once it was re-parented to init.
SESSION_ENV = "OMNIZEN_TEST_SESSION"
LEFTOVER_GRACE_S = 5.0


def pytest_configure(config: pytest.Config) -> None:
    os.environ.setdefault(SESSION_ENV, uuid.uuid4().hex)


def leftover_processes(token: str) -> dict[int, str]:
    """pid -> command line of every live process (but this one) whose environment has the token."""
    marker = f"{SESSION_ENV}={token}".encode()
    found: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if marker not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            if (entry / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                continue  # a zombie is dead, only not yet reaped
            found[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
    return found


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Fail the run, naming them, if processes the suite started outlive it; then kill them."""
    token = os.environ.get(SESSION_ENV)
    if not token or not Path("/proc/self/environ").exists():
        return
    deadline = time.monotonic() + LEFTOVER_GRACE_S
    left = leftover_processes(token)
    while left and time.monotonic() < deadline:  # give a process that is ending its moment
        time.sleep(0.1)
        left = leftover_processes(token)
    if not left:
        return
    lines = [f"  pid {pid}: {cmd.strip()[:200]}" for pid, cmd in sorted(left.items())]
    print(f"\nERROR: {len(left)} process(es) the test suite started are still alive after it "
          f"(killed now):\n" + "\n".join(lines), file=sys.stderr, flush=True)
    for pid in left:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_unconfigure(config: pytest.Config) -> None:
    # If anything still holds the interpreter open after the last test (a thread that never
    # ends), print every thread's stack after a minute so the log says what it is.
    faulthandler.dump_traceback_later(60, exit=False, file=sys.stderr)


@pytest.fixture
def probe() -> Iterator[Probe]:
    """A Probe on a fresh in-memory network (omnizen.stack.runtime.testing), closed after the test."""
    with Probe() as p:
        yield p
