"""The simulator's one CAN bus served by several servers at once (`ServedBus`): the
socketcand server for third-party clients and the `struct can_frame` server for
`rigctl run --sim`'s controller, in the plant's one loop (`serve_realtime`'s
`receive_pending`, `send_many` and `wait_for_frames`).

One bus: the plant's frames go to every server's clients; what a client of one
server sends reaches the plant, the other clients of its server (the server's own
relay) and the clients of every other server (relayed here, when the plant takes it).
"""

from __future__ import annotations

import contextlib
import selectors
from collections.abc import Iterable, Sequence
from typing import Any, Protocol

import can


class Server(Protocol):
    """What a server offers the plant's loop (both servers have it, single-threaded)."""

    @property
    def serving(self) -> bool: ...
    def receive_pending(self) -> list[can.Message]: ...
    def send_many(self, msgs: Iterable[can.Message]) -> None: ...
    def poll(self, timeout_s: float) -> None: ...
    def fileno(self) -> int: ...
    def stats(self) -> Any: ...


class ServedBus:
    """`servers` as one bus for `plant_sim.endpoints.serve_realtime`."""

    def __init__(self, servers: Sequence[Server]) -> None:
        self.servers = tuple(servers)
        # select(2), not the default epoll: epoll_wait counts whole milliseconds, and
        # Python's EpollSelector rounds a wait up to the next one, so the 0.2 ms from a
        # SYNC to its samples became 1 ms and the samples reached the controller just
        # after its next read, one SYNC late on every other cycle. select's timeout is
        # in microseconds; the few descriptors here (one per server) cost it nothing.
        self._selector = selectors.SelectSelector()
        for server in self.servers:
            self._selector.register(server.fileno(), selectors.EVENT_READ, server)

    def receive_pending(self) -> list[can.Message]:
        """Every server's clients' frames since the last call, in the order they came
        (each also handed to the other servers' clients); never blocks."""
        frames: list[can.Message] = []
        servers = self.servers
        sources = 0
        for server in servers:
            got = server.receive_pending()
            if not got:
                continue
            sources += 1
            for other in servers:
                if other is not server and other.serving:
                    with contextlib.suppress(ValueError):  # (the other cannot carry it)
                        other.send_many(got)
            frames += got
        if sources > 1:
            frames.sort(key=lambda frame: frame.timestamp)
        return frames

    def send_many(self, msgs: list[can.Message]) -> None:
        """The plant's frames to every server that has clients."""
        for server in self.servers:
            if server.serving:
                server.send_many(msgs)

    def poll(self, timeout_s: float) -> None:
        """Wait up to timeout_s for any server's I/O, then serve the servers that have
        some."""
        for key, _ in self._selector.select(timeout=max(timeout_s, 0.0)):
            key.data.poll(0.0)

    def stats(self) -> tuple[Any, ...]:
        """Each server's counters, in the order given."""
        return tuple(server.stats() for server in self.servers)

    def close(self) -> None:
        self._selector.close()
