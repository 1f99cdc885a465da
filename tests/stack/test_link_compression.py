"""Maps cross network links compressed by Zenoh, and travel raw in the codec.

Between two machines Zenoh has no shared memory, so every byte of a 40 KB map crosses the
link. A counting TCP proxy stands in for that link: one session listens behind it, the other
connects through it, shared memory off on both as it would be across machines.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port, open_session


def map_like_cells() -> np.ndarray:
    cells = np.full((200, 200), -1, np.int8)  # unknown outside
    cells[20:180, 20:180] = 0  # a free room
    cells[100, 20:140] = 100  # a wall
    return cells


def test_grids_travel_raw_and_round_trip() -> None:
    for cells in (map_like_cells(), np.random.default_rng(3).integers(-1, 101, (200, 200)).astype(np.int8),
                  np.zeros((0, 0), np.int8), np.array([[5]], np.int8)):
        grid = msgs.OccupancyGrid(data=cells)
        payload = grid.encode()
        assert cells.size <= len(payload) < cells.size + 200
        assert np.array_equal(msgs.OccupancyGrid.decode(payload).data, cells)


class CountingProxy:
    """Forwards one TCP port to another and counts the bytes sent towards the connector."""

    def __init__(self, target_port: int) -> None:
        self.port = free_tcp_port()
        self.to_connector = 0
        self._target = target_port
        self._server = socket.create_server(("127.0.0.1", self.port))
        self._sockets: list[socket.socket] = [self._server]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        with contextlib.suppress(OSError):
            while True:
                client, _ = self._server.accept()
                upstream = socket.create_connection(("127.0.0.1", self._target))
                self._sockets += [client, upstream]
                threading.Thread(target=self._pump, args=(client, upstream, False), daemon=True).start()
                threading.Thread(target=self._pump, args=(upstream, client, True), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, counted: bool) -> None:
        with contextlib.suppress(OSError):
            while data := src.recv(65536):
                if counted:
                    self.to_connector += len(data)
                dst.sendall(data)

    def close(self) -> None:
        for s in self._sockets:
            with contextlib.suppress(OSError):
                s.close()


def remote_config(tc: TransportConfig, compression: bool | None) -> zenoh.Config:
    cfg = tc.zenoh_config()
    cfg.insert_json5("transport/shared_memory/enabled", "false")  # as between two machines
    if compression is not None:
        cfg.insert_json5("transport/unicast/compression/enabled", "true" if compression else "false")
    return cfg


@contextlib.contextmanager
def link(compression: bool | None, far_compression: bool | None = None) -> Iterator[tuple[zenoh.Session, zenoh.Session, CountingProxy]]:
    """Two sessions joined through a counting proxy; `None` keeps omnizen's default setting.

    The far (connecting) side uses `far_compression`, or the same setting when not given."""
    port = free_tcp_port()
    proxy = CountingProxy(port)
    near = open_session(remote_config(TransportConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]), compression))
    far = open_session(remote_config(
        TransportConfig(connect=[f"tcp/127.0.0.1:{proxy.port}"], listen=["tcp/127.0.0.1:0"]),
        compression if far_compression is None else far_compression))
    try:
        yield near, far, proxy
    finally:
        far.close()
        near.close()
        proxy.close()


def bytes_per_map(compression: bool | None, far_compression: bool | None = None) -> float:
    """Link bytes per map sent from the listening side to the connected one."""
    payload = msgs.OccupancyGrid(data=map_like_cells()).encode()
    received: list[msgs.OccupancyGrid] = []
    count = 20
    with link(compression, far_compression) as (near, far, proxy):
        sub = far.declare_subscriber("test/map", lambda s: received.append(msgs.OccupancyGrid.decode(s.payload.to_bytes())))
        # Blocking, not Zenoh's default dropping: 20 plain maps at once fill the link's queue.
        pub = near.declare_publisher("test/map", congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 10
        while not received and time.monotonic() < deadline:  # until the subscription is known
            pub.put(payload)
            time.sleep(0.05)
        assert received, "no map crossed the link"
        time.sleep(0.2)
        received.clear()
        start = proxy.to_connector
        for _ in range(count):
            pub.put(payload)
        deadline = time.monotonic() + 10
        while len(received) < count and time.monotonic() < deadline:
            time.sleep(0.01)
        sent = proxy.to_connector - start
        sub.undeclare()
    assert len(received) == count
    assert np.array_equal(received[-1].data, map_like_cells())
    return sent / count


@pytest.mark.timeout(60)
def test_maps_cross_a_network_link_compressed_by_default() -> None:
    assert bytes_per_map(compression=False) > 40_000  # the proxy sees every byte
    assert bytes_per_map(compression=None) < 4_000


@pytest.mark.timeout(60)
def test_a_peer_without_compression_still_gets_plain_maps() -> None:
    """Compression is negotiated per link: a peer that does not offer it (a ROS 2 router, the
    zenoh CLI) is sent plain bytes, not refused."""
    assert bytes_per_map(compression=None, far_compression=False) > 40_000
