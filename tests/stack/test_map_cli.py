"""`omnizen map save` against a map server over a real (in-process) Zenoh router."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from omnizen.planners.synthetic import add_box, walled_box
from omnizen.stack.cli.map_cli import main_map
from omnizen.stack.core.mapio import load_map, save_map
from omnizen.stack.mapping.map_server_node import MapServerNode
from omnizen.stack.runtime.testing import private_network
from omnizen.stack.runtime.transport import TransportConfig, open_session


@pytest.mark.timeout(60)
def test_save_gets_the_served_map(tmp_path, capsys):
    transport, ns = private_network()
    router = open_session(
        TransportConfig(connect=[], listen=transport.connect, mode="router").zenoh_config()
    )
    grid = walled_box(4.0, 3.0, 0.05)
    add_box(grid, 1.0, 1.0, 2.0, 2.0, value=-1)
    served, _ = save_map(grid, tmp_path / "served")
    server = MapServerNode(ns=ns, transport=transport, params={"file": str(served)})
    thread = threading.Thread(target=server.spin, daemon=True)
    thread.start()
    try:
        out = tmp_path / "copy"
        rc = main_map(
            ["save", str(out), "--ns", ns, "--connect", transport.connect[0], "--format", "png"]
        )
        assert rc == 0, capsys.readouterr().err
        assert "saved 80x60 map" in capsys.readouterr().out
        back = load_map(tmp_path / "copy.yaml")
        assert np.array_equal(back.data, grid.data) and (tmp_path / "copy.png").exists()
        # nothing on another namespace: a clear error, not a hang
        rc = main_map(
            [
                "save",
                str(out),
                "--ns",
                ns + "x",
                "--connect",
                transport.connect[0],
                "--timeout",
                "1",
            ]
        )
        assert rc == 1 and "no map" in capsys.readouterr().err
    finally:
        server.request_shutdown()
        thread.join(5)
        server.close()
        router.close()
