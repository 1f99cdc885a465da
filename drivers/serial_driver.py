"""The serial side of the driver: a pyserial port driving a `DriverCore`.

`SerialLink.step()` does one round (open the port if due, read, feed the core, poll it,
write); `SerialLink.start()` runs that loop on a thread of its own, with commands handed in
through a queue and readings handed out through a callback. The port is reopened with
exponential backoff whenever it fails, and the core re-handshakes on every reopen.

`serial.serial_for_url` accepts device paths (`/dev/ttyACM0`), pty paths and pyserial URLs
(`loop://`, `socket://...`).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence

import serial

from omnizen.drivers.driver_core import DriverCore, LinkState, Reading

log = logging.getLogger(__name__)

READ_CHUNK = 512


class SerialLink:
    """Owns one serial port and one DriverCore; reconnects on failure."""

    def __init__(
        self,
        core: DriverCore,
        port: str,
        baud: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_reading: Callable[[Reading], None] | None = None,
        poll_period: float = 0.005,
    ) -> None:
        self.core = core
        self.port_name = port
        self.baud = baud or core.spec.default_baud
        self.clock = clock
        self.on_reading = on_reading
        self.poll_period = poll_period
        self._port: serial.SerialBase | None = None
        self._next_open = 0.0
        self._last_error = ""
        self._inbox: queue.SimpleQueue[tuple[str, object]] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # -------------------------------------------------------------- thread-safe API
    def command(self, speeds: Sequence[float]) -> None:
        """Queue a wheel speed command (rad/s); safe from any thread."""
        self._inbox.put(("command", tuple(float(s) for s in speeds)))

    def stop_motion(self, reason: str = "user") -> None:
        """Queue a STOP; safe from any thread."""
        self._inbox.put(("stop", reason))

    def start(self) -> None:
        """Run the link loop on a daemon thread until `close()`."""
        self._thread = threading.Thread(target=self._run, name=f"serial:{self.port_name}", daemon=True)
        self._thread.start()

    def close(self, timeout: float = 1.0) -> None:
        """Stop the motors (best effort), stop the thread, close the port."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._write(self.core.stop(self.clock(), "shutdown"))
        self._close_port()

    @property
    def is_open(self) -> bool:
        return self._port is not None

    @property
    def last_error(self) -> str:
        """Why the port last failed to open or broke ('' after a good open)."""
        return self._last_error

    # -------------------------------------------------------------- the loop
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.step()
            except Exception:  # the link thread must survive anything; the core reports state
                log.exception("serial link step failed")
                time.sleep(self.poll_period)

    def step(self) -> list[Reading]:
        """One round of the loop; returns (and hands to on_reading) the new readings."""
        now = self.clock()
        if self._port is None:
            if now >= self._next_open:
                self._open(now)
            if self._port is None:
                time.sleep(min(self.poll_period, max(0.0, self._next_open - now)))
                return self._emit(self.core.drain_events())
        self._handle_inbox()
        data = self._read()
        now = self.clock()
        readings = self.core.feed(data, now) if data else []
        self._write(self.core.poll(now))
        if self.core.request_reconnect:
            self._fail(now, "no handshake answer")
        return self._emit(readings + self.core.drain_events())

    def _handle_inbox(self) -> None:
        while True:
            try:
                kind, arg = self._inbox.get_nowait()
            except queue.Empty:
                return
            now = self.clock()
            if kind == "command":
                assert isinstance(arg, tuple)
                self._write(self.core.command(arg, now))
            elif kind == "stop":
                assert isinstance(arg, str)
                self._write(self.core.stop(now, arg))

    def _emit(self, readings: list[Reading]) -> list[Reading]:
        if self.on_reading is not None:
            for r in readings:
                self.on_reading(r)
        return readings

    # -------------------------------------------------------------- port handling
    def _open(self, now: float) -> None:
        try:
            port = serial.serial_for_url(
                self.port_name, baudrate=self.baud, timeout=self.poll_period, write_timeout=0.2
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self._schedule_retry(now, f"cannot open {self.port_name}: {exc}")
            return
        with contextlib.suppress(serial.SerialException, OSError):
            port.reset_input_buffer()
        self._port = port
        self._last_error = ""
        self._write(self.core.on_connected(now))

    def _schedule_retry(self, now: float, reason: str) -> None:
        delay = self.core.backoff.next_delay()
        self._next_open = now + delay
        if reason != self._last_error:  # say it once, not on every retry
            log.warning("%s; retrying every ≤ %.1f s", reason, self.core.backoff.maximum)
            self._last_error = reason

    def _fail(self, now: float, reason: str) -> None:
        self._close_port()
        if self.core.state is not LinkState.DISCONNECTED:
            self.core.on_disconnected(now, reason)
        self._schedule_retry(now, reason)

    def _close_port(self) -> None:
        if self._port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self._port.close()
            self._port = None

    def _read(self) -> bytes:
        """What arrived within one poll period (blocks at most that long)."""
        port = self._port
        if port is None:
            return b""
        try:
            first = port.read(1)
            if not first:
                return b""
            waiting = port.in_waiting
            return bytes(first + port.read(min(waiting, READ_CHUNK))) if waiting else bytes(first)
        except (serial.SerialException, OSError) as exc:
            self._fail(self.clock(), f"read failed: {exc}")
            return b""

    def _write(self, data: bytes) -> None:
        if not data or self._port is None:
            return
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            self._fail(self.clock(), f"write failed: {exc}")
