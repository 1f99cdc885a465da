"""A process that forgets to close its node or session still exits.

Zenoh's callback threads are non-daemon and end only with their session; without the
pre-join exit hook such a script hangs forever at interpreter exit (and so did the test
suite, once, in CI).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from omnizen.stack.transport import free_tcp_port

pytestmark = pytest.mark.timeout(60)

SCRIPT = textwrap.dedent(
    """
    import sys
    from omnizen.stack.node import Node
    from omnizen.stack.transport import TransportConfig, open_session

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
    from omnizen.stack.errors import ConfigError
    from omnizen.stack.transport import TransportConfig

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
