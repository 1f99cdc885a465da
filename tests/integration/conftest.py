"""Fixtures for multi-process tests: a private router port and namespace per test, groups
launched through the real `omnizen launch`, every process reaped at the end."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from omnizen.stack.runtime.supervisor import dies_with_this_process
from omnizen.stack.runtime.testing import private_network
from omnizen.stack.runtime.transport import TransportConfig

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Network:
    transport: TransportConfig
    ns: str

    @property
    def env(self) -> dict[str, str]:
        return {**os.environ, **self.transport.to_env(), "OMNIZEN_NS": self.ns, "PYTHONUNBUFFERED": "1"}

    def cli(self, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
        """Run `omnizen ARGS` as a separate process against this network."""
        return subprocess.run(
            [sys.executable, "-m", "omnizen.stack.cli.main", *args], env=self.env, cwd=REPO,
            capture_output=True, text=True, timeout=timeout,
        )


@pytest.fixture
def network() -> Network:
    transport, ns = private_network()
    return Network(transport, ns)


class Launched:
    """A running `omnizen launch` process and its combined output."""

    def __init__(self, proc: subprocess.Popen[str], log: Path) -> None:
        self.proc = proc
        self.log = log

    def output(self) -> str:
        return self.log.read_text()

    def wait_for(self, pattern: str, timeout: float = 20.0) -> re.Match[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, self.output())
            if m:
                return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} in supervisor output:\n{self.output()[-3000:]}")

    def pids(self) -> dict[str, int]:
        """Latest pid of each node, from the supervisor's 'started X (pid N)' lines."""
        return {m[0]: int(m[1]) for m in re.findall(r"started (\S+) \(pid (\d+)\)", self.output())}

    def stop(self) -> None:
        """SIGTERM the supervisor (SIGKILL after 10 s), then kill any node still alive."""
        pids = self.pids()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for pid in pids.values():  # belt and braces: never leave a node behind
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)


def process_state(pid: int) -> str:
    """What a process is doing, for a failure message: its command, state and kernel wait."""
    def read(name: str) -> str:
        try:
            return Path(f"/proc/{pid}/{name}").read_text().replace("\0", " ").strip()
        except OSError:
            return "?"

    state = next((line for line in read("status").splitlines() if line.startswith("State:")), "State: ?")
    return f"pid {pid} [{read('cmdline')[:160]}] {state} wchan={read('wchan')}"


def wait_until_it_handles(pid: int, sig: signal.Signals, timeout: float = 20.0) -> None:
    """Wait until process `pid` has a handler for `sig` (its `SigCgt` mask in /proc): before
    that, the signal's default action would end it at once."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = Path(f"/proc/{pid}/status").read_text()
        caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
        if caught >> (sig - 1) & 1:
            return
        time.sleep(0.02)
    raise AssertionError(f"{process_state(pid)} never installed a {sig.name} handler")


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purposes.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.fixture
def launch(network: Network, tmp_path: Path) -> Iterator[Callable[..., Launched]]:
    started: list[Launched] = []

    def _launch(group_toml: str, *extra: str) -> Launched:
        cfg = tmp_path / f"group{len(started)}.toml"
        cfg.write_text(textwrap.dedent(group_toml))
        log = tmp_path / f"launch{len(started)}.log"
        proc = subprocess.Popen(
            [sys.executable, "-m", "omnizen.stack.cli.main", "launch", str(cfg), "--grace", "2", *extra],
            env=network.env, cwd=REPO, stdout=log.open("w"), stderr=subprocess.STDOUT, text=True,
            preexec_fn=dies_with_this_process(),
        )
        launched = Launched(proc, log)
        started.append(launched)
        return launched

    yield _launch
    for launched in started:
        launched.stop()


Scenario = Callable[..., tuple[int, dict]]


@pytest.fixture
def run_scenario(network: Network, tmp_path: Path) -> Scenario:
    """`run_scenario(*args)` runs `omnizen scenario ARGS --json`: (exit code, result).

    It prints the result and the nodes' log lines (state changes, warnings), which pytest
    shows only when the test fails: that is all a CI log keeps of a failed run. The nodes'
    whole log is `tmp_path / nodes<N>.log` (N counts the runs of the test from 0).
    """
    runs = iter(range(1000))

    def run(*args: str, timeout: float = 280) -> tuple[int, dict]:
        log = tmp_path / f"nodes{next(runs)}.log"
        r = network.cli("scenario", *args, "--json", "--log", str(log), timeout=timeout)
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
        print(f"$ omnizen scenario {' '.join(args)}")
        if log.exists():
            print("".join(ln for ln in log.read_text().splitlines(keepends=True)[-300:]))
        print(lines[-1] if lines else r.stdout[-2000:])
        assert lines, f"no JSON result; stderr:\n{r.stderr[-3000:]}"
        return r.returncode, json.loads(lines[-1])

    return run
