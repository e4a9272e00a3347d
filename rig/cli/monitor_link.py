"""`rigctl monitor`'s Zenoh side: `open_link()` subscribes a `MonitorFeed`.

A peer that listens nowhere, multicast scouting off, connects to --zenoh-connect and
keeps retrying in the background, so the monitor can start before the controller and
survive its restart on the same port.
"""

from __future__ import annotations

import contextlib
from typing import Any

from rig import telemetry
from rig.cli.monitor_feed import MonitorFeed


class Link:
    """An open monitoring session: subscribers feeding a `MonitorFeed`. close() it."""

    def __init__(self, session: Any, entities: list[Any], feed: MonitorFeed) -> None:
        self.session = session
        self.feed = feed
        self._entities = entities  # kept referenced: zenoh undeclares a freed entity

    def poll_connected(self) -> bool:
        """Whether a peer is connected now; tells the feed which ones."""
        info = self.session.info
        zids = frozenset(str(z) for z in (*info.peers_zid(), *info.routers_zid()))
        self.feed.on_peers(zids)
        return bool(zids)

    def close(self) -> None:
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_link(
    endpoint: str,
    feed: MonitorFeed,
    *,
    rig_id: str,
    user: str | None = None,
    password: str | None = None,
    tls_root_ca: str | None = None,
) -> Link:
    """Open a Zenoh peer connected to endpoint and subscribe the feed to rig/<id>/state,
    status and alive. Returns at once, connected or not: zenoh keeps retrying the
    endpoint in the background (and again after the controller went away). tls_root_ca:
    the CA certificate (PEM path) a tls/ endpoint is verified against. Raises
    ValueError for a malformed endpoint or rig id or an unreadable CA file,
    zenoh.ZError if zenoh refuses."""
    import zenoh

    from rig.cli.client import open_watching_session

    keys = telemetry.keys(rig_id)
    session = open_watching_session(endpoint, rig_id, user, password, tls_root_ca=tls_root_ca)
    put = zenoh.SampleKind.PUT
    try:
        entities = [
            session.declare_subscriber(keys.state, lambda s: feed.on_state(s.payload.to_bytes())),
            session.declare_subscriber(keys.status, lambda s: feed.on_status(s.payload.to_bytes())),
            session.liveliness().declare_subscriber(
                keys.alive, lambda s: feed.on_alive(s.kind == put), history=True
            ),
        ]
    except BaseException:
        session.close()
        raise
    return Link(session, entities, feed)
