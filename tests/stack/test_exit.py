"""A process that forgets to close its node or session still exits.

Zenoh's callback threads are non-daemon and end only with their session; without the
pre-join exit hook such a script hangs forever at interpreter exit (and so did the test
suite, once, in CI).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from omnizen.stack.runtime.transport import free_tcp_port

pytestmark = pytest.mark.timeout(60)

SCRIPT = textwrap.dedent(
    """
    import sys
    from omnizen.stack.runtime.node import Node
    from omnizen.stack.runtime.transport import TransportConfig, open_session

    endpoint = sys.argv[1]
    node = Node("forgetful", ns="exit_test", transport=TransportConfig(connect=[], listen=[endpoint]))
    node.subscribe("cmd/twist", lambda m: None)
    node.subscribe("map", lambda m: None, latched=True)
    session = open_session(TransportConfig(connect=[endpoint]).zenoh_config())
    session.declare_subscriber("exit_test/raw", lambda s: None)
    print("ready", flush=True)
    """
)


def test_unclosed_node_and_session_do_not_block_exit() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, endpoint], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert "ready" in proc.stdout


BAD_PARAMETER_SCRIPT = textwrap.dedent(
    """
    import sys
    from omnizen.stack.behaviours.bug2_node import Bug2Node
    from omnizen.stack.runtime.errors import ConfigError
    from omnizen.stack.runtime.transport import TransportConfig

    try:
        Bug2Node(transport=TransportConfig(connect=[], listen=[sys.argv[1]]), params={"side": "middle"})
    except ConfigError as exc:
        print("config error:", exc, flush=True)
    """
)


def test_a_node_whose_constructor_fails_closes_its_session() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.run([sys.executable, "-c", BAD_PARAMETER_SCRIPT, endpoint], capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert "config error:" in proc.stdout and "side" in proc.stdout
    assert "callback failed" not in proc.stderr  # no shutdown hook ran on a half-built node


PARENT = textwrap.dedent(
    """
    import subprocess, sys, time
    from omnizen.stack.runtime.supervisor import dies_with_this_process

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                             preexec_fn=dies_with_this_process())
    print(child.pid, flush=True)
    time.sleep(60)
    """
)


def test_a_child_started_with_dies_with_this_process_goes_when_its_parent_is_killed() -> None:
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        os.kill(parent.pid, signal.SIGKILL)  # no finally, no atexit: only the kernel can tell
        parent.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(child_pid, 0)
                with open(f"/proc/{child_pid}/stat") as stat:
                    if stat.read().split(") ")[1].startswith("Z"):  # dead, waiting for init to reap
                        return
            except (ProcessLookupError, FileNotFoundError):
                return
            time.sleep(0.05)
        os.kill(child_pid, signal.SIGKILL)
        raise AssertionError("the child outlived its SIGKILLed parent")
    finally:
        if parent.poll() is None:
            parent.kill()
