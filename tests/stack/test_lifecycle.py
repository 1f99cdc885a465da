"""How a supervised process ends: the stop flag and the shutdown deadline, in real processes
(signals are process-wide, so each case runs in a Python of its own)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import threading
import time

from omnizen.stack.runtime.lifecycle import SHUTDOWN_DEADLINE_S, StopFlag


def run_python(code: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout)


def test_the_deadline_is_armed_even_when_the_stop_request_itself_hangs() -> None:
    # A stop that blocks forever: the SIGTERM handler must have armed the kernel's deadline
    # before calling it, or nothing would ever end this process.
    t0 = time.monotonic()
    done = run_python("""
        import os, signal, threading, time
        from omnizen.stack.runtime.lifecycle import DeadlineShutdown
        DeadlineShutdown(stop=threading.Event().wait, say=print).install()
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(60)
    """, timeout=SHUTDOWN_DEADLINE_S + 20)
    assert done.returncode == -signal.SIGALRM, done.stderr
    assert time.monotonic() - t0 < SHUTDOWN_DEADLINE_S + 10


def test_a_stop_flag_can_be_set_by_a_handler_that_interrupts_its_own_set() -> None:
    # The failure this guards: threading.Event.set() holds a lock, and a second signal whose
    # handler sets the same event while the first handler is inside set() never returns.
    # Here the first set() is interrupted at its wake-up, as a signal at that moment would.
    done = run_python("""
        import queue, signal
        from omnizen.stack.runtime.lifecycle import StopFlag

        flag = StopFlag()

        class InterruptedQueue(queue.SimpleQueue):
            interrupted = False

            def put(self, item):
                if not self.interrupted:
                    self.interrupted = True
                    signal.raise_signal(signal.SIGUSR1)  # the handler runs before put returns
                super().put(item)

        flag._wake = InterruptedQueue()
        handled = []
        signal.signal(signal.SIGUSR1, lambda *_: (handled.append(1), flag.set()))
        flag.set()
        print(flag.is_set(), flag.wait(0), len(handled))
    """, timeout=20)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "True", "1"]


def test_a_stop_flag_wakes_every_waiter_and_times_out_when_unset() -> None:
    flag = StopFlag()
    t0 = time.monotonic()
    assert flag.wait(0.2) is False
    assert time.monotonic() - t0 >= 0.19
    woke: list[bool] = []
    waiters = [threading.Thread(target=lambda: woke.append(flag.wait(10))) for _ in range(3)]
    for w in waiters:
        w.start()
    time.sleep(0.1)
    flag.set()
    for w in waiters:
        w.join(5)
    assert woke == [True, True, True]
    assert flag.is_set() and flag.wait(0)
