"""The supervisor: `omnizen launch configs/<group>.toml` starts a process group and keeps it up.

- each node is its own OS process (`python -m omnizen.stack.runtime.noderun ...`), in its own process
  group so a terminal Ctrl-C reaches only the supervisor, which then stops nodes in reverse
  start order: SIGTERM, a grace period, then SIGKILL;
- children die with the supervisor even if it is SIGKILLed (PR_SET_PDEATHSIG; and each node
  watches that its parent is still the supervisor, and ends itself 3 s after a signal if its
  clean shutdown hangs: omnizen.stack.runtime.noderun);
- nodes start in dependency order, each waiting for the liveliness of the nodes it is `after`;
- restart policies never / on-failure / always, with exponential backoff and a cap; the
  backoff starts again from `backoff` once a node has run HEALTHY_RUN_S before it exits; a
  `required` node that fails for good takes the group down with a non-zero exit;
- log lines are prefixed with the node name (coloured on a terminal) and optionally teed to files;
- a router is started when none listens at the group's endpoint, and reused when one does;
  the router it started is watched like a node and started again if it exits (the nodes'
  sessions reconnect to it by themselves: omnizen.stack.runtime.transport.CONNECT_RETRY).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import zenoh

from omnizen.stack.runtime.group import GroupConfig, NodeConfig
from omnizen.stack.runtime.lifecycle import SUPERVISOR_PID_ENV, StopFlag
from omnizen.stack.runtime.node import node_token_key
from omnizen.stack.runtime.security import check_exposure
from omnizen.stack.runtime.transport import TransportConfig, open_session, tcp_endpoint_open

COLOURS = ["\033[36m", "\033[32m", "\033[33m", "\033[35m", "\033[34m", "\033[31m", "\033[96m", "\033[92m"]
RESET = "\033[0m"
PR_SET_PDEATHSIG = 1
ROUTER_NAME = "router"
# Wall s a node must have run before it exits for its next restart to wait only `backoff`
# again (a node that crashes at once keeps doubling its delay; one killed now and then not).
HEALTHY_RUN_S = 10.0


def dies_with_this_process(nice: int = 0) -> Callable[[], None]:
    """A `preexec_fn` for `subprocess.Popen`: the child is sent SIGTERM when this process (the
    thread that starts it, in fact) dies, even by SIGKILL. For benchmarks and tests that start
    processes of their own, as the supervisor does. `nice` > 0 lowers the child's CPU priority
    (a node that must not take CPU from the others: the recorder)."""
    return functools.partial(_die_with_parent, os.getpid(), nice)


def _die_with_parent(parent_pid: int, nice: int = 0) -> None:
    """Runs in the child before exec: get SIGTERM when the supervisor dies, however it dies."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)
    # The parent may have died between fork and prctl: then no signal would ever come.
    if os.getppid() != parent_pid:
        os._exit(1)


PYTHON = "{python}"  # in a group's `command`, the supervisor's own Python


@dataclass
class Child:
    """A supervised process and its restart bookkeeping."""

    config: NodeConfig
    colour: str
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    streak: int = 0  # restarts in a row, each after less than HEALTHY_RUN_S: the backoff's exponent
    started_at: float = 0.0  # monotonic s of the latest start
    next_start: float = 0.0
    failed_for_good: bool = False
    exit_codes: list[int] = field(default_factory=list)
    log_threads: list[threading.Thread] = field(default_factory=list)


class Supervisor:
    """Runs one GroupConfig. Use as a context manager, or call `run()` for the CLI loop."""

    def __init__(
        self,
        group: GroupConfig,
        transport: TransportConfig | None = None,
        *,
        out: IO[str] | None = None,
        colour: bool | None = None,
        grace: float = 3.0,
        start_timeout: float = 20.0,
        log_dir: str | Path | None = None,
        extra_env: dict[str, str] | None = None,
    ) -> None:
        self.group = group
        # The access control, when secure, guards this group's namespace.
        self.transport = (transport or TransportConfig.from_env()).with_overrides(namespace=group.namespace)
        self.out = out or sys.stderr
        self.colour = self.out.isatty() if colour is None else colour
        self.grace = grace
        self.start_timeout = start_timeout
        self.log_dir = Path(log_dir) if log_dir else Path.cwd()
        self.extra_env = extra_env or {}
        self.children: dict[str, Child] = {}
        self.router: subprocess.Popen[bytes] | None = None
        self.router_endpoint: str | None = None  # where the router this supervisor started listens
        self.router_restarts = 0
        self.alive: set[str] = set()
        self._alive_changed = threading.Condition()
        self._print_lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._stop = StopFlag()  # set from signal handlers
        self.exit_code = 0
        self.on_event: Callable[[str, str], None] | None = None

    # ------------------------------------------------------------------ output
    def say(self, who: str, line: str, colour: str = "") -> None:
        prefix = f"{colour}[{who}]{RESET}" if self.colour and colour else f"[{who}]"
        with self._print_lock:
            print(f"{prefix} {line}", file=self.out, flush=True)

    def _event(self, kind: str, name: str) -> None:
        if self.on_event:
            self.on_event(kind, name)

    def _pump(self, name: str, stream: IO[bytes], colour: str, log: IO[bytes] | None) -> None:
        for raw in iter(stream.readline, b""):
            if log:
                log.write(raw)
                log.flush()
            self.say(name, raw.decode(errors="replace").rstrip("\n"), colour)
        stream.close()
        if log:
            log.close()

    # ------------------------------------------------------------------ router + liveliness
    def _ensure_router(self) -> None:
        if self.group.router == "none" or not self.transport.connect:
            return
        endpoint = self.transport.connect[0] if self.group.router == "auto" else self.group.router
        # refused before anything starts: a router beyond loopback needs security
        check_exposure([endpoint], secure=self.transport.security is not None, insecure=self.transport.insecure)
        if self.group.router != "auto":
            self.transport = self.transport.with_overrides(connect=[endpoint])
        if tcp_endpoint_open(endpoint):
            self.say("supervisor", f"using the router at {endpoint}")
            return
        self.say("supervisor", f"starting a router on {endpoint}")
        self.router_endpoint = endpoint
        router = self._spawn_router()
        deadline = time.monotonic() + 10.0
        while not tcp_endpoint_open(endpoint):
            if router.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"could not start a Zenoh router on {endpoint}")
            time.sleep(0.05)

    def _spawn_router(self) -> subprocess.Popen[bytes]:
        """Start the router process on `router_endpoint` (it listens a moment later)."""
        assert self.router_endpoint is not None
        self.router = subprocess.Popen(
            [sys.executable, "-m", "omnizen.stack.runtime.router", "--listen", self.router_endpoint],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, preexec_fn=dies_with_this_process(),
            process_group=0, env={**os.environ, **self.transport.to_env(), "OMNIZEN_NS": self.group.namespace,
                                  SUPERVISOR_PID_ENV: str(os.getpid())},
        )
        assert self.router.stdout is not None
        threading.Thread(target=self._pump, args=(ROUTER_NAME, self.router.stdout, "", None),
                         daemon=True).start()
        self.say("supervisor", f"started {ROUTER_NAME} (pid {self.router.pid})")
        return self.router

    def _restart_router_if_gone(self) -> None:
        """The router this supervisor started has exited: start it again, at once (the
        nodes keep talking peer to peer meanwhile, and reconnect to it when it listens)."""
        if self.router is None or self.router.poll() is None or self._stop.is_set():
            return
        assert self.router_endpoint is not None
        if tcp_endpoint_open(self.router_endpoint):  # another router has taken its place
            self.say("supervisor", f"router exited; using the router now at {self.router_endpoint}")
            self.router = None
            return
        self.router_restarts += 1
        self.say("supervisor", f"router exited with code {self.router.returncode}: restarting it "
                               f"({self.router_restarts} so far)")
        self._event("exited", ROUTER_NAME)
        self._spawn_router()
        self._event("started", ROUTER_NAME)

    def _watch_liveliness(self) -> None:
        watcher = self.transport.with_overrides()
        self._session = open_session(watcher.zenoh_config())
        prefix = node_token_key(self.group.namespace, "")

        def on_token(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr)[len(prefix):]
            with self._alive_changed:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.alive.add(name)
                else:
                    self.alive.discard(name)
                self._alive_changed.notify_all()
            self._event("alive" if sample.kind == zenoh.SampleKind.PUT else "gone", name)

        self._liveliness_sub = self._session.liveliness().declare_subscriber(
            prefix + "*", on_token, history=True
        )

    def wait_alive(self, names: list[str], timeout: float) -> bool:
        """Block until every named node holds its liveliness token (or timeout)."""
        deadline = time.monotonic() + timeout
        with self._alive_changed:
            while not set(names) <= self.alive:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return False
                self._alive_changed.wait(min(left, 0.1))
        return True

    # ------------------------------------------------------------------ processes
    def _command(self, cfg: NodeConfig) -> list[str]:
        if cfg.command is not None:  # "{python}": this interpreter (the venv's omnizen)
            return [sys.executable if part == PYTHON else part for part in cfg.command]
        sim_time = self.group.uses_sim_time(cfg)
        cmd = [sys.executable, "-m", "omnizen.stack.runtime.noderun", str(cfg.cls), "--name", cfg.name,
               "--ns", self.group.namespace, "--params-json", json.dumps(cfg.params)]
        if self.group.sensors:
            cmd += ["--sensors", self.group.sensors]
        if sim_time:
            cmd.append("--use-sim-time")
            if self.group.lockstep:
                cmd.append("--lockstep")
        return cmd

    def _spawn(self, child: Child) -> None:
        cfg = child.config
        env = {**os.environ, **self.transport.to_env(), **self.extra_env,
               "OMNIZEN_NS": self.group.namespace, "PYTHONUNBUFFERED": "1",
               SUPERVISOR_PID_ENV: str(os.getpid())}
        log = None
        if cfg.log_file:
            path = self.log_dir / cfg.log_file
            path.parent.mkdir(parents=True, exist_ok=True)
            log = path.open("ab")
        child.proc = subprocess.Popen(
            self._command(cfg), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
            preexec_fn=dies_with_this_process(cfg.nice), process_group=0,
        )
        child.started_at = time.monotonic()
        assert child.proc.stdout is not None
        t = threading.Thread(target=self._pump, args=(cfg.name, child.proc.stdout, child.colour, log),
                             daemon=True)
        t.start()
        child.log_threads = [t]
        self.say("supervisor", f"started {cfg.name} (pid {child.proc.pid})")
        self._event("started", cfg.name)

    def start(self) -> None:
        """Start the router (if needed) and every node, in dependency order."""
        self.start_router()
        self.start_nodes()

    def start_router(self) -> None:
        """Start the router if none listens, and watch the group's liveliness tokens.
        Raises ConfigError if the router would listen beyond loopback without security."""
        self._ensure_router()
        self._watch_liveliness()

    def start_nodes(self) -> None:
        """Start every node, in dependency order (after `start_router`)."""
        for i, cfg in enumerate(self.group.start_order()):
            if self._stop.is_set():
                return
            if cfg.after and not self.wait_alive(cfg.after, self.start_timeout):
                missing = sorted(set(cfg.after) - self.alive)
                self.say("supervisor", f"{cfg.name}: gave up waiting for {missing}; starting anyway")
            child = Child(cfg, COLOURS[i % len(COLOURS)])
            self.children[cfg.name] = child
            self._spawn(child)

    def poll(self) -> bool:
        """Reap exits, apply restart policies, restart the router this supervisor started if
        it has exited. Returns False when the group must stop."""
        now = time.monotonic()
        self._restart_router_if_gone()
        for child in self.children.values():
            cfg, proc = child.config, child.proc
            if proc is not None and proc.poll() is not None:
                code = proc.returncode
                child.exit_codes.append(code)
                child.proc = None
                self.say("supervisor", f"{cfg.name} exited with code {code}")
                self._event("exited", cfg.name)
                wants = cfg.restart == "always" or (cfg.restart == "on-failure" and code != 0)
                if wants and child.restarts < cfg.max_restarts:
                    if now - child.started_at >= HEALTHY_RUN_S:
                        child.streak = 0  # it ran well: not a crash loop
                    delay = cfg.backoff * (2 ** child.streak)
                    child.streak += 1
                    child.restarts += 1
                    child.next_start = now + delay
                    self.say("supervisor", f"restarting {cfg.name} in {delay:.1f}s "
                                           f"({child.restarts}/{cfg.max_restarts})")
                else:
                    child.failed_for_good = code != 0
                    if child.failed_for_good and cfg.required:
                        self.say("supervisor", f"required node {cfg.name} failed for good: stopping the group")
                        self.exit_code = 1
                        return False
            elif proc is None and child.next_start and now >= child.next_start:
                child.next_start = 0.0
                self._spawn(child)
        return True

    def stop(self) -> None:
        """Stop every node in reverse start order (SIGTERM, grace, SIGKILL), then the router."""
        self._stop.set()
        for child in reversed(list(self.children.values())):
            proc = child.proc
            if proc is None or proc.poll() is not None:
                continue
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=min(self.grace, child.config.stop_timeout))
            except subprocess.TimeoutExpired:
                self.say("supervisor", f"{child.config.name} ignored SIGTERM: killing it")
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            child.proc = None
        for child in self.children.values():
            for t in child.log_threads:
                t.join(timeout=1.0)
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._liveliness_sub.undeclare()
                self._session.close()
            self._session = None
        if self.router is not None and self.router.poll() is None:
            self.router.terminate()
            try:
                self.router.wait(timeout=self.grace)
            except subprocess.TimeoutExpired:
                self.router.kill()
                self.router.wait()
        self.router = None

    @property
    def restarts(self) -> int:
        """Node restarts so far, over the whole group (the router's are `router_restarts`)."""
        return sum(child.restarts for child in self.children.values())

    def kill(self, name: str, sig: int = signal.SIGKILL) -> int | None:
        """Send `sig` to node `name` (chaos testing; its restart policy applies as to any
        exit). Returns the pid signalled, None if the node is not running."""
        child = self.children.get(name)
        proc = child.proc if child is not None else None
        if proc is None or proc.poll() is not None:
            return None
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        return proc.pid

    def kill_router(self, sig: int = signal.SIGKILL) -> int | None:
        """Send `sig` to the router this supervisor started (None if it started none or it
        is not running); `poll()` starts it again."""
        if self.router is None or self.router.poll() is not None:
            return None
        with contextlib.suppress(ProcessLookupError):
            self.router.send_signal(sig)
        return self.router.pid

    def request_stop(self) -> None:
        self._stop.set()

    def supervise_in_background(self, period: float = 0.1) -> threading.Thread:
        """Apply restart policies from a thread (library use: tests, the scenario runner).

        Processes the thread restarts die with it (PR_SET_PDEATHSIG is per thread), and it
        lives until stop(), so that is exactly the group's lifetime.
        """
        def loop() -> None:
            while not self._stop.is_set() and self.poll():
                self._stop.wait(period)

        t = threading.Thread(target=loop, name="supervisor-poll", daemon=True)
        t.start()
        return t

    def run(self) -> int:
        """The CLI loop: start, supervise until a signal or a fatal failure, stop. Exit code."""
        received: list[int] = []

        def on_signal(signum: int, _frame: Any) -> None:
            # Only signal-safe work here: say() takes a lock the interrupted thread may hold.
            received.append(signum)
            self._stop.set()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        try:
            self.start()
            while not self._stop.is_set():
                if not self.poll():
                    break
                if self.children and all(c.proc is None and not c.next_start for c in self.children.values()):
                    self.say("supervisor", "every node has exited")
                    if any(c.failed_for_good for c in self.children.values()):
                        self.exit_code = 1
                    break
                self._stop.wait(0.1)
            if received:
                self.say("supervisor", f"got {signal.Signals(received[0]).name}: stopping the group")
        finally:
            self.stop()
        return self.exit_code

    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
